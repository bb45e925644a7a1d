"""Closed-form starting point: an algebraic ellipsoid fit on normalised data.

Least squares of x^T A x + g^T x = 1 over the samples (linear in A, g), solved
from the same monomial sums the LM uses. Completing the square gives the centre
u0 = -A^-1 g / 2 and (x - u0)^T A (x - u0) = 1 + u0^T A u0 =: s, hence
K^2 = A / s and b = -u0 in the paper's convention. The fit is not robust; it
only has to land LM in the right basin, which it does for biases of half the
reference and more. If the quadric is not an ellipsoid (too few or planar
samples, wild outliers) a sphere through the mean radius is used instead.

For a quadric p the geometric residual of sample x is exactly
eps = 1 - |K (x + b)|^2 = (1 - p . t(x)) / s, t(x) the quadric's terms; the
least-median subset search (icocal.calibration.subsets) scores its many
subset quadrics that way without converting each to (K, b).
"""

from __future__ import annotations

import math

import numpy as np

from icocal.calibration import small_linalg
from icocal.calibration.models import FloatArray, theta_from
from icocal.vocabulary import ModelKind

# Monomial columns (see normal_equations.monomials) used by each quadric shape:
# squares first, then (full only) the cross terms xy, xz, yz, then x, y, z.
QUADRIC_TERMS: dict[ModelKind, tuple[int, ...]] = {
    "diagonal": (4, 5, 6, 1, 2, 3),
    "full": (4, 5, 6, 7, 8, 9, 1, 2, 3),
}


_EYE3 = np.eye(3)
# (np.ix_ once, not per fit: it cost more than the solve it feeds.)
_TERM_INDEX = {
    kind: (np.ix_(terms, terms), np.array(terms)) for kind, terms in QUADRIC_TERMS.items()
}


def quadric_to_theta(p: FloatArray, kind: ModelKind) -> FloatArray | None:
    """theta of the ellipsoid x^T A x + g^T x = 1 with coefficients p, or None if not one."""
    if not np.logical_and.reduce(np.isfinite(p)):
        return None
    if kind == "diagonal":
        return _diagonal_quadric_to_theta(p)
    A = _EYE3 * p[:3]  # diag(p[:3]) (np.diag's wrapper cost more than the product)
    if kind == "full":
        A[0, 1] = A[1, 0] = p[3] / 2.0
        A[0, 2] = A[2, 0] = p[4] / 2.0
        A[1, 2] = A[2, 1] = p[5] / 2.0
    values, vectors = small_linalg.eigh(A)
    if values[0] <= 0.0:
        return None
    g = p[-3:]
    gv = vectors.T @ g
    u0 = -(vectors @ (gv / values)) / 2.0
    s = 1.0 + float(gv @ (gv / values)) / 4.0  # 1 + u0^T A u0
    if not s > 0.0:
        return None
    K = (vectors * np.sqrt(values / s)) @ vectors.T  # symmetric positive root of A / s
    return theta_from(K, -u0, kind)


def _diagonal_quadric_to_theta(p: FloatArray) -> FloatArray | None:
    """quadric_to_theta for a diagonal A = diag(p[:3]): its eigen-decomposition in closed form.

    The eigenvalues are the p_i and the eigenvectors unit axes, so every product
    with them above is exact; only s sums three terms, taken in ascending order
    of p_i as the decomposition orders them. The result is the general path's
    bit for bit (checked on the benchmark's fits) without an eigh call."""
    values = p[:3].tolist()
    g = p[3:6].tolist()
    if min(values) <= 0.0:
        return None
    order = sorted(range(3), key=values.__getitem__)
    s = 0.0
    for i in order:
        s += g[i] * (g[i] / values[i])
    s = 1.0 + s / 4.0  # 1 + u0^T A u0
    if not s > 0.0:
        return None
    scales = [math.sqrt(v / s) for v in values]
    return np.array([*scales, *(gi / vi / 2.0 for gi, vi in zip(g, values, strict=True))])


def algebraic_start(G: FloatArray, kind: ModelKind) -> FloatArray | None:
    """theta of the algebraic ellipsoid fit from monomial sums G, or None if not an ellipsoid."""
    grid, terms = _TERM_INDEX[kind]
    try:
        p = small_linalg.solve(G[grid], G[terms, 0])
    except np.linalg.LinAlgError:
        return None
    return quadric_to_theta(p, kind)


def sphere_start(x: FloatArray, weights: FloatArray, kind: ModelKind) -> FloatArray:
    """Fallback: centre at the weighted mean, scale from the mean radius."""
    total = float(weights.sum())
    centre = (weights @ x) / total
    radius = float(weights @ np.linalg.norm(x - centre, axis=1)) / total
    scale = 1.0 / radius if radius > 0.0 else 1.0
    return theta_from(np.eye(3) * scale, -centre, kind)
