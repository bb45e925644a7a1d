"""Outer-loop weight rules of the iterative weighting (Peng et al. 2022, eq. 22-24).

(The robust method uses its rule only once icocal.calibration.evidence has found
outliers; on clean data it returns plain LM's fit.)

``paper``: mu = mean(eps), sigma = std(eps), w = exp(-(|eps - mu| / (kappa sigma))^2)
(eq. 23-24). The outliers inflate mean and std, so they keep part of their weight.

``robust``: location and scale that outliers cannot drag: mu = median(eps),
sigma = 1.4826 MAD(eps) (consistent with the standard deviation for Gaussian
noise). The kernel is flat up to ``INLIER_HALF_WIDTH`` robust sigmas and falls
off as the paper's Gaussian beyond: w = exp(-(max(|z| - c, 0) / kappa)^2),
z = (eps - mu) / sigma. Why the flat top: the paper's kernel with kappa = 2
down-weights good samples too; for Gaussian residuals its asymptotic
efficiency is (1 + 4a)^1.5 / (1 + 2a)^3 with a = 1/kappa^2, i.e. 0.84, or
about 9 % more error than plain LM when noise dominates (measured: 10-14 %
on low-noise data). With the flat top every sample within c sigmas counts
fully: measured 0.5 % above LM at N = 3000 and 3-4 % at N = 20 face means
(300 trials), while on 15 % scattered outliers it stays within 1.2x of an
oracle that knows the inliers. (With large noise the squared-norm cost is
itself biased and any tail down-weighting helps; there both kernels beat LM.)
"""

from __future__ import annotations

import numpy as np

from icocal.calibration.models import FloatArray

# 1 / Phi^-1(3/4): makes the MAD a consistent estimate of a Gaussian sigma.
MAD_TO_SIGMA = 1.4826
# Robust z up to which a sample keeps full weight (design choice, see module doc).
INLIER_HALF_WIDTH = 2.0
# With few samples the MAD itself scatters (about +-25 % at N = 20), so good
# samples cross 2 sigma more often; the flat top is widened there.
SMALL_SAMPLE_COUNT = 64
SMALL_SAMPLE_HALF_WIDTH = 2.5


# Up to this many rows a sort is cheaper than partition and maximum (measured at N = 20).
SORT_ROWS = 64


def paper_weights(eps: FloatArray, kappa: float) -> FloatArray:
    mu = float(np.mean(eps))
    sigma = float(np.std(eps))
    if sigma <= 0.0:
        return np.ones_like(eps)
    # exp(-(|eps - mu| / (kappa sigma))^2), each step in one buffer (no (N,) temporaries).
    w: FloatArray = np.subtract(eps, mu)
    np.abs(w, out=w)
    w /= kappa * sigma
    np.square(w, out=w)
    np.negative(w, out=w)
    np.exp(w, out=w)
    return w


def median(values: FloatArray, *, overwrite: bool = False) -> float:
    """Median of a 1-D array by partition (np.median's overhead dominates at N = 20).

    overwrite: partition ``values`` in place instead of a copy (the caller's
    scratch; its order changes, its contents do not)."""
    n = values.shape[0]
    k = n // 2
    if n <= SORT_ROWS:  # (a sort: cheaper than partition and maximum here, the same values)
        ordered = values if overwrite else values.copy()
        ordered.sort()
        return float(ordered[k]) if n % 2 else 0.5 * float(ordered[k - 1] + ordered[k])
    if overwrite:
        values.partition(k)
        part = values
    else:
        part = np.partition(values, k)
    if n % 2:
        return float(part[k])
    # One kth and the maximum below it: np.partition with two kth values was
    # measured 8x slower (0.20 ms against 0.025 ms at N = 20 000).
    return 0.5 * float(part[:k].max() + part[k])


def column_medians(values: FloatArray) -> FloatArray:
    """Per-column medians of an (N, k) array, one partition for all columns."""
    n = values.shape[0]
    k = n // 2
    if 0 < n <= SORT_ROWS:  # (the same order statistics, so the same medians)
        ordered = np.sort(values, axis=0)
        if n % 2:
            middle: FloatArray = ordered[k]
            return middle
        small: FloatArray = 0.5 * (ordered[k - 1] + ordered[k])
        return small
    if n % 2:
        odd: FloatArray = np.partition(values, k, axis=0)[k]
        return odd
    part = np.partition(values, k, axis=0)
    even: FloatArray = 0.5 * (part[:k].max(axis=0) + part[k])
    return even


def _robust_scale_and_deviation(eps: FloatArray) -> tuple[float, float, FloatArray, FloatArray]:
    """(mu, sigma, |eps - mu|, scratch): the scratch buffer held the partitions.

    Two (N,) buffers instead of four (two partition copies, the deviations, the
    weights): at N = 200 000 each fresh one costs page faults as well as memory."""
    scratch = eps.copy()
    mu = median(scratch, overwrite=True)
    deviation = np.subtract(eps, mu)
    np.abs(deviation, out=deviation)
    np.copyto(scratch, deviation)
    sigma = MAD_TO_SIGMA * median(scratch, overwrite=True)
    # max |eps| without a temporary (the reductions themselves: .max()'s wrapper cost more)
    largest = max(float(np.maximum.reduce(eps)), -float(np.minimum.reduce(eps)))
    floor = 1e-12 * max(largest, 1e-300)
    return mu, max(sigma, floor), deviation, scratch


def robust_weights(eps: FloatArray, kappa: float) -> FloatArray:
    _, sigma, deviation, scratch = _robust_scale_and_deviation(eps)
    c = SMALL_SAMPLE_HALF_WIDTH if eps.size <= SMALL_SAMPLE_COUNT else INLIER_HALF_WIDTH
    # The flat top keeps most samples at exactly 1: the kernel is evaluated on the tail only.
    tail = np.flatnonzero(deviation > c * sigma)
    w: FloatArray = scratch  # (the partitions are done with it)
    w.fill(1.0)
    w[tail] = np.exp(-(((deviation[tail] / sigma - c) / kappa) ** 2))
    return w
