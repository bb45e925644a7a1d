"""The normal equations of the squared-norm cost, accumulated over chunks.

Cost (Peng et al. 2022, eq. 12 with weights of eq. 24):
    L(theta) = sum_k w_k (y - f_k)^2,  f_k = |K (x_k + b)|^2,  y = |x|^2.
LM needs Gamma = sum w_k j_k^T j_k, Phi = sum w_k j_k^T (y - f_k) (eq. 34-35).

Two exact ways to get them, both with working memory independent of N:

- ``direct_normal_equations``: the paper's recursion, vectorised over chunks of
  rows with the analytic Jacobians (eq. 26-27 for the diagonal model; the full
  model's derived below).
- ``MomentSums``: f_k is a quadratic polynomial in x_k, so f_k = m_k . a(theta)
  with m_k = (1, x, y, z, x^2, y^2, z^2, xy, xz, yz) and j_k = m_k D(theta),
  D = da/dtheta. Hence Gamma = D^T G D, Phi = D^T (y g - G a) and
  L = y^2 G_00 - 2 y a.g + a^T G a with G = sum w_k m_k^T m_k (10x10) and
  g = G[:, 0]. One pass over the data per weight set gives G; every LM
  iteration after that costs O(1) instead of O(N). Same numbers as eq. 34-36
  (the tests check it), far fewer passes.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from icocal.calibration.models import K_ENTRIES, FloatArray, k_from_theta
from icocal.vocabulary import ModelKind

CHUNK_ROWS = 8192
MONOMIAL_COUNT = 10


def chunks(n: int, size: int = CHUNK_ROWS) -> Iterable[slice]:
    if n <= size:  # one chunk (small N): no generator
        return (slice(0, n),)
    return (slice(start, min(start + size, n)) for start in range(0, n, size))


def monomials(x: FloatArray) -> FloatArray:
    """Rows (1, x, y, z, x^2, y^2, z^2, xy, xz, yz) for samples x of shape (n, 3)."""
    m = np.empty((x.shape[0], MONOMIAL_COUNT))
    m[:, 0] = 1.0
    m[:, 1:4] = x
    m[:, 4:7] = x * x
    m[:, 7] = x[:, 0] * x[:, 1]
    m[:, 8] = x[:, 0] * x[:, 2]
    m[:, 9] = x[:, 1] * x[:, 2]
    return m


def monomial_rows(x: FloatArray) -> FloatArray:
    """monomials(x).T built directly, shape (10, n): one contiguous row per monomial.

    G = M M^T on this layout was measured 2.5x faster than m.T @ m on the
    (n, 10) one at N = 2e5 (strided column writes and a transposed GEMM operand)."""
    xt = x.T
    m = np.empty((MONOMIAL_COUNT, x.shape[0]))
    m[0] = 1.0
    m[1:4] = xt
    np.multiply(xt, xt, out=m[4:7])
    np.multiply(xt[0], xt[1], out=m[7])
    np.multiply(xt[0], xt[2], out=m[8])
    np.multiply(xt[1], xt[2], out=m[9])
    return m


def _unit_perturbations(kind: ModelKind) -> FloatArray:
    E = np.zeros((len(K_ENTRIES[kind]), 3, 3))
    for p, (i, j) in enumerate(K_ENTRIES[kind]):
        E[p, i, j] = 1.0
        E[p, j, i] = 1.0
    return E


def _perturbation_map(kind: ModelKind) -> FloatArray:
    """T with (T @ K.ravel()).reshape(P_k, 3, 3) = E_p K + K E_p for every unit perturbation E_p.

    d(K K) per entry of K is linear in K; with this table it is one small matmul
    instead of a batched product, a transpose and a sum (the same products: each
    entry of T is 0, 1 or 2, so the sums round exactly as E K + (E K)^T did)."""
    E = _unit_perturbations(kind)
    eye = np.eye(3)
    # d(K K)[p, i, j] = sum_l E[p, i, l] K[l, j] + K[i, l] E[p, l, j]
    T: FloatArray = np.einsum("pil,jm->pijlm", E, eye) + np.einsum("im,plj->pijml", eye, E)
    return T.reshape(len(K_ENTRIES[kind]) * 9, 9)


# Constant tables (not state): the perturbation map of K K and the monomial positions.
_PERTURBATION: dict[str, FloatArray] = {
    kind: _perturbation_map(kind) for kind in ("diagonal", "full")
}
_DIAG_I = np.array([0, 1, 2])
_CROSS_I = np.array([0, 0, 1])
_CROSS_J = np.array([1, 2, 2])
_CROSS_FLAT = _CROSS_I * 3 + _CROSS_J  # (0, 1), (0, 2), (1, 2) of a 3x3 in row-major order
_DIAG_FLAT = _DIAG_I * 4  # (0, 0), (1, 1), (2, 2)
# _derivative's K columns: rows of its table (0: d(b^T A b), 1-3: d(A b), 4-12: d(A)
# row-major) in monomial order, and their factors: 1, 2 (A b), 1 (diagonal of A), 2
# (cross terms).
_K_TABLE_ROWS = 13
_K_ROWS = np.concatenate(([0], [1, 2, 3], 4 + _DIAG_FLAT, 4 + _CROSS_FLAT))
_K_FACTORS = np.array([1.0, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0])[:, None]


def _quadric_coefficients(A: FloatArray, b: FloatArray, Ab: FloatArray) -> FloatArray:
    """Coefficients a of (x + b)^T A (x + b) on the monomial basis.

    Assembled from Python floats, one array at the end (LM prices about ten points
    per 20-face fit; each slice assignment cost more than its arithmetic): the same
    numbers as slice by slice, since doubling is exact and b . Ab is numpy's dot."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = A.tolist()
    g0, g1, g2 = Ab.tolist()
    return np.array(
        [
            float(b @ Ab),
            2.0 * g0,
            2.0 * g1,
            2.0 * g2,
            a00,
            a11,
            a22,
            2.0 * a01,
            2.0 * a02,
            2.0 * a12,
        ]
    )


