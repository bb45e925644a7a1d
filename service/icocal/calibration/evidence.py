"""Is there evidence of outliers in a plain LM fit? (The robust method's first question.)

Down-weighting costs efficiency whenever it touches a good sample, and with
20 face means and 9 parameters (11 residual degrees of freedom) every cut
good face shows: the weights alone made the full model 1.3x worse than LM on
clean face means. So the robust method first tests LM's residuals against
what Gaussian noise would give, and keeps LM's answer unless they disagree:
on clean data the result then *is* LM's, except in the ``ALPHA`` share of
fits where the test raises a false alarm.

The tests, any one counts as evidence (rates measured on clean synthetic
data: 1.3-2.3 % false alarms on 20 face means, 0-2.7 % at N = 65-2000):

- small N (at most SMALL_SAMPLE_LIMIT samples): the largest externally
  studentised residual t_k = r_k / (s_(k) sqrt(1 - h_kk)), h the leverage in
  the (prior-)weighted fit and s_(k) the residual scale without sample k,
  against the Bonferroni bound t_{N-P-1}(1 - ALPHA / 2N). It has N - P - 1
  degrees of freedom and accounts for leverage, so its false-alarm rate holds
  at N = 20 with P = 9. Alone it is blind to several outliers that drag the
  fit together (masking), so it runs as a generalised ESD test (drop the worst
  sample, refit, test again, SEQUENTIAL_STEPS rounds), and the least-median
  search (icocal.calibration.subsets) adds a test of its own: its best subset
  cutting LM's h-th smallest distance ADOPT_RATIO-fold is evidence too.
- larger N: the largest |d - median| / (1.4826 MAD) of the signed distances
  d = eps / |grad f| (normal_equations.geometric_residuals) against the Gaussian
  Bonferroni bound Phi^-1(1 - ALPHA / 2N), widened by the MAD's own scatter
  (relative standard deviation about 1.17 / sqrt(N)) so that the false-alarm
  rate stays near ALPHA from N = 65 up. Median and MAD ignore up to half the
  samples, so many outliers cannot hide each other the way they inflate a
  standard deviation. Distances rather than eps, whose spread varies with
  direction when K is anisotropic (that made the tail test too eager).

Residuals are multiplied by sqrt(prior weight) first: a face mean over twice
the samples has half the variance.
"""

from __future__ import annotations

import math
from functools import lru_cache
from statistics import NormalDist

import numpy as np

from icocal.calibration.models import FloatArray
from icocal.calibration.weighting import MAD_TO_SIGMA, median

# Family-wise false-alarm probability of either test on clean Gaussian data
# (design choice: 1 fit in 100 takes the robust path without need).
ALPHA = 0.01
# The least-median subset fit must cut LM's h-th smallest distance this many times
# to count as evidence (and to replace the LM start): measured on 400 clean
# face-mean sets per model the best subset reached 0.27-1 of LM's score (1 %
# quantile 0.37), with 3 large outliers in 20 it was 0.01-0.07.
ADOPT_RATIO = 0.2
# Rounds of the sequential (ESD) test at small N: up to 4 of 20 faces.
SEQUENTIAL_STEPS = 4
# Widening of the large-N bound per robust sigma of MAD scatter (MAD relative
# standard deviation 1.166 / sqrt(N) for Gaussian data, Hampel et al. 1986).
MAD_SCATTER = 1.166
MAD_SCATTER_MARGIN = 2.0
_NORMAL = NormalDist()


