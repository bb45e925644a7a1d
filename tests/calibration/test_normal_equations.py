"""The analytic Jacobians and both accumulations of Gamma/Phi (eq. 26-27, 34-36)."""

import numpy as np
import pytest

from icocal.calibration.models import SensorModel, k_from_theta
from icocal.calibration.normal_equations import (
    MomentSums,
    direct_normal_equations,
    geometric_residuals,
    gradient_coefficients,
    jacobian_rows,
    monomials,
)
from icocal.vocabulary import ModelKind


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


def test_reweighted_moment_sums_equal_a_fresh_pass() -> None:
    """The outer loop updates G from the rows whose weight changed; same G as a new pass."""
    rng = np.random.default_rng(4)
    x = rng.normal(size=(500, 3))
    w0 = np.ones(500)
    w1 = w0.copy()
    moved = rng.choice(500, size=40, replace=False)
    w1[moved] = rng.uniform(0, 1, 40)
    # (chunk_rows 16: the changed rows are gathered a chunk at a time)
    updated = MomentSums(x, w0).reweighted(x, (w1 - w0)[moved], moved, chunk_rows=16)
    assert np.allclose(updated.G, MomentSums(x, w1).G, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_geometric_residuals_are_distances_to_the_ellipsoid(kind: ModelKind) -> None:
    """eps / |grad f| is, to first order, the distance of a point pushed off the ellipsoid."""
    rng = np.random.default_rng(6)
    theta = _theta(kind)
    model = SensorModel.from_theta(theta, kind)
    u = rng.normal(size=(50, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    on = model.invert(u)  # exactly on the ellipsoid |K (x + b)| = 1
    normal = (on + model.b) @ model.K @ model.K  # grad f / 2
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    offsets = rng.uniform(-1e-4, 1e-4, 50)
    pushed = on + offsets[:, None] * normal
    d = geometric_residuals(pushed, theta, kind)
    assert np.allclose(d, -offsets, rtol=1e-3, atol=1e-9)


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_gradient_coefficients_against_finite_differences(kind: ModelKind) -> None:
    """q . m(x) = |K K (x + b)|^2 and Q = dq/dtheta (the Sampson step's weight gradient)."""
    rng = np.random.default_rng(8)
    n_k = 3 if kind == "diagonal" else 6
    theta = np.concatenate([rng.uniform(0.8, 1.2, 3), rng.uniform(-0.05, 0.05, n_k - 3),
                            rng.uniform(-0.3, 0.3, 3)])  # fmt: skip
    x = rng.normal(size=(50, 3))
    q, Q = gradient_coefficients(theta, kind)
    K = k_from_theta(theta, kind)
    direct = np.linalg.norm((x + theta[n_k:]) @ K @ K, axis=1) ** 2
    assert np.allclose(monomials(x) @ q, direct, rtol=1e-12)
    step = 1e-6
    for p in range(theta.size):
        up, down = theta.copy(), theta.copy()
        up[p] += step
        down[p] -= step
        numeric = (gradient_coefficients(up, kind)[0] - gradient_coefficients(down, kind)[0]) / (
            2 * step
        )
        assert np.allclose(Q[:, p], numeric, rtol=1e-6, atol=1e-8), p