def _diagonal_coefficients(
    theta: FloatArray,
) -> tuple[FloatArray, list[float], list[float], list[float]]:
    """(a, s^2, s^2 b, theta) for the diagonal model K = diag(s): A = diag(s^2), no cross terms.

    In Python floats, one array at the end: at this size each numpy operation
    cost more than its arithmetic (LM evaluates this about a dozen times per
    20-face fit). Every product is the one the array form computed, and the
    3-term sum runs in order, as numpy's dot did (checked bit for bit)."""
    t = theta.tolist()
    s0, s1, s2_, b0, b1, b2 = t[0], t[1], t[2], t[3], t[4], t[5]
    s2 = [s0 * s0, s1 * s1, s2_ * s2_]
    s2b = [s2[0] * b0, s2[1] * b1, s2[2] * b2]
    a0 = s2b[0] * b0 + s2b[1] * b1 + s2b[2] * b2
    a = np.array(
        [a0, 2.0 * s2b[0], 2.0 * s2b[1], 2.0 * s2b[2], *s2, 0.0, 0.0, 0.0], dtype=np.float64
    )
    return a, s2, s2b, t


# What the derivative needs besides theta: (s^2, s^2 b) for the diagonal model,
# (K, A = K K, A b) for the full one.
# (Python float lists for the diagonal model, arrays for the full one.)
_Parts = tuple[Any, ...]
# (a, parts, G a, cost) at one theta (MomentSums._at).
_Evaluated = tuple[FloatArray, _Parts, FloatArray, float]


def _coefficients(theta: FloatArray, kind: ModelKind) -> tuple[FloatArray, _Parts]:
    """a(theta) and the intermediate products _derivative reuses."""
    if kind == "diagonal":
        a, s2, s2b, t = _diagonal_coefficients(theta)
        return a, (s2, s2b, t)
    n_k = len(K_ENTRIES[kind])
    K = k_from_theta(theta, kind)
    b = theta[n_k:]
    A = K @ K
    Ab = A @ b
    return _quadric_coefficients(A, b, Ab), (K, A, Ab)