def sequential_t_excess(
    J: FloatArray,
    eps: FloatArray,
    weights: FloatArray | None,
    n_params: int,
    steps: int,
    *,
    whiten: FloatArray | None,
) -> tuple[float, list[int]]:
    """(max over k of R_k / bound_k, the samples flagged): generalised ESD (Rosner 1983).

    R_1 is the largest |externally studentised residual|; its sample is then
    dropped, the fit redone and R_2 taken from the remaining samples, and so
    on for ``steps`` rounds. Two or three outliers that hide each other in
    R_1 (masking) stand out once one of them is gone. The refits are linear
    least squares around the given (LM) fit, each drop a rank-one downdate of
    the hat matrix H = J (J^T W J)^-1 J^T W, the residuals and the leverages;
    residual scales and bounds use each round's own sample count. Flagged: the
    samples dropped in rounds 1..k for the last round k with R_k above its bound
    (indices into the samples with positive weight). weights None: every weight 1
    (no masked or scaled copies; multiplying by 1 would change nothing).
    whiten: C with C C^T = (J^T W J)^-1 (quality.Spectrum.inverse_factor of the
    fit's own normal equations), None if that matrix is singular (no test then).

    With Z = sqrt(W) J C, H = Z Z^T, and dropping sample k changes H by
    H[:, k] H[k, :] / (1 - h_kk), the residuals by H[:, k] r_k / (1 - h_kk): every
    round needs one column of H, so the rounds run on Python floats (at most
    SMALL_SAMPLE_LIMIT samples; per round a few list passes instead of a dozen
    array operations, each of which cost more than its arithmetic here).
    """
    if whiten is None:
        return 0.0, []
    if weights is None:
        count = eps.shape[0]
        Z = J @ whiten
        r = eps
    else:
        used = np.flatnonzero(weights > 0.0)
        count = used.size
        root = np.sqrt(weights[used])
        Z = (J[used] @ whiten) * root[:, None]
        r = eps[used] * root
    r = r - Z @ (Z.T @ r)  # (zero change at LM's solution: J^T W eps = 0)
    hat = Z @ Z.T
    # 1 - h_kk per sample; a dropped sample's entry becomes infinite, which gives
    # it a statistic of 0 and no share in the scale (no masks per round).
    one_minus_h = (1.0 - hat.diagonal()).tolist()
    rss = float(r @ r)
    res = r.tolist()
    worst = 0.0
    dropped: list[int] = []
    flagged: list[int] = []
    downdates: list[tuple[float, list[float]]] = []  # (1 / (1 - h_kk), H[k, :]) per drop
    # (Each round drops exactly one active sample, so n is counted, not summed.)
    n = count
    for _ in range(steps):
        bound = t_bound(n, n_params)
        if not math.isfinite(bound):
            break
        dof = n - n_params - 1
        floor = 1e-300 + 1e-30 * rss
        # t_k^2 = q_k / s_(k)^2 with q_k = r_k^2 / (1 - h_kk) and the leave-one-out
        # scale s_(k)^2 = (rss - q_k) / dof. t^2 = q / max(rss - q, dof floor) never
        # decreases as q grows, so the largest t is at the largest q: only that
        # sample's t^2 is formed.
        q = [
            ri * ri / (oi if oi > 1e-12 else 1e-12) for ri, oi in zip(res, one_minus_h, strict=True)
        ]
        k = max(range(count), key=q.__getitem__)  # (the first largest, as argmax)
        if k in dropped:  # every active statistic 0 (all residuals zero): take an active one
            k = next(i for i in range(count) if i not in dropped)
        qk = q[k]
        t2k = qk / max(rss - qk, dof * floor)
        excess = math.sqrt(t2k * dof) / bound
        worst = max(worst, excess)
        dropped.append(k)
        n -= 1
        if excess > 1.0:
            flagged = list(dropped)
        if len(dropped) == steps:
            break  # (the last round's downdate would never be read)
        # Drop sample k: its influence leaves fit, residuals and leverages. Row k of
        # the current H: the first one's, plus the earlier drops' rank-one terms.
        column = hat[k].tolist()
        for c_j, h_j in downdates:
            scale = c_j * h_j[k]
            column = [a + scale * b for a, b in zip(column, h_j, strict=True)]
        c = 1.0 / max(one_minus_h[k], 1e-12)
        rk = res[k]
        rss -= rk * rk * c  # the residual sum of squares without sample k, refit
        shift = rk * c
        res = [ri + hk * shift for ri, hk in zip(res, column, strict=True)]
        one_minus_h = [oi - hk * hk * c for oi, hk in zip(one_minus_h, column, strict=True)]
        one_minus_h[k] = math.inf
        downdates.append((c, column))
    return worst, flagged


@lru_cache(maxsize=256)  # a pure function of small integers; stdtrit costs ~10 us a call
def t_bound(n: int, n_params: int, alpha: float = ALPHA) -> float:
    dof = n - n_params - 1
    if dof < 1:
        return math.inf
    # Imported here, not at module level: scipy.special was about 60 % of the import
    # time of `icocal fit`, and only fits of at most SMALL_SAMPLE_LIMIT samples need
    # a t quantile (they pay the import once per process, on their first call).
    from scipy.special import stdtrit  # noqa: PLC0415

    return float(stdtrit(dof, 1.0 - alpha / (2.0 * n)))


def max_robust_z(eps: FloatArray, weights: FloatArray | None, *, overwrite: bool = False) -> float:
    """Largest |r - median(r)| / (1.4826 MAD(r)), r = sqrt(w) eps over used samples.

    weights None: every weight is 1 (r = eps, no masking copies). overwrite:
    eps is scratch the caller no longer needs; medians and deviations are then
    worked out in it (none of the three statistics depends on sample order)."""
    if weights is None:
        r = eps
    else:
        used = weights > 0.0
        r = np.sqrt(weights[used]) * eps[used]
        overwrite = True  # r is our own copy
    centre = median(r, overwrite=overwrite)
    deviation = np.subtract(r, centre, out=r if overwrite else None)
    np.abs(deviation, out=deviation)
    sigma = MAD_TO_SIGMA * median(deviation, overwrite=True)
    if not sigma > 0.0:
        return math.inf if float(deviation.max()) > 0.0 else 0.0
    return float(deviation.max()) / sigma


@lru_cache(maxsize=256)
def z_bound(n: int, alpha: float = ALPHA) -> float:
    widen = 1.0 + MAD_SCATTER_MARGIN * MAD_SCATTER / math.sqrt(n)
    # (The standard library's normal quantile: it agrees with scipy.special.ndtri to
    # about 1e-15 relative and needs no scipy.special import.)
    return _NORMAL.inv_cdf(1.0 - alpha / (2.0 * n)) * widen
