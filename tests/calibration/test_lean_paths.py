"""The shortcuts of the fast numpy path give what the plain computations give (issue 12)."""

import tracemalloc

import numpy as np
import pytest

from icocal.calibration import fit, small_linalg
from icocal.calibration.evidence import sequential_t_excess, t_bound
from icocal.calibration.initial import algebraic_start, quadric_to_theta
from icocal.calibration.models import ModelKind, positive_root
from icocal.calibration.normal_equations import MomentSums
from icocal.calibration.outer import VIEW_ROWS, Problem
from icocal.calibration.quality import (
    condition_within,
    equilibrated_condition,
    equilibrated_spectrum,
)
from icocal.calibration.subsets import (
    coverage_rank,
    distances,
    least_median_fit,
    order_statistic,
)
from icocal.calibration.synthetic import face_means_set, random_model, sphere_set
from icocal.geometry import Icosahedron
from icocal.units import STANDARD_GRAVITY


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_cached_trial_point_gives_fresh_normal_equations(kind: ModelKind) -> None:
    """LM prices a point and then asks for its normal equations: the reuse changes nothing."""
    rng = np.random.default_rng(11)
    x = rng.normal(size=(300, 3))
    w = rng.uniform(0.2, 1.0, 300)
    n = 6 if kind == "diagonal" else 9
    thetas = [np.concatenate([np.ones(3), rng.normal(0, 0.02, n - 6), rng.normal(0, 0.1, 3)])]
    thetas.append(thetas[0] + rng.normal(0, 0.01, n))
    sums = MomentSums(x, w)
    for theta in thetas:  # a second point must not see the first one's numbers
        cost = sums.cost(theta, kind, 1.0)
        cached = sums.normal_equations(theta, kind, 1.0)
        fresh = MomentSums(x, w).normal_equations(theta.copy(), kind, 1.0)
        assert cost == fresh.cost
        assert np.array_equal(cached.gamma, fresh.gamma)
        assert np.array_equal(cached.phi, fresh.phi)


