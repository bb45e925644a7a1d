"""Compiled building blocks: small solves, the quadric coefficients, moment sums, residuals.

Each function mirrors one in the numpy reference (named in its docstring) and
computes the same numbers up to rounding; loops replace the array
expressions so that a fit of 20 face means is not dominated by the cost of
calling numpy (about 1 us a call, against well under 1 us of arithmetic).

Model kinds are integers here: DIAGONAL (theta = s, b) and FULL
(theta = k_xx, k_yy, k_zz, k_xy, k_xz, k_yz, b), as in icocal.calibration.models.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from icocal.calibration.compiled.jit import kernel
from icocal.calibration.initial import QUADRIC_TERMS
from icocal.calibration.models import K_ENTRIES, FloatArray

IntArray = NDArray[np.intp]
DIAGONAL = 0
FULL = 1
MONOMIAL_COUNT = 10
# Unique entries of symmetric K in theta order, and the quadric's monomial columns
# (numba freezes these module arrays into the machine code as constants).
_ENTRY_I = np.array([i for i, _ in K_ENTRIES["full"]])
_ENTRY_J = np.array([j for _, j in K_ENTRIES["full"]])
_DIAGONAL_TERMS = np.array(QUADRIC_TERMS["diagonal"])
_FULL_TERMS = np.array(QUADRIC_TERMS["full"])


@kernel
def k_count(kind: int) -> int:
    return 3 if kind == DIAGONAL else 6


@kernel
def lu_factor(a: FloatArray, pivots: IntArray) -> bool:
    """LU with partial pivoting in place (row swaps in pivots); False on an exactly zero
    pivot, the only failure of LAPACK's getrf behind np.linalg.solve and inv."""
    n = a.shape[0]
    for col in range(n):
        pivot = col
        best = abs(a[col, col])
        for row in range(col + 1, n):
            if abs(a[row, col]) > best:
                best = abs(a[row, col])
                pivot = row
        pivots[col] = pivot
        if best == 0.0:
            return False
        if pivot != col:
            for k in range(n):
                a[col, k], a[pivot, k] = a[pivot, k], a[col, k]
        for row in range(col + 1, n):
            factor = a[row, col] / a[col, col]
            a[row, col] = factor
            if factor != 0.0:
                for k in range(col + 1, n):
                    a[row, k] -= factor * a[col, k]
    return True


@kernel
def lu_solve(lu: FloatArray, pivots: IntArray, x: FloatArray) -> None:
    """Overwrite x with the solution of (the matrix factored into lu) y = x."""
    n = lu.shape[0]
    for row in range(n):
        p = pivots[row]
        if p != row:
            x[row], x[p] = x[p], x[row]
    for row in range(n):
        total = x[row]
        for k in range(row):
            total -= lu[row, k] * x[k]
        x[row] = total
    for row in range(n - 1, -1, -1):
        total = x[row]
        for k in range(row + 1, n):
            total -= lu[row, k] * x[k]
        x[row] = total / lu[row, row]


@kernel
def solve_in_place(a: FloatArray, x: FloatArray) -> bool:
    """Solve a y = x, overwriting a with its LU factors and x with y."""
    pivots = np.empty(a.shape[0], dtype=np.intp)
    if not lu_factor(a, pivots):
        return False
    lu_solve(a, pivots, x)
    return True


@kernel
def solve(matrix: FloatArray, rhs: FloatArray) -> tuple[FloatArray, bool]:
    """np.linalg.solve for one system (inputs unchanged)."""
    x = rhs.copy()
    ok = solve_in_place(matrix.copy(), x)
    return x, ok


@kernel
def inverse(matrix: FloatArray) -> tuple[FloatArray, bool]:
    """np.linalg.inv: one factorisation, then one solve per column."""
    n = matrix.shape[0]
    lu = matrix.copy()
    pivots = np.empty(n, dtype=np.intp)
    out = np.zeros((n, n))
    if not lu_factor(lu, pivots):
        return out, False
    column = np.empty(n)
    for col in range(n):
        column[:] = 0.0
        column[col] = 1.0
        lu_solve(lu, pivots, column)
        out[:, col] = column
    return out, True