def _derivative(theta: FloatArray, kind: ModelKind, parts: _Parts) -> FloatArray:
    """D = da/dtheta (10, P) from theta and _coefficients' intermediate products."""
    if kind == "diagonal":
        # Closed form of the general expressions below for K = diag(s), in Python
        # floats (same products, same order) and one array at the end.
        s2, s2b, t = parts
        rows = [0.0] * 60  # (10, 6) row-major
        for i in range(3):
            two_s = 2.0 * t[i]
            b = t[3 + i]
            rows[i] = two_s * b * b  # d(b^T A b)/ds_i
            rows[3 + i] = 2.0 * s2b[i]  # d(b^T A b)/db_i
            rows[(i + 1) * 6 + i] = 2.0 * two_s * b  # d(2 A b)_i/ds_i
            rows[(i + 1) * 6 + i + 3] = 2.0 * s2[i]  # d(2 A b)_i/db_i
            rows[(i + 4) * 6 + i] = two_s  # d(A_ii)/ds_i
        return np.array(rows, dtype=np.float64).reshape(MONOMIAL_COUNT, 6)
    K, A, Ab = parts
    n_k = len(K_ENTRIES[kind])
    b = theta[n_k:]
    dA = (_PERTURBATION[kind] @ K.reshape(-1)).reshape(n_k, 3, 3)  # d(K K) per entry of K
    dAb = dA @ b
    # The K columns of D from one table of (d(b^T A b), d(A b), d(A) row-major) per entry
    # of K: one gather and one product by the factors 1 and 2 (exact), instead of four
    # scaled, transposed block copies.
    table = np.empty((_K_TABLE_ROWS, n_k))
    table[0] = dAb @ b
    table[1:4] = dAb.T
    table[4:] = dA.reshape(n_k, 9).T
    D = np.empty((MONOMIAL_COUNT, n_k + 3))
    np.multiply(table[_K_ROWS], _K_FACTORS, out=D[:, :n_k])
    D[4:10, n_k:] = 0.0
    D[0, n_k:] = 2.0 * Ab
    D[1:4, n_k:] = 2.0 * A
    return D


def coefficients(theta: FloatArray, kind: ModelKind) -> FloatArray:
    """a(theta) (10,): f = |K (x + b)|^2 = a . m(x) on the monomial basis."""
    return _coefficients(theta, kind)[0]


def coefficients_and_derivative(
    theta: FloatArray, kind: ModelKind
) -> tuple[FloatArray, FloatArray]:
    """a(theta) (10,) and D = da/dtheta (10, P) for f = |K (x + b)|^2 = (x+b)^T K^2 (x+b)."""
    a, parts = _coefficients(theta, kind)
    return a, _derivative(theta, kind, parts)


class NormalEquations(NamedTuple):  # (a named tuple: LM builds one per step, cheaply)
    gamma: FloatArray  # J^T W J
    phi: FloatArray  # J^T W (y - f)
    cost: float  # sum w (y - f)^2


