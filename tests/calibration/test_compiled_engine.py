"""The compiled engine (numba) against the numpy reference: same fits, same errors.

Both implement the same algorithm; they differ only in rounding (loop order,
LU against LAPACK), which can move LM's stopping point by an iteration at the
convergence tolerance. So parameters are compared to well below what any
verdict could notice (1e-7 relative), weights to the outer loop's own
tolerance, and the loop's discrete decisions (outer iterations, settled,
which samples are outliers) exactly. That holds at the default iteration limit;
with a limit just below what LM needs, rounding can decide whether its last
step lands inside it, so such a fit may converge in one engine only.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from icocal.calibration import CalibrationError, fit
from icocal.calibration import synthetic as syn
from icocal.calibration.compiled import weights as compiled_weights
from icocal.calibration.engine_cache import cache_directory, is_compiled, source_fingerprint
from icocal.calibration.fit import FitResult
from icocal.calibration.weighting import median as reference_median
from icocal.geometry import Icosahedron
from icocal.units import STANDARD_GRAVITY

CASES = [
    (kind, method, n, outliers)
    for kind in ("diagonal", "full")
    for method in ("robust", "paper", "lm")
    for n in (20, 150, 3000)
    for outliers in (False, True)
]


def _data(kind: str, n: int, outliers: bool, seed: int) -> syn.SyntheticSet:
    rng = np.random.default_rng(seed)
    if n == 20:
        truth = syn.random_model(rng, kind, STANDARD_GRAVITY, bias_fraction=0.1)
        return syn.face_means_set(
            truth, STANDARD_GRAVITY, Icosahedron().normals, 5e-3, rng,
            outlier_count=3 if outliers else 0,
        )  # fmt: skip
    truth = syn.random_model(rng, kind, 32.0)
    return syn.sphere_set(truth, 32.0, n, 0.6, rng, outlier_fraction=0.15 if outliers else 0.0)


def _both(data: syn.SyntheticSet, **kwargs: Any) -> tuple[FitResult, FitResult]:
    args = {"sensor": "mag", "reference": data.reference, **kwargs}
    return fit(data.raw, engine="compiled", **args), fit(data.raw, engine="numpy", **args)


@pytest.mark.parametrize(("kind", "method", "n", "outliers"), CASES)
def test_compiled_and_numpy_engines_give_the_same_fit(
    kind: str, method: str, n: int, outliers: bool
) -> None:
    for seed in range(3):
        data = _data(kind, n, outliers, seed)
        a, b = _both(data, model=kind, method=method)
        ref = data.reference
        np.testing.assert_allclose(a.model.K, b.model.K, rtol=0, atol=1e-7)
        np.testing.assert_allclose(a.model.b, b.model.b, rtol=0, atol=1e-7 * ref)
        np.testing.assert_allclose(a.weights, b.weights, rtol=0, atol=1e-4)
        qa, qb = a.quality, b.quality
        assert (qa.outer_iterations, qa.weights_settled) == (
            qb.outer_iterations,
            qb.weights_settled,
        )
        # each LM run may stop one step apart (the gain test at rounding level)
        assert abs(qa.lm_iterations - qb.lm_iterations) <= qb.outer_iterations + 1
        assert qa.outlier_fraction == qb.outlier_fraction
        for name in (
            "residual_rms",
            "magnitude_error_rms_pct",
            "magnitude_error_max_pct",
            "effective_sample_count",
            "condition_number",
        ):
            assert getattr(qa, name) == pytest.approx(getattr(qb, name), rel=1e-5), name
        np.testing.assert_allclose(qa.standard_errors, qb.standard_errors, rtol=1e-5)


def test_prior_weights_and_unused_samples_are_honoured_alike() -> None:
    data = _data("full", 20, True, 7)
    rng = np.random.default_rng(7)
    prior = rng.integers(1, 5, size=20).astype(float)
    prior[[2, 11]] = 0.0  # two faces left out altogether
    a, b = _both(data, model="full", sample_weights=prior)
    np.testing.assert_allclose(a.model.K, b.model.K, atol=1e-7)
    np.testing.assert_allclose(a.model.b, b.model.b, atol=1e-7 * data.reference)
    assert a.weights[[2, 11]].tolist() == [0.0, 0.0]
    assert a.quality.outer_iterations == b.quality.outer_iterations


def _error_of(raw: np.ndarray, engine: str, **kwargs: Any) -> tuple[str, str]:
    with pytest.raises(CalibrationError) as caught:
        fit(raw, sensor="mag", reference=32.0, engine=engine, **kwargs)
    return caught.value.code, str(caught.value)


def test_both_engines_raise_the_same_errors() -> None:
    rng = np.random.default_rng(3)
    truth = syn.random_model(rng, "full", 32.0)
    directions = syn.random_directions(400, rng)
    flat = directions.copy()
    flat[:, 2] = 0.0
    flat /= np.linalg.norm(flat, axis=1, keepdims=True)
    cap = directions[directions[:, 2] > np.cos(np.radians(20.0))]
    sphere = syn.simulate(truth, 32.0, directions, 0.6, rng)
    cases = {
        "plane": (syn.simulate(truth, 32.0, flat, 0.6, rng), {}),
        "cap": (syn.simulate(truth, 32.0, cap, 0.6, rng), {"model": "full"}),
        "iteration limit": (sphere, {"max_iterations": 1, "method": "lm"}),
    }
    for name, (raw, kwargs) in cases.items():
        compiled_error = _error_of(raw, "compiled", **kwargs)
        numpy_error = _error_of(raw, "numpy", **kwargs)
        assert compiled_error[0] == numpy_error[0], name
        # Same message up to the figure it quotes (condition numbers differ in rounding).
        assert compiled_error[1].split("(")[0] == numpy_error[1].split("(")[0], name


@pytest.mark.parametrize("n", [1, 2, 20, 21, 1023, 1024, 1025, 4096])
def test_compiled_median_equals_the_reference_on_both_sides_of_its_switch(n: int) -> None:
    rng = np.random.default_rng(n)
    for values in (rng.normal(size=n), np.round(rng.normal(size=n), 1)):  # ties too
        before = values.copy()
        assert compiled_weights.median(values) == reference_median(values) == np.median(values)
        assert np.array_equal(values, before)  # the input is left alone


def test_cache_is_keyed_on_the_sources_and_its_base_follows_numba_cache_dir(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    where = cache_directory()
    assert where.parent == tmp_path
    assert where.name == source_fingerprint()
    assert len(where.name) == 16


def test_an_unwritable_cache_directory_falls_back_to_a_private_one(tmp_path: Path) -> None:
    # numba alone would fall back, silently, to its per-file cache beside the sources.
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    probe = subprocess.run(
        [sys.executable, "-c", "from icocal.calibration.compiled.jit import CACHE_DIR; "
         "print(CACHE_DIR)"],
        capture_output=True, text=True, check=True, timeout=60,
        env={**os.environ, "NUMBA_CACHE_DIR": str(blocker)},
    )  # fmt: skip
    chosen = Path(probe.stdout.strip())
    assert not chosen.is_relative_to(blocker)
    assert chosen.name == source_fingerprint() and chosen.is_dir()
    assert "not writable" in probe.stderr


def test_is_compiled_tells_a_filled_cache_from_an_empty_one(tmp_path: Path) -> None:
    from icocal.calibration import compiled  # noqa: PLC0415  # loads the kernels
    from icocal.calibration.compiled.jit import CACHE_DIR  # noqa: PLC0415

    compiled.warm()  # (loads from the cache the suite's bootstrap filled)
    assert is_compiled(CACHE_DIR)
    assert not is_compiled(tmp_path)  # a directory no warm-up has filled
    assert not is_compiled(tmp_path / "missing")
    # A marker for other kernel files (another install path, or files rewritten since,
    # which numba's own index would reject) does not count.
    stale = json.loads((CACHE_DIR / "compiled.json").read_text())
    stale[0][1] += 1  # another mtime
    (tmp_path / "compiled.json").write_text(json.dumps(stale))
    assert not is_compiled(tmp_path)