def test_direct_solves_match_numpy_and_raise_on_singular() -> None:
    rng = np.random.default_rng(12)
    for n in (6, 9):
        A = rng.normal(size=(n, n))
        A = A @ A.T + 0.1 * np.eye(n)
        b = rng.normal(size=n)
        # Bit-identical where numpy's and scipy's OpenBLAS builds pick the same kernels (the
        # AMD EPYC VMs); on an Intel Xeon they differ in the last bits, hence the tolerance.
        np.testing.assert_allclose(small_linalg.solve(A, b), np.linalg.solve(A, b), rtol=1e-12)
        np.testing.assert_allclose(small_linalg.inv(A), np.linalg.inv(A), rtol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        small_linalg.solve(np.zeros((6, 6)), np.ones(6))


def test_unit_weight_view_never_reaches_the_caller() -> None:
    """Above VIEW_ROWS the loop's unit weights are a read-only view; fit returns arrays."""
    rng = np.random.default_rng(13)
    data = sphere_set(random_model(rng, "diagonal", 32.0), 32.0, 2 * VIEW_ROWS, 0.6, rng)
    for method in ("lm", "robust"):
        r = fit(data.raw, sensor="mag", reference=32.0, method=method, record_history=True)
        assert r.weights.shape == (2 * VIEW_ROWS,) and r.weights.flags.writeable
        assert np.all(r.weights == 1.0)  # clean data: robust keeps every sample
        assert all(h.weights.flags.writeable for h in r.history)


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_peak_memory_stays_under_three_times_the_input(kind: ModelKind) -> None:
    """Issue 12's target at 200 000 samples with 10 % disturbed: peak below 3x the input."""
    rng = np.random.default_rng(14)
    data = sphere_set(random_model(rng, kind, 32.0), 32.0, 200_000, 0.6, rng, outlier_fraction=0.1)
    tracemalloc.start()
    try:
        fit(data.raw, sensor="mag", reference=32.0, model=kind)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 3.0 * data.raw.nbytes


def test_condition_proof_never_passes_a_matrix_over_the_limit() -> None:
    """condition_within is a sufficient test: True only where the eigenvalues agree, and it
    passes the well-conditioned matrices of a face-mean fit (cond about 2.5)."""
    rng = np.random.default_rng(13)
    limit = 1e3
    passed = 0
    for trial in range(400):
        p = 6 if trial % 2 else 9
        # eigenvalues spread over 10^0 .. 10^spread, spread from 0 to 5: conditions on both
        # sides of the limit, some within a few % of it
        spread = rng.uniform(0.0, 5.0)
        Q, _ = np.linalg.qr(rng.normal(size=(p, p)))
        values = 10.0 ** rng.uniform(0.0, spread, p)
        scale = np.diag(10.0 ** rng.uniform(-3.0, 3.0, p))
        gamma = scale @ (Q * values) @ Q.T @ scale
        gamma = 0.5 * (gamma + gamma.T)
        proven = condition_within(gamma, limit)
        if proven:
            assert equilibrated_condition(gamma) <= limit
            passed += 1
    assert passed > 50  # (the test is not vacuous)
    faces = np.eye(6) + 0.3 * (np.ones((6, 6)) - np.eye(6))  # cond 2.5, unit diagonal
    assert condition_within(faces, limit)
    nearly_dependent = np.eye(6)
    nearly_dependent[0, 1] = nearly_dependent[1, 0] = 0.9999  # equilibrated cond 2e4
    assert not condition_within(nearly_dependent * 7.0, limit)
    assert not condition_within(np.zeros((6, 6)), limit)


def test_sequential_t_test_matches_refits_without_the_dropped_samples() -> None:
    """The hat-matrix downdates give each round's largest externally studentised residual
    as an explicit least-squares refit without the dropped samples does, and flag the
    planted outliers."""
    rng = np.random.default_rng(14)
    n, p = 20, 6
    J = rng.normal(size=(n, p))
    r = 0.01 * rng.normal(size=n)
    r[[3, 11]] += [0.2, -0.15]  # two outliers that partly hide each other
    r -= J @ np.linalg.lstsq(J, r, rcond=None)[0]  # residuals of a fit: J^T r = 0
    spectrum = equilibrated_spectrum(J.T @ J)
    assert spectrum is not None
    strength, flagged = sequential_t_excess(J, r, None, p, 4, whiten=spectrum.inverse_factor())
    assert sorted(flagged[:2]) == [3, 11]
    # Brute force: refit without the dropped samples, then every leave-one-out statistic.
    active = list(range(n))
    worst = 0.0
    for _ in range(4):
        Ja, ya = J[active], r[active]
        res = ya - Ja @ np.linalg.lstsq(Ja, ya, rcond=None)[0]
        h = np.einsum("ij,jk,ik->i", Ja, np.linalg.inv(Ja.T @ Ja), Ja)
        q = res**2 / (1.0 - h)
        dof = len(active) - p - 1
        t = np.sqrt(q * dof / (res @ res - q))
        k = int(np.argmax(t))
        worst = max(worst, float(t[k]) / t_bound(len(active), p))
        active.pop(k)
    assert strength == pytest.approx(worst, rel=1e-9)


def test_positive_root_of_a_positive_definite_k_is_k_itself() -> None:
    """The root is taken without eigenvalues when K already is one, and by eigenvalues when
    K has an axis flipped; both square to K K^T."""
    rng = np.random.default_rng(14)
    for _ in range(50):
        K = random_model(rng, "full", 1.0).K
        assert positive_root(K) is K
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        flipped = K @ Q @ np.diag([1.0, 1.0, -1.0]) @ Q.T  # same K K^T, not positive definite
        flipped = 0.5 * (flipped + flipped.T)
        root = positive_root(flipped)
        np.testing.assert_allclose(root @ root, flipped @ flipped.T, rtol=0, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(root) > 0.0)


def _face_problem(kind: ModelKind, outliers: int, seed: int) -> tuple[Problem, np.ndarray]:
    """A normalised 20-face-mean problem (as fit builds it) and which faces are clean."""
    rng = np.random.default_rng(seed)
    truth = random_model(rng, kind, STANDARD_GRAVITY, bias_fraction=0.1)
    data = face_means_set(
        truth, STANDARD_GRAVITY, Icosahedron().normals, 5e-3, rng, outlier_count=outliers
    )
    x = (data.raw - np.median(data.raw, axis=0)) / STANDARD_GRAVITY
    prior = np.ones(20)
    return Problem(x, prior, prior > 0, kind, "moments", 8192, 100), data.inlier


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_tested_residuals_agree_with_the_per_sample_ones(kind: ModelKind) -> None:
    """The monomial form 1 - a . m that the tests and the report read is the same eps to
    rounding (f is about 1, so 1e-15 absolute)."""
    problem, _ = _face_problem(kind, 0, 15)
    start = algebraic_start(MomentSums(problem.x, problem.prior).G, kind)
    assert start is not None
    cost = problem.cost_for(problem.prior)
    outcome = problem.lm(start, cost, 100)
    for c in (cost, None):
        tested = problem.tested_residuals(outcome.theta, c)
        np.testing.assert_allclose(tested, problem.residuals(outcome.theta), rtol=0, atol=1e-15)


@pytest.mark.parametrize("kind", ["diagonal", "full"])
def test_search_names_the_samples_its_start_explains_best(kind: ModelKind) -> None:
    """The concentration step's samples, from the search's squared distances, are the h
    nearest to the adopted ellipsoid by its own distances, and leave the planted outliers
    out."""
    for seed in range(16, 22):
        problem, inlier = _face_problem(kind, 3, seed)
        found = least_median_fit(problem.x, kind)
        assert found.quadric is not None and found.squared_distances is not None
        theta = quadric_to_theta(found.quadric, kind)
        assert theta is not None
        distance = distances(problem.x, theta, kind)
        rank = coverage_rank(20, 6 if kind == "diagonal" else 9)
        nearest = found.squared_distances <= found.squared_score
        assert np.array_equal(nearest, distance <= order_statistic(distance, rank))
        assert np.count_nonzero(nearest) == rank
        assert not np.any(nearest & ~inlier)
        assert found.score == pytest.approx(float(order_statistic(distance, rank)), rel=1e-9)