class MomentSums:
    """G = sum w m m^T over the data for one weight set (built chunk by chunk)."""

    def __init__(
        self,
        x: FloatArray,
        weights: FloatArray,
        chunk_rows: int = CHUNK_ROWS,
        rows: FloatArray | None = None,
    ) -> None:
        """rows: monomial_rows(x) if the caller keeps them (small N: Problem.rows)."""
        # A stride-0 view repeats one number; if it is 1 the product m * w is m itself.
        unit = x.shape[0] > 0 and weights.strides[0] == 0 and float(weights[0]) == 1.0
        if rows is not None and x.shape[0] <= chunk_rows:  # one chunk, its rows at hand
            # (the product itself: 0 + s is s, so no zeros to add it to)
            G = (rows if unit else rows * weights) @ rows.T
        else:
            G = np.zeros((MONOMIAL_COUNT, MONOMIAL_COUNT))
            for sl in chunks(x.shape[0], chunk_rows):
                m = monomial_rows(x[sl])
                G += (m if unit else m * weights[sl]) @ m.T
        self.G = G
        self._last: tuple[FloatArray, ModelKind, float, _Evaluated] | None = None
        self._last_derivative: tuple[FloatArray, ModelKind, FloatArray] | None = None

    @classmethod
    def from_matrix(cls, G: FloatArray) -> MomentSums:
        """Sums whose G is already known (no pass over zero rows)."""
        sums = cls.__new__(cls)
        sums.G = G
        sums._last = None
        sums._last_derivative = None
        return sums

    def reweighted(
        self,
        x: FloatArray,
        weight_change: FloatArray,
        rows: NDArray[np.intp],
        chunk_rows: int = CHUNK_ROWS,
        all_rows: FloatArray | None = None,
    ) -> MomentSums:
        """The sums after adding weight_change[i] to the weight of sample x[rows[i]].

        The outer loop changes only the weights of tail samples (the flat-topped
        kernel keeps the bulk at exactly 1), so updating G from those rows costs
        O(changed) instead of a pass over all N samples. The rows are gathered
        a chunk at a time (no copy of all changed samples at once); all_rows:
        monomial_rows(x) if the caller keeps them (then picked, not rebuilt).
        """
        change: FloatArray | None = None  # (one chunk: its product itself, 0 + s being s)
        for sl in chunks(rows.shape[0], chunk_rows):
            picked = rows[sl]
            m = monomial_rows(x[picked]) if all_rows is None else all_rows[:, picked]
            part = (m * weight_change[sl]) @ m.T
            if change is None:
                change = part
            else:
                change += part
        return MomentSums.from_matrix(self.G if change is None else self.G + change)

    def _at(self, theta: FloatArray, kind: ModelKind, y: float) -> _Evaluated:
        """(a, parts, G a, cost) at theta, kept for the last theta seen.

        LM prices a trial point (cost) and, when it accepts it, asks for the
        normal equations at the same array: the second call reuses a, G a and
        the cost instead of computing them again. Keyed on the array object
        (held here, so its id cannot be reused); the fit never writes into a
        theta it has evaluated."""
        last = self._last
        if last is not None and last[0] is theta and last[1] == kind and last[2] == y:
            return last[3]
        a, parts = _coefficients(theta, kind)
        Ga = self.G @ a
        cost = float(y * y * self.G[0, 0] - 2.0 * y * Ga[0] + a @ Ga)
        value = (a, parts, Ga, cost)
        self._last = (theta, kind, y, value)
        return value

    def cost(self, theta: FloatArray, kind: ModelKind, y: float) -> float:
        return self._at(theta, kind, y)[3]

    def coefficients(self, theta: FloatArray, kind: ModelKind) -> FloatArray:
        """a(theta): the one _at kept if it was at this array (keyed as _at is), else new."""
        last = self._last
        if last is not None and last[0] is theta and last[1] == kind:
            return last[3][0]
        return coefficients(theta, kind)

    def derivative(self, theta: FloatArray, kind: ModelKind) -> FloatArray:
        """D = da/dtheta at theta: the one normal_equations built last if it was at this
        array (the outlier tests' Jacobian at LM's solution; keyed as _at is), else from
        the products _at kept for it, else new."""
        last = self._last_derivative
        if last is not None and last[0] is theta and last[1] == kind:
            return last[2]
        priced = self._last  # (a capped LM's last accepted trial: priced, not evaluated)
        if priced is not None and priced[0] is theta and priced[1] == kind:
            return _derivative(theta, kind, priced[3][1])
        return coefficients_and_derivative(theta, kind)[1]

    def normal_equations(self, theta: FloatArray, kind: ModelKind, y: float) -> NormalEquations:
        _, parts, Ga, cost = self._at(theta, kind, y)
        D = _derivative(theta, kind, parts)
        self._last_derivative = (theta, kind, D)
        GD = self.G @ D
        gamma = D.T @ GD
        phi = (GD[0] if y == 1.0 else y * GD[0]) - D.T @ Ga  # (the fit's y is 1)
        return NormalEquations(0.5 * (gamma + gamma.T), phi, max(cost, 0.0))


def jacobian_rows(
    x: FloatArray, theta: FloatArray, kind: ModelKind
) -> tuple[FloatArray, FloatArray]:
    """f_k and the analytic Jacobian rows j_k = df_k/dtheta for samples x (n, 3).

    Diagonal (eq. 26-27): df/ds_i = 2 s_i u_i^2, df/db_i = 2 s_i^2 u_i, u = x + b.
    Full (K symmetric, c = K u, f = c.c): df/dk_ii = 2 c_i u_i,
    df/dk_ij = 2 (c_i u_j + c_j u_i) for i < j, df/db = 2 K c.
    """
    entries = K_ENTRIES[kind]
    n_k = len(entries)
    K = k_from_theta(theta[:n_k], kind)
    u = x + theta[n_k:]
    c = u @ K  # K symmetric: (K u)^T = u^T K
    f = np.einsum("ij,ij->i", c, c)
    J = np.empty((x.shape[0], n_k + 3))
    for p, (i, j) in enumerate(entries):
        J[:, p] = (
            2.0 * c[:, i] * u[:, i] if i == j else 2.0 * (c[:, i] * u[:, j] + c[:, j] * u[:, i])
        )
    J[:, n_k:] = 2.0 * (c @ K)
    return f, J


