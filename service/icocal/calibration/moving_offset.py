"""Is the offset moving in time? A segment-wise test on the time-ordered samples.

A field offset that drifts over part of a recording (a vehicle parking beside the
bench, a magnetised tool put down on it) cannot be seen by a fit that treats the
samples as exchangeable: along one direction it changes |x| only for the samples
that point along it, so sample by sample it looks like noise, and the fit takes
its mean into the bias (benchmarks.fit: 6-18x the likelihood limit's error with
the last 30 % drifting to 8x the noise). It shows in the samples' time order: a
stretch of consecutive samples shares one shift of the bias.

The test (``moving_offset_segment``): split the samples, in the order given (the
session hands them in time order, icocal.segmentation.mag_buffer), into S
consecutive segments; in each, with K fixed at the fit, the signed distances
d_k = eps_k / |grad f_k| are to first order n_k . beta + noise, n_k the unit
normal of the ellipsoid at sample k and beta the segment's bias shift. So each
segment gives A = sum w n n^T, g = sum w n d, its own shift beta = A^+ g and its
own noise variance s^2 about it (noise of any size is measured per segment, not
assumed: a disturbed stretch is noisier), hence cov(g) = B = s^2 sum w^2 n n^T. A
segment is compared with the common shift of the others, c = A_rest^-1 g_rest:
its score u = g_s - A_s c has covariance C = B_s + A_s A_rest^-1 B_rest A_rest^-1
A_s, and u^T C^+ u, with s^2 estimated from the segment's rows, is dof times an
F(dof, rows - dof) variable, dof the directions C has. A segment of one hold (one
orientation, as a session records them) constrains the shift along its normal
only: C then has rank 1 and the test has one degree of freedom, so it is neither
blind there nor falsely sure about the other two. Bound: that F quantile at
1 - ALPHA / S (Bonferroni over the segments).

Like the generalised ESD test at small N (icocal.calibration.evidence) it runs in
rounds (icocal.calibration.robust.without_moving_offsets): the segment furthest
above its bound is dropped, the fit redone without it (K as well), and the test
repeated, so a drift that pulled the whole fit does not hide (every clean segment
then shows the pull's opposite; the drifted ones show more). The time neighbours
of a dropped stretch are tested first, against the bound for those few tests. At
most a minority of segments is dropped: the offset the majority shares is the
calibration's.

On samples in no particular order every segment is a random draw of the whole
set, and on clean sets the test fires in fewer than ALPHA of them (measured on
LM fits of 300 clean sets each: 1 at N = 2 000, 1 at N = 6 000;
tests/calibration/test_moving_offset.py).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from icocal.calibration.models import K_ENTRIES, FloatArray, k_from_theta
from icocal.vocabulary import ModelKind

BoolArray = NDArray[np.bool_]

# Segments at most, and the fewest rows one may have (design choices, measured on
# benchmarks.fit's drift scenario: more and shorter segments locate the start of a
# drift better, fewer and longer ones see a smaller shift; 32 and 64 rows balance
# the two at N = 2 000, and at N = 20 000 the segments are 625 rows long). Below
# MIN_SEGMENTS segments there is no majority to compare against: no test.
MAX_SEGMENTS = 32
MIN_SEGMENT_ROWS = 64
MIN_SEGMENTS = 5
# Rows of a segment the sums read at most: longer segments are read at a stride
# (every k-th sample, time order kept). With 1 024 rows a segment's shift is known
# to 5 % of the noise per axis, far below what moves a fit; reading all 6 250 rows
# of a 200 000-sample set's segments cost 10 ms a test (measured under load 5),
# more than a tenth of the whole robust fit.
MAX_SEGMENT_ROWS = 1024
# Family-wise false-alarm probability over the segments of a clean set (design
# choice, a tenth of the outlier tests' evidence.ALPHA: a false alarm drops a
# segment of a clean set and moves its fit, measured on benchmarks.fit's clean sets
# at 1 %: one of the 12 clean sets of 20 000 samples lost a segment, its bias error
# up by 9 %; a drift worth dropping is many times the noise, and the neighbours of
# a dropped stretch are tested with a bound for a few tests, not for S).
ALPHA = 1e-3
# A direction of a segment's score covariance counts when its eigenvalue is at
# least this share of the largest: a single hold's samples share one normal to
# within the noise, and the other two directions hold only rounding and noise.
RANK_TOLERANCE = 1e-2
# Largest lag-1 correlation the variance allowance takes (serial_inflation): 0.95
# inflates the variance 39-fold, beyond which a segment of 64 rows holds less than
# two independent samples and is better not tested at all than tested on a guess.
MAX_SERIAL_CORRELATION = 0.95


@lru_cache(maxsize=512)
def t2_bound(dof: int, rows: int, segments: int, alpha: float = ALPHA) -> float:
    """Quantile at 1 - alpha / segments of dof F(dof, rows - dof): the statistic of a shift in
    dof directions with the noise variance estimated from the segment's rows."""
    if rows <= dof + 1:
        return math.inf
    # Imported here: only fits of more than MIN_SEGMENTS x MIN_SEGMENT_ROWS samples
    # need it (as evidence.t_bound does for small N).
    from scipy.special import fdtri  # noqa: PLC0415

    return dof * float(fdtri(dof, rows - dof, 1.0 - alpha / segments))


