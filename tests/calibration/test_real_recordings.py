"""The stored real recordings stay usable, and the planar ones are refused (issue 16, part 1).

benchmarks/recordings holds real hand-rotated recordings from public repositories
(benchmarks.real_recordings compares the fits on them, held out). These tests keep
that data honest: every stored file loads through the benchmark's loader, is named
in the manifest and in the README with its source, and the nearly planar ones are
refused by ``robust`` and ``paper`` with the reason that names the plane.
"""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.algebraic_ellipsoid import fit_ellipsoid
from benchmarks.real_recordings import (
    README,
    RECORDINGS,
    RECORDINGS_DIR,
    Recording,
    deviations,
    load_recording,
    raw_distances,
    training_reference,
)
from icocal.calibration import InsufficientPoseDiversityError, SensorModel, fit

FULL = [r for r in RECORDINGS if not r.planar]
PLANAR = [r for r in RECORDINGS if r.planar]
MIN_SAMPLES = 300  # "a few hundred samples each"


def test_every_stored_file_is_in_the_manifest_and_the_other_way_round() -> None:
    stored = {p.stem for p in RECORDINGS_DIR.glob("*.csv")}
    assert stored == {r.name for r in RECORDINGS}


@pytest.mark.parametrize("rec", RECORDINGS, ids=lambda r: r.name)
def test_recording_loads_and_the_readme_lists_its_source(rec: Recording) -> None:
    data = load_recording(rec.name)
    assert data.ndim == 2 and data.shape[1] == 3
    assert data.shape[0] >= MIN_SAMPLES
    assert np.isfinite(data).all()
    # readings, not a constant: every axis moves by more than a few counts
    assert (np.ptp(data, axis=0) > 10.0).all()
    readme = README.read_text()
    row = next(line for line in readme.splitlines() if f"`{rec.name}.csv`" in line)
    assert f"| {data.shape[0]} |" in row  # the README's sample count is the file's
    assert "MIT" in row or "CC" in row or "BSD" in row or "Apache" in row
    header = [ln for ln in recording_lines(rec.name) if ln.startswith("#")]
    assert any(ln.startswith("# source: https://github.com/") for ln in header)
    assert any("license:" in ln for ln in header)


def recording_lines(name: str) -> list[str]:
    return (RECORDINGS_DIR / f"{name}.csv").read_text().splitlines()


@pytest.mark.parametrize("rec", FULL, ids=lambda r: r.name)
def test_full_recordings_are_accepted_by_robust(rec: Recording) -> None:
    data = load_recording(rec.name)
    ref = training_reference(data)
    result = fit(data, sensor=rec.sensor, reference=ref, model="full", method="robust")
    # readings of one field by hand-held hobby modules: the calibrated magnitudes' median
    # error is a few % (the noisiest, qmc5883l_suarez_noisy, 4.0 %)
    median = float(np.median(np.abs(np.linalg.norm(result.model.apply(data), axis=1) / ref - 1)))
    assert median < 0.06


@pytest.mark.parametrize("method", ["robust", "paper"])
@pytest.mark.parametrize("rec", PLANAR, ids=lambda r: r.name)
def test_planar_recording_is_refused_naming_the_plane(rec: Recording, method: str) -> None:
    data = load_recording(rec.name)
    with pytest.raises(InsufficientPoseDiversityError) as caught:
        fit(
            data,
            sensor=rec.sensor,
            reference=training_reference(data),
            model="full",
            method=method,  # type: ignore[arg-type]
        )
    message = str(caught.value)
    # Both recordings are a compass turned level: the plane's normal is the module's z
    # axis, tilted about 15 degrees, and the refusal says which orientations are missing
    # (at the whole recording the 505-sample one has a ratio just above the limit and
    # is refused by the conditioning test, which names the near plane the same way).
    assert "close to one plane" in message
    assert "turned about its z axis only" in message
    assert "missing are orientations with the z axis pointing along or against" in message


def test_algebraic_baseline_recovers_an_ellipsoid_and_rejects_a_spike() -> None:
    # The benchmark's hobby-tool baseline, on a known ellipsoid in raw counts far from
    # the origin (as the QMC5883L recordings are): noiseless samples map to |x| = 1,
    # a sample at twice the field is rejected by the 2-sigma step.
    rng = np.random.default_rng(3)
    u = rng.normal(size=(400, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    shape = np.array([[900.0, 40.0, -25.0], [40.0, 1100.0, 15.0], [-25.0, 15.0, 1000.0]])
    centre = np.array([6000.0, -800.0, 4500.0])
    raw = u @ shape.T + centre
    raw[17] = 2.0 * (raw[17] - centre) + centre
    alg = fit_ellipsoid(raw)
    assert not alg.kept[17]
    magnitudes = np.linalg.norm(alg.model.apply(raw[alg.kept]), axis=1)
    assert np.abs(magnitudes - 1.0).max() < 1e-9


def test_raw_distance_score_measures_raw_units_where_the_magnitude_score_scales_them() -> None:
    # The --steps diagnosis scores held-out samples by their raw-space distance from the
    # fitted ellipsoid: with a gain of 2 along x, a raw step of 0.01 off the ellipsoid
    # along x is a magnitude error of 2 %, but a raw distance of 0.01 (over scale 1).
    model = SensorModel(np.diag([2.0, 1.0, 1.0]), np.array([0.1, -0.2, 0.3]), "full")
    r = 1.0
    on = model.invert(np.array([[r, 0.0, 0.0], [0.0, r, 0.0], [0.0, 0.0, -r]]))
    step = 0.01
    off = on + step * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
    score = raw_distances(1.0)
    assert np.allclose(score(model, r, on), 0.0, atol=1e-12)
    # First order: exact to O(step^2) relative.
    assert np.allclose(score(model, r, off), step, rtol=0.02)
    assert np.allclose(score(model, r, off) * 10.0, raw_distances(0.1)(model, r, off))
    assert np.allclose(deviations(model, r, off), [2.0 * step, step, step])
