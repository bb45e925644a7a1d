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
from icocal.segmentation import ChannelStats, FaceCapture, SegmenterConfig
from icocal.segmentation.coverage import healpix_cell_count
from icocal.segmentation.transitions import BYTES_PER_SAMPLE, GyroTransition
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


# The gyroscope's transitions (FitJob.transitions) as arrays: the rates of every span one
# after another (float32, as the segmenter keeps them), each span's length, first sample
# time and rate, and its two captures, each flattened to CAPTURE_FLOATS float64s.
TRANSITION_ARRAYS = (
    "transition_gyro",
    "transition_lengths",
    "transition_t_first",
    "transition_rate_hz",
    "transition_before",
    "transition_after",
)
_CHANNELS = ("accel", "gyro", "mag", "temp")
_CHANNEL_WIDTH = {"accel": 3, "gyro": 3, "mag": 3, "temp": 1}
# face, n, t_start, t_end, excluded, angle_deg; then per channel mean, var and n.
CAPTURE_FLOATS = 6 + sum(2 * w + 1 for w in _CHANNEL_WIDTH.values())


def raw_bytes_bound(config: SegmenterConfig, floats_per_face: int, rate_hz: float) -> int:
    """The most uncompressed bytes one device's fit inputs can hold: each face captured
    once (at most FACE_COUNT rows of `floats_per_face` float64s), the magnetometer
    reservoir full (12 nside^2 cells of `mag_keep_per_cell` (3,) samples) and one
    transition per capture after the first, each at most `transition_max_s` of rates at
    `rate_hz` with its two captures. Compression only lowers it; the registry's cap
    (raw_archive.DEFAULT_CAP_BYTES) is the hard stop."""
    mag_samples = healpix_cell_count(config.mag_nside) * config.mag_keep_per_cell
    span_samples = int(config.transition_max_s * rate_hz) + 1
    per_transition = span_samples * BYTES_PER_SAMPLE + 8 * (3 + 2 * CAPTURE_FLOATS)
    return 8 * (FACE_COUNT * floats_per_face + 3 * mag_samples) + (FACE_COUNT - 1) * per_transition


def floats_per_face(arrays: Mapping[str, np.ndarray]) -> int:
    """How many float64s an archive holds per face capture (the face arrays alone)."""
    faces = len(arrays["face_numbers"])
    per_row = [
        a.size // faces
        for n, a in arrays.items()
        if n != "mag_samples" and n not in TRANSITION_ARRAYS and faces
    ]
    return sum(per_row)


def _capture_row(capture: FaceCapture) -> list[float]:
    row = [
        float(capture.face),
        float(capture.n),
        capture.t_start,
        capture.t_end,
        float(capture.excluded),
        capture.angle_deg,
    ]
    for name in _CHANNELS:
        stats: ChannelStats = getattr(capture, name)
        row += [*map(float, stats.mean), *map(float, stats.var), float(stats.n)]
    return row


def _capture_from_row(row: np.ndarray) -> FaceCapture:
    channels: dict[str, ChannelStats] = {}
    at = 6
    for name in _CHANNELS:
        w = _CHANNEL_WIDTH[name]
        mean, var = row[at : at + w].copy(), row[at + w : at + 2 * w].copy()
        channels[name] = ChannelStats(mean, var, int(row[at + 2 * w]))
        at += 2 * w + 1
    return FaceCapture(
        face=int(row[0]),
        n=int(row[1]),
        t_start=float(row[2]),
        t_end=float(row[3]),
        excluded=int(row[4]),
        angle_deg=float(row[5]),
        **channels,
    )


def _transition_arrays(transitions: tuple[GyroTransition, ...]) -> dict[str, np.ndarray]:
    rows = (CAPTURE_FLOATS,)
    return {
        "transition_gyro": np.concatenate(
            [t.gyro for t in transitions] or [np.zeros((0, 3), dtype=np.float32)]
        ).astype(np.float32, copy=False),
        "transition_lengths": np.array([t.gyro.shape[0] for t in transitions], dtype=np.int64),
        "transition_t_first": np.array([t.t_first for t in transitions], dtype=np.float64),
        "transition_rate_hz": np.array([t.rate_hz for t in transitions], dtype=np.float64),
        "transition_before": np.array(
            [_capture_row(t.before) for t in transitions], dtype=np.float64
        ).reshape(-1, *rows),
        "transition_after": np.array(
            [_capture_row(t.after) for t in transitions], dtype=np.float64
        ).reshape(-1, *rows),
    }


def _transitions(arrays: Mapping[str, np.ndarray]) -> tuple[GyroTransition, ...]:
    missing = [n for n in TRANSITION_ARRAYS if n not in arrays]
    if missing:
        raise RawArchiveFormatError(f"raw archive's transitions lack {', '.join(missing)}")
    lengths = arrays["transition_lengths"]
    ends = np.cumsum(lengths)
    gyro = np.asarray(arrays["transition_gyro"], dtype=np.float32)
    if int(ends[-1] if len(ends) else 0) != gyro.shape[0]:
        raise RawArchiveFormatError("raw archive's transition lengths do not add up")
    out = []
    for i, end in enumerate(ends):
        out.append(
            GyroTransition(
                before=_capture_from_row(arrays["transition_before"][i]),
                after=_capture_from_row(arrays["transition_after"][i]),
                t_first=float(arrays["transition_t_first"][i]),
                rate_hz=float(arrays["transition_rate_hz"][i]),
                gyro=gyro[int(end - lengths[i]) : int(end)],
            )
        )
    return tuple(out)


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
        if field.name == "transitions":
            if value:  # an archive of a bias-only job has none, as before
                arrays.update(_transition_arrays(value))
        elif isinstance(value, np.ndarray):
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
        if field.name == "transitions":
            if "transition_lengths" in arrays:
                values["transitions"] = _transitions(arrays)
        elif field.name in arrays:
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