def direct_normal_equations(
    x: FloatArray,
    weights: FloatArray,
    theta: FloatArray,
    kind: ModelKind,
    y: float,
    *,
    chunk_rows: int = CHUNK_ROWS,
) -> NormalEquations:
    """Gamma, Phi and the cost by the paper's accumulation (eq. 34-35), chunk by chunk."""
    p = len(theta)
    gamma = np.zeros((p, p))
    phi = np.zeros(p)
    cost = 0.0
    for sl in chunks(x.shape[0], chunk_rows):
        f, J = jacobian_rows(x[sl], theta, kind)
        r = y - f
        wJ = J * weights[sl, None]
        gamma += wJ.T @ J
        phi += wJ.T @ r
        cost += float(weights[sl] @ (r * r))
    return NormalEquations(gamma, phi, cost)


# A row sum as a matrix-vector product: BLAS sums the three columns of a chunk
# about 2.5x faster than einsum's per-row loop (measured on 8192-row chunks).
_ONES3 = np.ones(3)


def _norm_factor(theta: FloatArray, kind: ModelKind, power: int) -> FloatArray:
    """What _squared_norms_into needs for |K^power u|^2 (power 1: f; 2: |grad f / 2|).

    Diagonal K = diag(s): the per-axis weights s^(2 power) of u_i^2; full: K^power."""
    n_k = len(K_ENTRIES[kind])
    if kind == "diagonal":
        s2 = theta[:3] * theta[:3]
        return s2 if power == 1 else s2 * s2
    K = k_from_theta(theta[:n_k], kind)
    return K if power == 1 else K @ K


def _squared_norms_into(
    u: FloatArray, kind: ModelKind, factor: FloatArray, out: FloatArray
) -> FloatArray:
    """|M u_k|^2 for rows u into ``out``, M symmetric given by factor (the diagonal
    model overwrites u with its squares; the full model leaves it as it is).

    Diagonal: sum_i w_i u_i^2 with w = factor, the squares in place and one
    product (no scaled copy of u); full: the squares of u M, summed."""
    if kind == "diagonal":
        np.square(u, out=u)
        return np.dot(u, factor, out=out)
    c = u @ factor
    np.square(c, out=c)
    return np.dot(c, _ONES3, out=out)


def squared_norm_residuals(
    x: FloatArray,
    theta: FloatArray,
    kind: ModelKind,
    y: float,
    chunk_rows: int = CHUNK_ROWS,
    *,
    out: FloatArray | None = None,
) -> FloatArray:
    """eps_k = y - |K (x_k + b)|^2 (eq. 22) for every sample (into ``out`` if given)."""
    n_k = len(K_ENTRIES[kind])
    factor = _norm_factor(theta, kind, 1)
    b = theta[n_k:]
    eps = np.empty(x.shape[0]) if out is None else out
    for sl in chunks(x.shape[0], chunk_rows):
        f = _squared_norms_into(x[sl] + b, kind, factor, eps[sl])
        np.subtract(y, f, out=f)
    return eps


def geometric_residuals(
    x: FloatArray, theta: FloatArray, kind: ModelKind, chunk_rows: int = CHUNK_ROWS
) -> FloatArray:
    """eps_k / |grad f_k|: the first-order signed distance of x_k from the ellipsoid.

    With isotropic noise on the raw reading its spread is the same for every
    sample, unlike eps, whose spread grows with |K^2 (x + b)| and so varies by
    direction when K is not a multiple of the identity (measured: a Gaussian
    tail test on eps raised false alarms at N = 2000 from 1 % to 4 %).
    """
    n_k = len(K_ENTRIES[kind])
    b = theta[n_k:]
    f_factor = _norm_factor(theta, kind, 1)
    grad_factor = _norm_factor(theta, kind, 2)  # |grad f|^2 = 4 |K K u|^2
    out = np.empty(x.shape[0])
    grad = np.empty(min(chunk_rows, x.shape[0]))
    for sl in chunks(x.shape[0], chunk_rows):
        u = x[sl] + b
        g = grad[: u.shape[0]]
        if kind == "diagonal":
            np.square(u, out=u)  # u_i^2 once, for both norms
            np.dot(u, grad_factor, out=g)
            f = np.dot(u, f_factor, out=out[sl])
        else:  # (the full model's norms leave u as it is)
            _squared_norms_into(u, kind, grad_factor, g)
            f = _squared_norms_into(u, kind, f_factor, out[sl])
        np.sqrt(g, out=g)
        g *= 2.0
        np.maximum(g, 1e-300, out=g)
        np.subtract(1.0, f, out=f)
        f /= g
    return out