@kernel
def k_matrix(theta: FloatArray, kind: int) -> FloatArray:
    """models.k_from_theta."""
    K = np.zeros((3, 3))
    K[0, 0], K[1, 1], K[2, 2] = theta[0], theta[1], theta[2]
    if kind == FULL:
        K[0, 1] = K[1, 0] = theta[3]
        K[0, 2] = K[2, 0] = theta[4]
        K[1, 2] = K[2, 1] = theta[5]
    return K


@kernel
def _product(a: FloatArray, b: FloatArray) -> FloatArray:
    out = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            total = 0.0
            for k in range(3):
                total += a[i, k] * b[k, j]
            out[i, j] = total
    return out


@kernel
def quadric_coefficients(theta: FloatArray, kind: int) -> FloatArray:
    """normal_equations.quadric_coefficients: a with |K (x + b)|^2 = m(x) . a."""
    n_k = k_count(kind)
    K = k_matrix(theta, kind)
    A = _product(K, K)
    b = theta[n_k : n_k + 3]
    a = np.zeros(MONOMIAL_COUNT)
    for i in range(3):
        Ab = A[i, 0] * b[0] + A[i, 1] * b[1] + A[i, 2] * b[2]
        a[0] += b[i] * Ab
        a[1 + i] = 2.0 * Ab
        a[4 + i] = A[i, i]
    a[7] = 2.0 * A[0, 1]
    a[8] = 2.0 * A[0, 2]
    a[9] = 2.0 * A[1, 2]
    return a


@kernel
def coefficients_and_derivative(theta: FloatArray, kind: int) -> tuple[FloatArray, FloatArray]:
    """normal_equations.coefficients_and_derivative: a(theta) and D = da/dtheta (10, P)."""
    n_k = k_count(kind)
    K = k_matrix(theta, kind)
    A = _product(K, K)
    b = theta[n_k : n_k + 3]
    a = quadric_coefficients(theta, kind)
    D = np.zeros((MONOMIAL_COUNT, n_k + 3))
    dA = np.empty((3, 3))
    for p in range(n_k):
        i, j = _ENTRY_I[p], _ENTRY_J[p]
        # dA = E K + K E for the unit perturbation E of entry (i, j), E symmetric:
        # (E K) has row i = K[j] and row j = K[i] (one row when i == j).
        for r in range(3):
            for c in range(3):
                left = (K[j, c] if r == i else 0.0) + (K[i, c] if r == j and i != j else 0.0)
                right = (K[j, r] if c == i else 0.0) + (K[i, r] if c == j and i != j else 0.0)
                dA[r, c] = left + right
        for r in range(3):
            dAb = dA[r, 0] * b[0] + dA[r, 1] * b[1] + dA[r, 2] * b[2]
            D[0, p] += b[r] * dAb
            D[1 + r, p] = 2.0 * dAb
            D[4 + r, p] = dA[r, r]
        D[7, p] = 2.0 * dA[0, 1]
        D[8, p] = 2.0 * dA[0, 2]
        D[9, p] = 2.0 * dA[1, 2]
    for r in range(3):
        D[0, n_k + r] = 2.0 * (A[r, 0] * b[0] + A[r, 1] * b[1] + A[r, 2] * b[2])
        for c in range(3):
            D[1 + r, n_k + c] = 2.0 * A[r, c]
    return a, D


@kernel
def monomial_row(xt: FloatArray, k: int, out: FloatArray) -> None:
    """normal_equations.monomials for sample k: (1, x, y, z, x^2, y^2, z^2, xy, xz, yz)."""
    X, Y, Z = xt[0, k], xt[1, k], xt[2, k]
    out[0] = 1.0
    out[1], out[2], out[3] = X, Y, Z
    out[4], out[5], out[6] = X * X, Y * Y, Z * Z
    out[7], out[8], out[9] = X * Y, X * Z, Y * Z


@kernel
def monomials(xt: FloatArray, rows: IntArray) -> FloatArray:
    m = np.empty((rows.shape[0], MONOMIAL_COUNT))
    for r in range(rows.shape[0]):
        monomial_row(xt, rows[r], m[r])
    return m


@kernel
def _add_moments_by_row(G: FloatArray, xt: FloatArray, rows: IntArray, weights: FloatArray) -> None:
    m = np.empty(MONOMIAL_COUNT)
    upper = np.zeros((MONOMIAL_COUNT, MONOMIAL_COUNT))
    for r in range(rows.shape[0]):
        k = rows[r]
        w = weights[k]
        if w == 0.0:
            continue  # adds exactly zero
        monomial_row(xt, k, m)
        for i in range(MONOMIAL_COUNT):
            wi = w * m[i]
            for j in range(i, MONOMIAL_COUNT):
                upper[i, j] += wi * m[j]
    for i in range(MONOMIAL_COUNT):
        G[i, i] += upper[i, i]
        for j in range(i + 1, MONOMIAL_COUNT):
            G[i, j] += upper[i, j]
            G[j, i] += upper[i, j]


