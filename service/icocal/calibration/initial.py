"""Closed-form starting point: an algebraic ellipsoid fit on normalised data.

Least squares of x^T A x + g^T x = 1 over the samples (linear in A, g), solved
from the same monomial sums the LM uses. Completing the square gives the centre
u0 = -A^-1 g / 2 and (x - u0)^T A (x - u0) = 1 + u0^T A u0 =: s, hence
K^2 = A / s and b = -u0 in the paper's convention. The fit is not robust; it
only has to land LM in the right basin, which it does for biases of half the
reference and more. If the quadric is not an ellipsoid (too few or planar
samples, wild outliers) a sphere through the mean radius is used instead.
"""

from __future__ import annotations

import numpy as np

from icocal.calibration.models import FloatArray, ModelKind, positive_root, theta_from

# Monomial columns (see normal_equations.monomials) used by each quadric shape.
_DIAGONAL_TERMS = (4, 5, 6, 1, 2, 3)
_FULL_TERMS = (4, 5, 6, 7, 8, 9, 1, 2, 3)


def algebraic_start(G: FloatArray, kind: ModelKind) -> FloatArray | None:
    """theta of the algebraic ellipsoid fit from monomial sums G, or None if not an ellipsoid."""
    terms = list(_DIAGONAL_TERMS if kind == "diagonal" else _FULL_TERMS)
    lhs = G[np.ix_(terms, terms)]
    rhs = G[terms, 0]
    try:
        p = np.linalg.solve(lhs, rhs)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(p)):
        return None
    A = np.diag(p[:3])
    if kind == "full":
        A[0, 1] = A[1, 0] = p[3] / 2.0
        A[0, 2] = A[2, 0] = p[4] / 2.0
        A[1, 2] = A[2, 1] = p[5] / 2.0
    g = p[-3:]
    if np.any(np.linalg.eigvalsh(A) <= 0.0):
        return None
    u0 = -np.linalg.solve(A, g) / 2.0
    s = 1.0 + float(u0 @ A @ u0)
    if s <= 0.0:
        return None
    K = positive_root(
        np.asarray(np.linalg.cholesky(A / s), dtype=np.float64)
    )  # symmetric root of A / s
    if kind == "diagonal":
        K = np.diag(np.diag(K))
    return theta_from(K, -u0, kind)


def sphere_start(x: FloatArray, weights: FloatArray, kind: ModelKind) -> FloatArray:
    """Fallback: centre at the weighted mean, scale from the mean radius."""
    total = float(weights.sum())
    centre = (weights @ x) / total
    radius = float(weights @ np.linalg.norm(x - centre, axis=1)) / total
    scale = 1.0 / radius if radius > 0.0 else 1.0
    return theta_from(np.eye(3) * scale, -centre, kind)