def gradient_coefficients(theta: FloatArray, kind: ModelKind) -> tuple[FloatArray, FloatArray]:
    """q(theta) (10,) and Q = dq/dtheta (10, P) with |K K (x + b)|^2 = q . m(x).

    |grad f / 2|^2 = (x + b)^T K^4 (x + b) is the squared-norm polynomial of the
    model K' = K K, so q = a(theta') with theta' = (entries of K K, b), and by the
    chain rule Q = D(theta') dtheta'/dtheta: d(K K) per entry of K is the
    perturbation map, the bias passes through."""
    n_k = len(K_ENTRIES[kind])
    K = k_from_theta(theta, kind)
    A = K @ K
    theta_a = np.array([*(A[i, j] for i, j in K_ENTRIES[kind]), *theta[n_k:]])
    q, parts = _coefficients(theta_a, kind)
    D = _derivative(theta_a, kind, parts)
    dA = (_PERTURBATION[kind] @ K.reshape(-1)).reshape(n_k, 3, 3)  # d(K K) / dtheta_p
    chain = np.eye(n_k + 3)
    for row, (i, j) in enumerate(K_ENTRIES[kind]):
        chain[row, :n_k] = dA[:, i, j]
    Q: FloatArray = D @ chain
    return q, Q


def sampson_sums(
    x: FloatArray,
    theta: FloatArray,
    kind: ModelKind,
    weights: FloatArray,
    chunk_rows: int = CHUNK_ROWS,
    *,
    weights_out: FloatArray | None = None,
) -> tuple[MomentSums, FloatArray]:
    """One pass for a step on Sampson's cost sum_k w_k eps_k^2 / g_k, g_k = |K K u_k|^2.

    Returns the moment sums with weights W_k = w_k / g_k (scaled to mean 1 over the
    weighted samples: the cost's scale does not move its minimum) and
    h = sum_k W_k eps_k^2 / g_k m_k, the sums the weights' own gradient needs
    (robust.geometric_refinement). weights_out: receives the W_k themselves (for the
    paper's direct accumulation, which needs them per sample)."""
    n_k = len(K_ENTRIES[kind])
    b = theta[n_k:]
    f_factor = _norm_factor(theta, kind, 1)
    g_factor = _norm_factor(theta, kind, 2)
    G = np.zeros((MONOMIAL_COUNT, MONOMIAL_COUNT))
    h = np.zeros(MONOMIAL_COUNT)
    total = 0.0
    count = 0
    unit = weights.strides[0] == 0
    for sl in chunks(x.shape[0], chunk_rows):
        u = x[sl] + b
        g = np.empty(u.shape[0])
        eps = np.empty(u.shape[0])
        if kind == "diagonal":
            np.square(u, out=u)
            np.dot(u, g_factor, out=g)
            np.dot(u, f_factor, out=eps)
        else:
            _squared_norms_into(u, kind, g_factor, g)
            _squared_norms_into(u, kind, f_factor, eps)
        np.subtract(1.0, eps, out=eps)
        np.maximum(g, 1e-300, out=g)
        w = np.divide(1.0, g) if unit else weights[sl] / g
        if weights_out is not None:
            weights_out[sl] = w
        m = monomial_rows(x[sl])
        G += (m * w) @ m.T
        eps *= eps
        eps *= w
        eps /= g
        h += m @ eps
        total += float(w.sum())
        count += int(u.shape[0]) if unit else int(np.count_nonzero(weights[sl]))
    scale = count / total if total > 0.0 else 1.0
    if weights_out is not None:
        weights_out *= scale
    return MomentSums.from_matrix(G * scale), h * scale