@kernel
def _block_moments(X: FloatArray, Y: FloatArray, Z: FloatArray, w: FloatArray) -> FloatArray:
    """sum w m m^T over one block as a (10 x B) (B x 10) matrix product (symmetric only
    up to rounding; the callers symmetrise)."""
    size = X.shape[0]
    m = np.empty((MONOMIAL_COUNT, size))
    mw = np.empty((MONOMIAL_COUNT, size))
    for r in range(size):
        m[0, r] = 1.0
        mw[0, r] = w[r]
    for r in range(size):
        m[1, r], m[2, r], m[3, r] = X[r], Y[r], Z[r]
    for r in range(size):
        m[4, r], m[5, r], m[6, r] = X[r] * X[r], Y[r] * Y[r], Z[r] * Z[r]
    for r in range(size):
        m[7, r], m[8, r], m[9, r] = X[r] * Y[r], X[r] * Z[r], Y[r] * Z[r]
    for i in range(1, MONOMIAL_COUNT):
        for r in range(size):
            mw[i, r] = w[r] * m[i, r]
    return mw @ m.T


# Below this many rows a plain loop beats the matrix product's call overhead.
_BLOCK_MIN = 256
# Rows per block of the matrix product: working memory 2 x 10 x 1024 doubles (160 kB,
# within L2; 4096-row blocks measured no faster).
_BLOCK_ROWS = 1024


@kernel
def add_moments(G: FloatArray, xt: FloatArray, rows: IntArray, weights: FloatArray) -> None:
    """G += sum over rows k of weights[k] m_k m_k^T (normal_equations.MomentSums): by row
    for a few rows, else gathered into blocks for the matrix product (about 3x faster
    per row at 1 000 rows, measured)."""
    count = rows.shape[0]
    if count < _BLOCK_MIN:
        _add_moments_by_row(G, xt, rows, weights)
        return
    total = np.zeros((MONOMIAL_COUNT, MONOMIAL_COUNT))
    for start in range(0, count, _BLOCK_ROWS):
        size = min(_BLOCK_ROWS, count - start)
        X, Y, Z, w = np.empty(size), np.empty(size), np.empty(size), np.empty(size)
        for r in range(size):
            k = rows[start + r]
            X[r], Y[r], Z[r], w[r] = xt[0, k], xt[1, k], xt[2, k], weights[k]
        total += _block_moments(X, Y, Z, w)
    G += 0.5 * (total + total.T)


@kernel
def moment_sums(xt: FloatArray, weights: FloatArray) -> FloatArray:
    """MomentSums: G = sum w m m^T over every sample (add_moments on all rows: its
    gathered blocks measured faster than products on slices of xt)."""
    G = np.zeros((MONOMIAL_COUNT, MONOMIAL_COUNT))
    add_moments(G, xt, np.arange(xt.shape[1]), weights)
    return G


@kernel
def _quadratic_parts(G: FloatArray, a: FloatArray) -> tuple[FloatArray, float]:
    """(G a, G_00 - 2 (G a)_0 + a^T G a): the cost sum w (1 - f)^2 with y = 1."""
    Ga = np.zeros(MONOMIAL_COUNT)
    for i in range(MONOMIAL_COUNT):
        total = 0.0
        for j in range(MONOMIAL_COUNT):
            total += G[i, j] * a[j]
        Ga[i] = total
    aGa = 0.0
    for i in range(MONOMIAL_COUNT):
        aGa += a[i] * Ga[i]
    return Ga, G[0, 0] - 2.0 * Ga[0] + aGa


@kernel
def moments_cost(G: FloatArray, theta: FloatArray, kind: int) -> float:
    """MomentSums.cost with y = 1."""
    return _quadratic_parts(G, quadric_coefficients(theta, kind))[1]