def segment_bounds(n: int) -> NDArray[np.intp] | None:
    """Row boundaries of the segments (S + 1 of them), or None when n is too small."""
    count = min(MAX_SEGMENTS, n // MIN_SEGMENT_ROWS)
    if count < MIN_SEGMENTS:
        return None
    bounds: NDArray[np.intp] = np.linspace(0, n, count + 1).astype(np.intp)
    return bounds


def segment_sums(
    x: FloatArray,
    theta: FloatArray,
    kind: ModelKind,
    weights: FloatArray,
    bounds: NDArray[np.intp],
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.intp], float]:
    """(A, g, B, rows) per segment: (S, 3, 3), (S, 3), (S, 3, 3), (S,) (module doc), and
    the variance inflation for the residuals' serial correlation (serial_inflation),
    already applied to B; a segment's rows count as rows / inflation independent ones.

    x: normalised samples, theta: the fit there, weights: per sample (0: not used).
    One pass over the samples, a segment at a time (a segment's few arrays are the
    only working memory). B = s^2 sum w^2 n n^T with s^2 the segment's residual
    variance about its own shift beta = A^+ g, from the sums alone: the weighted
    residual sum of squares is sum w d^2 - g . beta, so no second pass is needed."""
    n_k = len(K_ENTRIES[kind])
    K = k_from_theta(theta[:n_k], kind)
    M = K.T @ K  # f = u^T M u, grad f = 2 M u (M symmetric)
    b = theta[n_k:]
    count = bounds.shape[0] - 1
    A = np.zeros((count, 3, 3))
    g = np.zeros((count, 3))
    A2 = np.zeros((count, 3, 3))  # sum w^2 n n^T
    squares = np.zeros(count)  # sum w d^2
    totals = np.zeros(count)  # sum w
    rows = np.zeros(count, dtype=np.intp)
    # Lag-1 sums of each segment's rows read, for the residuals' serial correlation
    # (serial_inflation): sum z_k z_k+1, sum (n_k z_k+1 + n_k+1 z_k), sum n_k n_k+1^T,
    # with z = sqrt(w) d and n the sqrt(w)-scaled unit normals.
    lag_dd = np.zeros(count)
    lag_nd = np.zeros((count, 3))
    lag_nn = np.zeros((count, 3, 3))
    unit = weights.strides[0] == 0 and float(weights[0]) == 1.0

    stride = max(1, -(-int(bounds[1] - bounds[0]) // MAX_SEGMENT_ROWS))
    for s in range(count):
        sl = slice(int(bounds[s]), int(bounds[s + 1]), stride)
        u = x[sl] + b
        v = u @ M  # half the gradient; n = v / |v|
        size = np.einsum("ij,ij->i", v, v)  # |v|^2
        d = np.einsum("ij,ij->i", u, v)
        np.subtract(1.0, d, out=d)
        np.maximum(size, 1e-300, out=size)
        root = np.sqrt(size)
        d /= 2.0 * root  # the signed distances
        if unit:
            w_over = 1.0 / size
            A[s] = (v * w_over[:, None]).T @ v
            g[s] = v.T @ (d / root)
            squares[s] = float(d @ d)
            rows[s] = d.shape[0]
            totals[s] = float(rows[s])
            z = d
            normals = v / root[:, None]
        else:
            w = weights[sl]
            A[s] = (v * (w / size)[:, None]).T @ v
            g[s] = v.T @ (w * d / root)
            squares[s] = float(w @ (d * d))
            rows[s] = int(np.count_nonzero(w))
            totals[s] = float(w.sum())
            A2[s] = (v * (w * w / size)[:, None]).T @ v
            root_w = np.sqrt(w)
            z = root_w * d
            normals = v * (root_w / root)[:, None]
        lag_dd[s] = float(z[:-1] @ z[1:])
        lag_nd[s] = normals[:-1].T @ z[1:] + normals[1:].T @ z[:-1]
        lag_nn[s] = normals[:-1].T @ normals[1:]
    if unit:
        A2 = A  # (w^2 = w = 1)
    # Each segment's own shift, its residual variance (three fitted numbers), and B.
    # The variance is the weighted mean square, sum w r^2 / sum w, corrected for the
    # three fitted numbers: the noise variance of a sample of weight 1 whether the
    # weights down-weight samples of one noise (the outer loop's) or are inverse
    # variances (prior weights: a face mean over twice the samples); B = s^2 sum
    # w^2 n n^T is then cov(g) in both (in the second exactly where a segment's
    # weights are equal).
    shifts = np.einsum("sij,sj->si", _pseudo_inverse(A), g)
    residual = np.maximum(squares - np.einsum("si,si->s", g, shifts), 0.0)
    dof_share = np.maximum(rows - 3, 1) / np.maximum(rows, 1)
    variance = residual / np.maximum(totals * dof_share, 1e-300)
    # Residuals about each segment's own shift, r = d - n . beta, lag-1 products summed
    # from the sums above: sum r_k r_k+1 = lag_dd - beta . lag_nd + beta^T lag_nn beta.
    lagged = (
        lag_dd
        - np.einsum("si,si->s", shifts, lag_nd)
        + np.einsum("si,sij,sj->s", shifts, lag_nn, shifts)
    )
    inflation = serial_inflation(float(lagged.sum()), float(residual.sum()))
    B = (variance * inflation)[:, None, None] * A2
    return A, g, B, rows, inflation


def serial_inflation(lagged: float, squares: float) -> float:
    """How much serial correlation inflates the variance of a segment's sums.

    With residuals correlated from one sample to the next (a hand-held recording:
    a model error that varies smoothly with the direction, swept smoothly; measured
    lag-1 correlation 0.77 on a real AK8963 recording, benchmarks.real_recordings,
    against 0 for the simulator's independent noise), a sum of n of them varies as
    one of about n (1 - rho) / (1 + rho) independent ones (the AR(1) approximation),
    so the test would take smooth model error for moving offsets. rho is pooled over
    the segments, about each segment's own shift (a shifted segment's residuals
    then stay uncorrelated); negative values are taken as 0, and rho is capped at
    MAX_SERIAL_CORRELATION."""
    if squares <= 0.0:
        return 1.0
    rho = min(max(lagged / squares, 0.0), MAX_SERIAL_CORRELATION)
    return (1.0 + rho) / (1.0 - rho)


def _pseudo_inverse(A: FloatArray) -> FloatArray:
    """Stacked pseudo-inverses of symmetric 3 x 3 matrices, directions below
    RANK_TOLERANCE of the largest left out (a single hold's segment: one direction)."""
    values, vectors = np.linalg.eigh(A)
    keep = values > RANK_TOLERANCE * np.maximum(values[:, -1:], 1e-300)
    inverse_values = np.where(keep, 1.0 / np.where(keep, values, 1.0), 0.0)
    out: FloatArray = (vectors * inverse_values[:, None, :]) @ np.swapaxes(vectors, 1, 2)
    return out


def _statistics(
    A: FloatArray, g: FloatArray, B: FloatArray, active: BoolArray
) -> tuple[FloatArray, NDArray[np.intp]]:
    """(statistic, degrees of freedom) of each active segment against the other active
    ones (0, 0 for the inactive); the S small systems batched (stacked 3 x 3 inverses
    and eigen-decompositions)."""
    count = A.shape[0]
    index = np.flatnonzero(active)
    A_s, g_s, B_s = A[index], g[index], B[index]
    A_rest = A_s.sum(axis=0) - A_s
    B_rest = B_s.sum(axis=0) - B_s
    t2 = np.zeros(count)
    dofs = np.zeros(count, dtype=np.intp)
    try:
        inverse = np.linalg.inv(A_rest)
    except np.linalg.LinAlgError:  # the others together miss a direction: no test
        return t2, dofs
    c = np.einsum("sij,sj->si", inverse, g_s.sum(axis=0) - g_s)  # the others' shift
    score = g_s - np.einsum("sij,sj->si", A_s, c)
    spread = A_s @ inverse
    C = B_s + spread @ B_rest @ np.swapaxes(spread, 1, 2)
    values, vectors = np.linalg.eigh(C)
    largest = np.maximum(values[:, -1:], 1e-300)
    keep = (values > RANK_TOLERANCE * largest) & (values > 0.0)
    projected = np.einsum("sji,sj->si", vectors, score)
    safe = np.where(keep, values, 1.0)
    t2[index] = np.where(keep, projected * projected / safe, 0.0).sum(axis=1)
    dofs[index] = keep.sum(axis=1)
    return t2, dofs


def moving_offset_segment(
    x: FloatArray,
    theta: FloatArray,
    kind: ModelKind,
    weights: FloatArray,
    gone: BoolArray | None = None,
) -> int | None:
    """The segment to drop next (an index into segment_bounds), or None.

    x: normalised samples in time order, theta: the fit, weights: the fit's weight
    per sample (prior x outer; 0 for samples it does not use: a segment left with
    too few is not tested). gone: the segments dropped so far, whose weights the
    caller has set to 0. The caller drops the segment, refits and asks again
    (icocal.calibration.robust.without_moving_offsets): with K refitted each round, a
    drift that K partly absorbed (few orientations, as in a session's holds) stops
    making the clean segments look shifted.

    Which segment: a neighbour in time of a dropped one, if one is above the bound
    for the at most two neighbours of each dropped stretch (an offset that moved
    over one stretch likely moved over the next as well: that is a family of a few
    tests, not of all S, so the smaller shift where a drift begins is found),
    otherwise the segment furthest above its bound for all S segments."""
    bounds = segment_bounds(x.shape[0])
    if bounds is None:
        return None
    count = bounds.shape[0] - 1
    A, g, B, rows, inflation = segment_sums(x, theta, kind, weights, bounds)
    active = rows > MIN_SEGMENT_ROWS // 2
    # The F bound's denominator degrees of freedom: the independent samples a segment's
    # rows are worth (at least 2, so a strongly correlated set is tested conservatively).
    independent = np.maximum((rows / inflation).astype(np.intp), 2)
    if gone is not None:
        active &= ~gone
    if np.count_nonzero(active) < MIN_SEGMENTS:
        return None
    t2, dofs = _statistics(A, g, B, active)
    if gone is not None and gone.any():
        beside = np.zeros(count, dtype=bool)
        beside[:-1] |= gone[1:]
        beside[1:] |= gone[:-1]
        beside &= active
        candidates = np.flatnonzero(beside)
        excess = [
            t2[s] / t2_bound(int(dofs[s]), int(independent[s]), candidates.size) if dofs[s] else 0.0
            for s in candidates.tolist()
        ]
        if excess and max(excess) > 1.0:
            return int(candidates[int(np.argmax(excess))])
    excess_all = np.zeros(count)
    for s in np.flatnonzero(active & (dofs > 0)).tolist():
        excess_all[s] = t2[s] / t2_bound(int(dofs[s]), int(independent[s]), count)
    worst = int(np.argmax(excess_all))
    return worst if excess_all[worst] > 1.0 else None
