"""The analytic Jacobians and both accumulations of Gamma/Phi (eq. 26-27, 34-36)."""

import numpy as np
import pytest

from icocal.calibration.models import ModelKind
from icocal.calibration.normal_equations import (
    MomentSums,
    direct_normal_equations,
    jacobian_rows,
)


def _theta(kind: ModelKind) -> np.ndarray:
    if kind == "diagonal":
        return np.array([1.1, 0.9, 1.05, 0.2, -0.3, 0.1])
    return np.array([1.1, 0.9, 1.05, 0.03, -0.02, 0.04, 0.2, -0.3, 0.1])


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_analytic_jacobian_matches_central_differences(kind: ModelKind) -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(size=(40, 3))
    theta = _theta(kind)
    f, J = jacobian_rows(x, theta, kind)
    h = 1e-6
    for p in range(len(theta)):
        step = np.zeros_like(theta)
        step[p] = h
        numeric = (
            jacobian_rows(x, theta + step, kind)[0] - jacobian_rows(x, theta - step, kind)[0]
        ) / (2 * h)
        assert np.allclose(J[:, p], numeric, rtol=1e-6, atol=1e-8), p
    assert f.shape == (40,)


@pytest.mark.parametrize("kind", ["diagonal", "full"])
@pytest.mark.parametrize("chunk", [7, 8192])
def test_moment_sums_equal_the_papers_accumulation(kind: ModelKind, chunk: int) -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(1000, 3)) * 0.8 + 0.1
    w = rng.uniform(0, 1, 1000)
    theta = _theta(kind)
    direct = direct_normal_equations(x, w, theta, kind, 1.0, chunk_rows=chunk)
    # Same numbers without any chunking: the plain matrix form J^T W J.
    f, J = jacobian_rows(x, theta, kind)
    assert np.allclose(direct.gamma, (J * w[:, None]).T @ J)
    assert np.allclose(direct.phi, (J * w[:, None]).T @ (1.0 - f))
    sums = MomentSums(x, w, chunk_rows=chunk)
    moments = sums.normal_equations(theta, kind, 1.0)
    assert np.allclose(moments.gamma, direct.gamma, rtol=1e-10)
    assert np.allclose(moments.phi, direct.phi, rtol=1e-9, atol=1e-9)
    assert moments.cost == pytest.approx(direct.cost, rel=1e-9)
    assert sums.cost(theta, kind, 1.0) == pytest.approx(direct.cost, rel=1e-9)