@kernel
def moments_normal_equations(
    G: FloatArray, theta: FloatArray, kind: int
) -> tuple[FloatArray, FloatArray, float]:
    """MomentSums.normal_equations with y = 1: Gamma = D^T G D, Phi = D^T (g - G a), cost."""
    a, D = coefficients_and_derivative(theta, kind)
    n_p = D.shape[1]
    Ga, cost = _quadratic_parts(G, a)
    GD = np.zeros((MONOMIAL_COUNT, n_p))
    for i in range(MONOMIAL_COUNT):
        for q in range(n_p):
            total = 0.0
            for j in range(MONOMIAL_COUNT):
                total += G[i, j] * D[j, q]
            GD[i, q] = total
    gamma = np.empty((n_p, n_p))
    phi = np.empty(n_p)
    for q in range(n_p):
        total = GD[0, q]
        for i in range(MONOMIAL_COUNT):
            total -= D[i, q] * Ga[i]
        phi[q] = total
        for r in range(q, n_p):
            s = 0.0
            for i in range(MONOMIAL_COUNT):
                s += D[i, q] * GD[i, r]
            gamma[q, r] = s
            gamma[r, q] = s
    return gamma, phi, max(cost, 0.0)


@kernel
def calibrated(K: FloatArray, u0: float, u1: float, u2: float) -> tuple[float, float, float]:
    """c = K u for one sample u = x + b."""
    return (
        K[0, 0] * u0 + K[0, 1] * u1 + K[0, 2] * u2,
        K[1, 0] * u0 + K[1, 1] * u1 + K[1, 2] * u2,
        K[2, 0] * u0 + K[2, 1] * u1 + K[2, 2] * u2,
    )


@kernel
def residuals(xt: FloatArray, theta: FloatArray, kind: int) -> FloatArray:
    """normal_equations.squared_norm_residuals with y = 1: eps = 1 - |K (x + b)|^2."""
    n_k = k_count(kind)
    K = k_matrix(theta, kind)
    bx, by, bz = theta[n_k], theta[n_k + 1], theta[n_k + 2]
    X, Y, Z = xt[0], xt[1], xt[2]
    eps = np.empty(xt.shape[1])
    for k in range(xt.shape[1]):
        u0, u1, u2 = X[k] + bx, Y[k] + by, Z[k] + bz
        c0, c1, c2 = calibrated(K, u0, u1, u2)
        eps[k] = 1.0 - (c0 * c0 + c1 * c1 + c2 * c2)
    return eps


@kernel
def signed_distances(xt: FloatArray, rows: IntArray, theta: FloatArray, kind: int) -> FloatArray:
    """normal_equations.geometric_residuals (and, in absolute value, subsets.distances):
    eps / |grad f|, grad f = 2 K K (x + b), for the given rows."""
    n_k = k_count(kind)
    K = k_matrix(theta, kind)
    bx, by, bz = theta[n_k], theta[n_k + 1], theta[n_k + 2]
    X, Y, Z = xt[0], xt[1], xt[2]
    out = np.empty(rows.shape[0])
    every = rows.shape[0] == xt.shape[1]  # all samples: a gather-free loop numba vectorises
    for r in range(rows.shape[0]):
        k = r if every else rows[r]
        u0, u1, u2 = X[k] + bx, Y[k] + by, Z[k] + bz
        c0, c1, c2 = calibrated(K, u0, u1, u2)
        g0, g1, g2 = calibrated(K, c0, c1, c2)  # K K u (K symmetric): grad f / 2
        grad = 2.0 * math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        out[r] = (1.0 - (c0 * c0 + c1 * c1 + c2 * c2)) / max(grad, 1e-300)
    return out


@kernel
def gradient_weights(xt: FloatArray, rows: IntArray, theta: FloatArray, kind: int) -> FloatArray:
    """normal_equations.gradient_weights: 1 / |K K (x + b)|^2, mean 1 over ``rows``."""
    n_k = k_count(kind)
    K = k_matrix(theta, kind)
    bx, by, bz = theta[n_k], theta[n_k + 1], theta[n_k + 2]
    X, Y, Z = xt[0], xt[1], xt[2]
    out = np.empty(xt.shape[1])
    for k in range(xt.shape[1]):
        u0, u1, u2 = X[k] + bx, Y[k] + by, Z[k] + bz
        c0, c1, c2 = calibrated(K, u0, u1, u2)
        g0, g1, g2 = calibrated(K, c0, c1, c2)  # K K u (K symmetric): grad f / 2
        out[k] = 1.0 / max(g0 * g0 + g1 * g1 + g2 * g2, 1e-300)
    total = 0.0
    for r in range(rows.shape[0]):
        total += out[rows[r]]
    out /= total / rows.shape[0]
    return out


