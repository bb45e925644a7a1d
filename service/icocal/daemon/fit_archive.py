"""A device's fit inputs as a raw archive (arrays + settings JSON), and back to a `FitJob`.

What a session fits is kept so that a refit with newer code starts from the very same
numbers: every array of the `FitJob` is archived as it is (float64, bit for bit), every
other field of it goes into the archive's settings. Beside them the archive keeps what
the face means were made of, though today's fit does not read it: per face the variance
of the accelerometer and gyro samples, the temperature, and when the hold began and
ended, so a later fit (weighting by spread, temperature terms) can use them too.

The conversion walks the fields of `FitJob`, so a field added to it later is archived
without a change here; an archive from before that field refits with its default, or
is refused (`RawArchiveFormatError`) when the field has none.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from icocal.daemon.errors import RawArchiveFormatError
from icocal.daemon.fitjob import FitJob
from icocal.daemon.sessions.tracker import FitInputs
from icocal.segmentation import SegmenterConfig
from icocal.segmentation.coverage import healpix_cell_count
from icocal.vocabulary import FACE_COUNT

LABEL = "fit-inputs"  # the raw archive label of a device's fit inputs
FORMAT = "icocal-fit-inputs/1"
# Arrays kept beside the FitJob's own (one row per face capture, the FitJob's order).
FACE_EXTRAS = (
    "face_accel_var",  # (F, 3) unbiased variance of the still accelerometer samples
    "face_gyro_var",  # (F, 3) likewise for the gyro: the spread of each hold
    "face_temp_c",  # (F,) mean die temperature of each hold
    "face_t_start",  # (F,) sample time the hold began, s
    "face_t_end",  # (F,) and ended
)


def raw_bytes_bound(config: SegmenterConfig, floats_per_face: int) -> int:
    """The most uncompressed bytes one device's fit inputs can hold: each face captured
    once (at most FACE_COUNT rows of `floats_per_face` float64s) and the magnetometer
    reservoir full (12 nside^2 cells of `mag_keep_per_cell` (3,) samples). Compression
    only lowers it; the registry's cap (raw_archive.DEFAULT_CAP_BYTES) is the hard stop."""
    mag_samples = healpix_cell_count(config.mag_nside) * config.mag_keep_per_cell
    return 8 * (FACE_COUNT * floats_per_face + 3 * mag_samples)


def floats_per_face(arrays: Mapping[str, np.ndarray]) -> int:
    """How many float64s an archive holds per face capture (every array but the mag's)."""
    faces = len(arrays["face_numbers"])
    per_row = [a.size // faces for n, a in arrays.items() if n != "mag_samples" and faces]
    return sum(per_row)


def archive_fit_inputs(
    job: FitJob, inputs: FitInputs, *, mag_reference_mode: str
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(arrays, settings) for `Registry.store_calibrations(archive=...)`.

    mag_reference_mode: the session's "reference" or "estimated" (how the stored
    magnetometer scale is derived from the fit's, fits.py)."""
    arrays: dict[str, np.ndarray] = {}
    settings: dict[str, Any] = {"format": FORMAT, "mag_reference_mode": mag_reference_mode}
    fitted: dict[str, Any] = {}
    for field in dataclasses.fields(FitJob):
        value = getattr(job, field.name)
        if isinstance(value, np.ndarray):
            arrays[field.name] = value
        else:
            fitted[field.name] = list(value) if isinstance(value, tuple) else value
    settings["fit_job"] = fitted
    caps = inputs.captures
    arrays["face_accel_var"] = np.array([c.accel.var for c in caps], dtype=np.float64).reshape(
        -1, 3
    )
    arrays["face_gyro_var"] = np.array([c.gyro.var for c in caps], dtype=np.float64).reshape(-1, 3)
    arrays["face_temp_c"] = np.array([float(c.temp.mean[0]) for c in caps], dtype=np.float64)
    arrays["face_t_start"] = np.array([c.t_start for c in caps], dtype=np.float64)
    arrays["face_t_end"] = np.array([c.t_end for c in caps], dtype=np.float64)
    return arrays, settings


def fit_job_from_archive(arrays: Mapping[str, np.ndarray], settings: Mapping[str, Any]) -> FitJob:
    """The FitJob an archive was made from, equal field for field."""
    if settings.get("format") != FORMAT:
        raise RawArchiveFormatError(
            f"raw archive format {settings.get('format')!r} is not {FORMAT!r}: "
            "not the fit inputs of a session"
        )
    fitted = settings.get("fit_job")
    if not isinstance(fitted, Mapping):
        raise RawArchiveFormatError("raw archive settings lack the fit job's settings")
    values: dict[str, Any] = {}
    for field in dataclasses.fields(FitJob):
        if field.name in arrays:
            values[field.name] = np.array(arrays[field.name], dtype=np.float64)
        elif field.name in fitted:
            value = fitted[field.name]
            values[field.name] = tuple(value) if isinstance(value, list) else value
        elif field.default is dataclasses.MISSING:
            raise RawArchiveFormatError(f"raw archive lacks {field.name!r}, which the fit needs")
    return FitJob(**values)


def mag_reference_mode(settings: Mapping[str, Any]) -> str:
    mode = settings.get("mag_reference_mode")
    if mode not in ("reference", "estimated"):
        raise RawArchiveFormatError(f"raw archive has no valid mag_reference_mode ({mode!r})")
    return str(mode)
