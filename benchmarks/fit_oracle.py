"""The likelihood limit of a calibration fit, and scenarios to measure `robust` against it.

Oracle (issue 16): a Levenberg-Marquardt fit (scipy's MINPACK) of the first-order
geometric distance, Sampson's (|K (x + b)|^2 - r^2) / |2 K^T K (x + b)|, given only the
undisturbed readings: the samples the disturbance left alone, as they would read
without it. With isotropic Gaussian noise on the readings that is the
maximum-likelihood fit to first order, the bar a robust method can reach but not pass
(short of luck on one set). Its start is plain LM on the same readings.

Scenarios (icocal.calibration.synthetic has the outlier models): magnetometer sets
with a full K, clean and with each outlier model, plus strong soft iron.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from icocal.calibration import SensorModel, fit
from icocal.calibration import synthetic as syn
from icocal.calibration.models import k_from_theta, theta_from
from icocal.vocabulary import ModelKind

MAG_REF = 32.0  # uT (Peng et al. 2022, Sec. IV-A)
MAG_NOISE = 0.6  # uT, one AK8963 sample
RATIO_MEDIAN_TARGET = 1.05  # issue 16: median over the scenarios
RATIO_MAX_TARGET = 1.25  # issue 16: none above


def sampson_oracle(undisturbed: np.ndarray, reference: float, kind: ModelKind) -> SensorModel:
    """LM on Sampson's distance over the undisturbed readings (module doc)."""
    start = fit(undisturbed, sensor="mag", reference=reference, model=kind, method="lm").model
    centre = np.median(undisturbed, axis=0)
    x = (undisturbed - centre) / reference  # the fit's own normalisation
    n_k = 3 if kind == "diagonal" else 6

    def distances(t: np.ndarray) -> np.ndarray:
        K = k_from_theta(t[:n_k], kind)
        u = x + t[n_k:]
        c = u @ K
        grad = 2.0 * (c @ K)
        out: np.ndarray = (np.einsum("ij,ij->i", c, c) - 1.0) / np.linalg.norm(grad, axis=1)
        return out

    t0 = theta_from(start.K, (start.b + centre) / reference, kind)
    done = least_squares(distances, t0, method="lm", xtol=1e-12, ftol=1e-12, gtol=1e-12)
    K = k_from_theta(done.x[:n_k], kind)
    return SensorModel(K, reference * done.x[n_k:] - centre, kind)


@dataclass(frozen=True)
class Case:
    """One simulated set: the readings, the truth, and the readings the oracle may use."""

    raw: np.ndarray
    truth: SensorModel
    undisturbed: np.ndarray


def _sphere(rng: np.random.Generator, n: int, truth: SensorModel | None = None) -> syn.SyntheticSet:
    model = truth if truth is not None else syn.random_model(rng, "full", MAG_REF)
    return syn.sphere_set(model, MAG_REF, n, MAG_NOISE, rng)


def clean(rng: np.random.Generator, n: int) -> Case:
    data = _sphere(rng, n)
    return Case(data.raw, data.truth, data.raw)


def scattered(rng: np.random.Generator, n: int) -> Case:
    data = _sphere(rng, n)
    raw, inlier = syn.add_scattered_outliers(data.raw, 0.15, MAG_REF, rng)
    return Case(raw, data.truth, data.raw[inlier])


def spikes(rng: np.random.Generator, n: int) -> Case:
    data = _sphere(rng, n)
    raw, inlier = syn.add_spikes(data.raw, 0.01, MAG_REF, rng)
    return Case(raw, data.truth, data.raw[inlier])


def disturbed_cap(rng: np.random.Generator, n: int) -> Case:
    data = _sphere(rng, n)
    raw, inlier = syn.add_disturbed_cap(data.raw, data.directions, MAG_NOISE, rng)
    return Case(raw, data.truth, data.raw[inlier])


def paper_region(rng: np.random.Generator, n: int) -> Case:
    data = syn.paper_section4(rng, n)  # (the paper's 2 uT noise)
    return Case(data.raw, data.truth, data.raw[data.inlier])


def drift(rng: np.random.Generator, n: int) -> Case:
    data = _sphere(rng, n)
    raw, inlier = syn.add_drift(data.raw, 8.0 * MAG_NOISE, rng)
    return Case(raw, data.truth, data.raw[inlier])


def soft_iron(rng: np.random.Generator, n: int) -> Case:
    data = _sphere(rng, n, syn.soft_iron_model(rng, MAG_REF))
    return Case(data.raw, data.truth, data.raw)


SCENARIOS: dict[str, Callable[[np.random.Generator, int], Case]] = {
    "clean": clean,
    "15 % scattered": scattered,
    "1 % spikes (1-3x |B|)": spikes,
    "30 deg cap, 3-8x noise": disturbed_cap,
    "paper's region (Sec. IV)": paper_region,
    "last 30 % drifting to 8x noise": drift,
    "soft iron, cross terms to 0.15": soft_iron,
}


def likelihood_rows(trials: dict[int, int]) -> tuple[list[str], list[float]]:
    """Table rows of robust's error against the oracle's, and the ratios, per scenario."""
    rows: list[str] = []
    ratios: list[float] = []
    for index, (name, make) in enumerate(SCENARIOS.items()):
        for n, count in trials.items():
            rng = np.random.default_rng(1_600_000 + 1000 * index + n)
            robust_sq, oracle_sq = [], []
            for _ in range(count):
                case = make(rng, n)
                robust = fit(case.raw, sensor="mag", reference=MAG_REF, model="full").model
                oracle = sampson_oracle(case.undisturbed, MAG_REF, "full")
                robust_sq.append(syn.magnitude_error_vs_truth(robust, case.truth, MAG_REF) ** 2)
                oracle_sq.append(syn.magnitude_error_vs_truth(oracle, case.truth, MAG_REF) ** 2)
            r = 100.0 * float(np.sqrt(np.mean(robust_sq)))
            o = 100.0 * float(np.sqrt(np.mean(oracle_sq)))
            ratios.append(r / o)
            rows.append(f"| {name} | {n} | {count} | {r:.4f} | {o:.4f} | {r / o:.2f} |")
    return rows, ratios