@kernel
def quadric_to_theta(p: FloatArray, kind: int) -> tuple[FloatArray, bool]:
    """initial.quadric_to_theta: theta of x^T A x + g^T x = 1, or False if not an ellipsoid."""
    n_k = k_count(kind)
    theta = np.zeros(n_k + 3)
    for v in p:
        if not math.isfinite(v):
            return theta, False
    A = np.zeros((3, 3))
    A[0, 0], A[1, 1], A[2, 2] = p[0], p[1], p[2]
    if kind == FULL:
        A[0, 1] = A[1, 0] = p[3] / 2.0
        A[0, 2] = A[2, 0] = p[4] / 2.0
        A[1, 2] = A[2, 1] = p[5] / 2.0
    values, vectors = np.linalg.eigh(A)
    if values[0] <= 0.0:
        return theta, False
    n_p = p.shape[0]
    gv = np.zeros(3)  # V^T g
    for j in range(3):
        for i in range(3):
            gv[j] += vectors[i, j] * p[n_p - 3 + i]
    ratio = gv / values
    s = 1.0 + (gv[0] * ratio[0] + gv[1] * ratio[1] + gv[2] * ratio[2]) / 4.0
    if not s > 0.0:
        return theta, False
    root = np.sqrt(values / s)
    K = np.zeros((3, 3))  # V diag(root) V^T: the symmetric positive root of A / s
    for i in range(3):
        for j in range(3):
            for q in range(3):
                K[i, j] += vectors[i, q] * root[q] * vectors[j, q]
    for q in range(n_k):
        theta[q] = K[_ENTRY_I[q], _ENTRY_J[q]]
    for i in range(3):  # b = -u0 = V (V^T g / values) / 2
        theta[n_k + i] = (
            vectors[i, 0] * ratio[0] + vectors[i, 1] * ratio[1] + vectors[i, 2] * ratio[2]
        ) / 2.0
    return theta, True


@kernel
def algebraic_start(G: FloatArray, kind: int) -> tuple[FloatArray, bool]:
    """initial.algebraic_start on the quadric's terms (squares, cross terms, linear)."""
    terms = _DIAGONAL_TERMS if kind == DIAGONAL else _FULL_TERMS
    n = terms.shape[0]
    lhs = np.empty((n, n))
    rhs = np.empty(n)
    for i in range(n):
        rhs[i] = G[terms[i], 0]
        for j in range(n):
            lhs[i, j] = G[terms[i], terms[j]]
    p, ok = solve(lhs, rhs)
    if not ok:
        return np.zeros(k_count(kind) + 3), False
    return quadric_to_theta(p, kind)


@kernel
def sphere_start(xt: FloatArray, rows: IntArray, weights: FloatArray, kind: int) -> FloatArray:
    """initial.sphere_start: centre at the weighted mean, scale from the mean radius."""
    n_k = k_count(kind)
    total = 0.0
    centre = np.zeros(3)
    for r in range(rows.shape[0]):
        k = rows[r]
        total += weights[k]
        for i in range(3):
            centre[i] += weights[k] * xt[i, k]
    centre /= total
    radius = 0.0
    for r in range(rows.shape[0]):
        k = rows[r]
        d0, d1, d2 = xt[0, k] - centre[0], xt[1, k] - centre[1], xt[2, k] - centre[2]
        radius += weights[k] * math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    radius /= total
    scale = 1.0 / radius if radius > 0.0 else 1.0
    theta = np.zeros(n_k + 3)
    theta[:3] = scale
    theta[n_k : n_k + 3] = -centre
    return theta


@kernel
def positive_root(theta: FloatArray, kind: int) -> FloatArray:
    """models.positive_root of K(theta): the symmetric positive K' with K'^2 = K K^T."""
    K = k_matrix(theta, kind)
    if kind == DIAGONAL or (K[0, 1] == 0.0 and K[0, 2] == 0.0 and K[1, 2] == 0.0):
        return np.abs(K)
    values, vectors = np.linalg.eigh(_product(K, K.T))
    root = np.sqrt(np.maximum(values, 0.0))
    out = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            for q in range(3):
                out[i, j] += vectors[i, q] * root[q] * vectors[j, q]
    return out
