"""The hobby-tool baseline: an algebraic least-squares ellipsoid with 2-sigma rejection.

What hobby calibration tools do, in its plainest form: fit the general quadric

    a x^2 + b y^2 + c z^2 + 2 f y z + 2 g x z + 2 h x y + 2 p x + 2 q y + 2 r z = 1

by ordinary least squares (its algebraic residual, not a geometric one), read the
centre and the shape matrix off it, reject the samples whose algebraic residual
lies more than 2 standard deviations from the mean residual, and refit on the rest
(once, as with Magneto's 2-sigma rejection option; or until the kept set stops
changing). Magneto itself (sailboatinstruments.blogspot.com, 2011) solves the
ellipsoid-specific constrained form of the same algebraic fit (Li and Griffiths,
2004); many Arduino and Python scripts use this unconstrained one. The calibration
is calibrated = M^(1/2) (x - centre), with |calibrated| = 1 on the fitted
ellipsoid: its field magnitude is 1.

The fit runs on samples shifted to their mean and divided by their RMS distance
from it: the right-hand side 1 normalises the quadric's constant term, which
depends on where the origin is, and at the samples' mean it is about -r^2 for
every recording (a tool working in raw counts far from the origin gets a
differently weighted, worse-conditioned fit). This is a benchmark baseline, not
part of icocal: icocal's own fit is icocal.calibration.fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icocal.calibration import SensorModel
from icocal.calibration.models import FloatArray

REJECT_SIGMAS = 2.0
MAX_ROUNDS = 20  # rejection rounds when iterating until stable


class NotAnEllipsoidError(ValueError):
    """The least-squares quadric is not an ellipsoid (its shape matrix is not positive)."""


@dataclass(frozen=True)
class AlgebraicFit:
    model: SensorModel  # calibrated = K (raw + b), |calibrated| = 1 on the ellipsoid
    kept: np.ndarray  # boolean mask of the samples of the last fit
    rounds: int  # fits made (1 + rejection rounds)


def _design(xn: FloatArray) -> FloatArray:
    x, y, z = xn[:, 0], xn[:, 1], xn[:, 2]
    return np.column_stack(
        [x * x, y * y, z * z, 2 * y * z, 2 * x * z, 2 * x * y, 2 * x, 2 * y, 2 * z]
    )


def _quadric(xn: FloatArray) -> FloatArray:
    """The least-squares coefficients v of design(xn) v = 1."""
    v, *_ = np.linalg.lstsq(_design(xn), np.ones(xn.shape[0]), rcond=None)
    return np.asarray(v, dtype=np.float64)


def _model(v: FloatArray, mean: FloatArray, scale: float) -> SensorModel:
    a, b, c, f, g, h, p, q, r = v
    A = np.array([[a, h, g], [h, b, f], [g, f, c]])
    centre = -np.linalg.solve(A, np.array([p, q, r]))
    # (x - centre)^T A (x - centre) = 1 + centre^T A centre on the fitted surface
    M = A / (1.0 + centre @ A @ centre)
    values, vectors = np.linalg.eigh(M)
    if not values[0] > 0.0:
        raise NotAnEllipsoidError(
            f"the least-squares quadric is not an ellipsoid (shape eigenvalues {values})"
        )
    root = (vectors * np.sqrt(values)) @ vectors.T
    # back from normalised coordinates x_n = (x - mean) / scale
    return SensorModel(root / scale, -(mean + scale * centre), "full")


def fit_ellipsoid(raw: FloatArray, *, until_stable: bool = False) -> AlgebraicFit:
    """Fit, reject at 2 sigma of the algebraic residual, refit (once or until stable)."""
    data = np.asarray(raw, dtype=np.float64)
    mean = data.mean(axis=0)
    scale = float(np.sqrt(((data - mean) ** 2).sum(axis=1).mean()))
    xn = (data - mean) / scale
    design = _design(xn)
    kept = np.ones(data.shape[0], dtype=bool)
    v = _quadric(xn)
    rounds = 1
    while True:
        residual = design @ v - 1.0
        # mean and sigma over the samples of the last fit, as Magneto computes them
        mu, sigma = residual[kept].mean(), residual[kept].std()
        new_kept = np.abs(residual - mu) <= REJECT_SIGMAS * sigma
        if np.array_equal(new_kept, kept) or new_kept.sum() < 9:
            break
        kept = new_kept
        v = _quadric(xn[kept])
        rounds += 1
        if not until_stable or rounds > MAX_ROUNDS:
            break
    return AlgebraicFit(_model(v, mean, scale), kept, rounds)
