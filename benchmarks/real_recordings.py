"""Held-out comparison on real hand-rotated recordings (issue 16, part 1, last bullet).

Run: .venv/bin/python -m benchmarks.real_recordings

Real recordings have no truth, so the measure is held out: each recording is cut
into 5 folds, each method fits the other 4, and the score of a held-out sample is
| |calibrated| - r | / r, with r the magnitude the fit calibrates to (the reference
passed to icocal's fit; 1 for the algebraic baseline, whose calibration maps its
ellipsoid to the unit sphere). The table gives the median score over all held-out
samples of the 5 folds, and the 5 fold medians.

Methods: icocal's ``robust`` and ``paper`` (``icocal.calibration.fit``, full K,
reference: the training samples' RMS distance from their mean; both are scale
equivariant, so that choice does not move the score), and the hobby-tool baseline
(benchmarks.algebraic_ellipsoid: least-squares quadric, 2-sigma rejection, one
refit as Magneto does; "until stable" beside it).

Two fold schemes, both reported:
- ``time``: 5 consecutive blocks in time order. A hand-rotated recording sweeps
  orientations over time, so a block is a stretch of orientations whose
  neighbours in time (and mostly in direction) are out of the training set; it is
  also the only scheme that keeps slow drifts and disturbances of one stretch
  together. The issue's "fit on 4/5" read literally.
- ``cells``: icocal.calibration.validation's scheme (the 20 icosahedron direction
  cells dealt into 5 folds with its seed), the cells taken from the raw samples'
  directions about their mean, so the folds are the same for every method.
  Whole cells: the held-out orientations are ones the fit has not seen at all.

The nearly planar recordings are fitted whole and on every time-block training
set; robust and paper must refuse them (InsufficientPoseDiversityError), and the
refusal's message is printed. Last, a diagnostic of robust's moving-offset test on
these recordings (time order against shuffled order) and on simulated hand sweeps
with noise correlated from sample to sample (docs/calibration.md, issue 16 part 1).

``--steps`` prints instead a diagnostic of why robust trails paper on some rows:
robust's steps switched off one at a time (inside this process only), the same
held-out folds scored by the magnitude measure and by the raw-space distance to the
fitted ellipsoid, and a simulated set like the noisy QMC recording, where the truth
is known (docs/calibration.md, "Issue 16, part 1", the step-by-step diagnosis).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import importlib
import math
import os
import statistics
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from benchmarks.algebraic_ellipsoid import NotAnEllipsoidError, fit_ellipsoid
from benchmarks.machine import describe
from icocal.calibration import CalibrationError, InsufficientPoseDiversityError, SensorModel, fit
from icocal.calibration import robust as robust_module
from icocal.calibration.directions import direction_cells
from icocal.calibration.models import FloatArray
from icocal.calibration.outer import paper_loop
from icocal.calibration.validation import DIRECTION_CELLS, FOLD_SEED, K_FOLDS
from icocal.calibration.weighting import paper_weights
from icocal.vocabulary import FieldSensor, Method

# (the module: the package re-exports the function ``fit`` under the same name)
fit_module = importlib.import_module("icocal.calibration.fit")
RECORDINGS_DIR = Path(__file__).resolve().parent / "recordings"
README = RECORDINGS_DIR / "README.md"
FOLDS = K_FOLDS
Scheme = Literal["time", "cells"]
SCHEMES: tuple[Scheme, ...] = ("time", "cells")
METHOD_NAMES = ("robust", "paper", "alg 2s once", "alg 2s stable")
BOOTSTRAP = 2000  # resamples of the ratio interval
BLOCK_SHARE = 0.05  # a bootstrap block: 5 % of the scored samples (about one sweep)


@dataclass(frozen=True)
class Recording:
    name: str  # file name without .csv under benchmarks/recordings
    sensor: FieldSensor
    planar: bool  # nearly planar: robust and paper must refuse it


# Every stored recording (tests/calibration/test_real_recordings.py checks that
# this, the files and the README agree).
RECORDINGS = (
    Recording("ak8963_jremington_mag", "mag", planar=False),
    Recording("mpu9250_jremington_accel", "accel", planar=False),
    Recording("jremington_calibrate3_mag", "mag", planar=False),
    Recording("qmc5883l_suarez_filtered", "mag", planar=False),
    Recording("qmc5883l_suarez_noisy", "mag", planar=False),
    Recording("bazhin_mag_out", "mag", planar=False),
    Recording("planar_bugplus_163745", "mag", planar=True),
    Recording("planar_bugplus_210053", "mag", planar=True),
)


def recording_path(name: str) -> Path:
    return RECORDINGS_DIR / f"{name}.csv"


def load_recording(name: str) -> FloatArray:
    """The (N, 3) samples of a stored recording, in time order and the sensor's raw units.

    Format: ``#`` comment lines (the source), a header ``x,y,z``, then one sample a row."""
    path = recording_path(name)
    lines = [ln for ln in path.read_text().splitlines() if ln and not ln.startswith("#")]
    if not lines or lines[0].strip() != "x,y,z":
        raise ValueError(f"{path}: expected the header x,y,z after the comments")
    data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]], dtype=np.float64)
    if data.ndim != 2 or data.shape[1] != 3 or not np.isfinite(data).all():
        raise ValueError(f"{path}: expected finite x,y,z rows, got shape {data.shape}")
    return data


def training_reference(train: FloatArray) -> float:
    """RMS distance of the training samples from their mean: a stand-in for the unknown
    field magnitude (the fits are scale equivariant; it sets r, not the score)."""
    return float(np.sqrt(((train - train.mean(axis=0)) ** 2).sum(axis=1).mean()))


# A fitter: training samples -> (the calibration, the magnitude r it calibrates to, the
# weight it gave each training sample: icocal's outer weights, 1 / 0 for kept / rejected).
Fitter = Callable[[FloatArray], tuple[SensorModel, float, FloatArray]]


def icocal_fitter(method: Method, sensor: FieldSensor) -> Fitter:
    def run(train: FloatArray) -> tuple[SensorModel, float, FloatArray]:
        reference = training_reference(train)
        result = fit(train, sensor=sensor, reference=reference, model="full", method=method)
        weights = np.broadcast_to(result.weights, (train.shape[0],))
        return result.model, reference, weights

    return run


def algebraic_fitter(until_stable: bool) -> Fitter:
    def run(train: FloatArray) -> tuple[SensorModel, float, FloatArray]:
        alg = fit_ellipsoid(train, until_stable=until_stable)
        return alg.model, 1.0, alg.kept.astype(np.float64)

    return run


@contextlib.contextmanager
def moving_offset_step_disabled() -> Iterator[None]:
    """A diagnostic only: robust without its moving-offset step (step 5 of the method,
    robust.without_moving_offsets), by replacing that function in this process for the
    duration. icocal itself is unchanged; the benchmark's main columns never use this."""
    original = robust_module.without_moving_offsets

    def keep(problem: Any, result: Any, settings: Any, reweight: bool) -> Any:
        return result

    robust_module.without_moving_offsets = keep
    try:
        yield
    finally:
        robust_module.without_moving_offsets = original


@contextlib.contextmanager
def replaced(changes: tuple[tuple[Any, str, Any], ...]) -> Iterator[None]:
    """Replace module attributes (module, name, value) for the duration: a diagnostic of
    robust's steps (--steps); icocal itself is unchanged."""
    saved = [(module, name, getattr(module, name)) for module, name, _ in changes]
    for module, name, value in changes:
        setattr(module, name, value)
    try:
        yield
    finally:
        for module, name, value in saved:
            setattr(module, name, value)


def _unchanged(problem: Any, result: Any, *rest: Any) -> Any:
    return result


def _no_outliers(*args: Any, **kwargs: Any) -> tuple[float, None, None]:
    return 0.0, None, None


def _paper_then_sampson(problem: Any, first: Any, cost: Any, settings: Any) -> Any:
    """paper's loop followed by robust's Sampson steps (a diagnostic)."""
    result = paper_loop(problem, first, cost, settings)
    return robust_module.geometric_refinement(problem, result, settings)


_R = robust_module
# Label -> (method, module attributes replaced): robust with one step off at a time.
STEP_VARIANTS: dict[str, tuple[Method, tuple[tuple[Any, str, Any], ...]]] = {
    "robust, all steps": ("robust", ()),
    "no moving-offset test": ("robust", ((_R, "without_moving_offsets", _unchanged),)),
    "no Sampson steps": ("robust", ((_R, "geometric_refinement", _unchanged),)),
    "no outlier evidence (so no re-weighting)": ("robust", ((_R, "_evidence", _no_outliers),)),
    "no least-median start": ("robust", ((_R, "_subsample_start", lambda *a: None),)),
    "paper's kernel (mean/std) in robust": ("robust", ((_R, "robust_weights", paper_weights),)),
    "plain LM (all off)": (
        "robust",
        (
            (_R, "_evidence", _no_outliers),
            (_R, "without_moving_offsets", _unchanged),
            (_R, "geometric_refinement", _unchanged),
        ),
    ),
    "paper": ("paper", ()),
    "paper + Sampson steps": ("paper", ((fit_module, "paper_loop", _paper_then_sampson),)),
}


def fitters(sensor: FieldSensor) -> dict[str, Fitter]:
    return {
        "robust": icocal_fitter("robust", sensor),
        "paper": icocal_fitter("paper", sensor),
        "alg 2s once": algebraic_fitter(until_stable=False),
        "alg 2s stable": algebraic_fitter(until_stable=True),
    }


def folds(data: FloatArray, scheme: Scheme) -> list[np.ndarray]:
    """Index sets (sorted, so each training set stays in time order) of the held-out folds."""
    n = data.shape[0]
    if scheme == "time":
        return [np.asarray(part) for part in np.array_split(np.arange(n), FOLDS)]
    cells = direction_cells(data - data.mean(axis=0))
    order = np.random.default_rng(FOLD_SEED).permutation(DIRECTION_CELLS)
    groups = [np.flatnonzero(np.isin(cells, part)) for part in np.array_split(order, FOLDS)]
    return [g for g in groups if g.size]


def deviations(model: SensorModel, r: float, samples: FloatArray) -> FloatArray:
    """| |calibrated| - r | / r per sample."""
    dev: FloatArray = np.abs(np.linalg.norm(model.apply(samples), axis=1) / r - 1.0)
    return dev


@dataclass(frozen=True)
class HeldOut:
    scores: FloatArray  # per sample, its held-out score (nan where its fold's fit failed)
    fold_medians: tuple[float, ...]  # nan where the fold's fit failed
    failures: tuple[str, ...]  # the failed folds' reasons
    dropped: float  # mean share of the training samples the fits gave weight < 0.5

    @property
    def pooled_median(self) -> float:
        """Median score over every held-out sample of the successful folds (a fraction)."""
        ok = self.scores[np.isfinite(self.scores)]
        return float(np.median(ok)) if ok.size else math.nan


# A held-out score: (calibration, r, held-out samples) -> one score per sample.
Score = Callable[[SensorModel, float, FloatArray], FloatArray]


def raw_distances(scale: float) -> Score:
    """Score: the first-order (Sampson) distance of each sample from the fitted ellipsoid
    ``|K (x + b)| = r`` in raw units, over ``scale`` (one number per recording, the same
    for every method). Unlike the magnitude score it does not scale the noise by the
    fit's own gain along the sample's direction (a diagnostic, --steps)."""

    def score(model: SensorModel, r: float, samples: FloatArray) -> FloatArray:
        c = model.apply(samples)
        gradient = 2.0 * c @ model.K  # d|c|^2 / d raw, one row per sample
        out: FloatArray = np.abs((c * c).sum(axis=1) - r * r) / (
            np.linalg.norm(gradient, axis=1) * scale
        )
        return out

    return score


def held_out(
    data: FloatArray, scheme: Scheme, fitter: Fitter, score: Score | None = None
) -> HeldOut:
    """Fit on 4/5, score the held-out 1/5 (``score``: the magnitude score by default)."""
    n = data.shape[0]
    scores = np.full(n, math.nan)
    medians: list[float] = []
    failures: list[str] = []
    dropped: list[float] = []
    for held in folds(data, scheme):
        keep = np.ones(n, dtype=bool)
        keep[held] = False
        try:
            model, r, weights = fitter(data[keep])
        except (CalibrationError, NotAnEllipsoidError, np.linalg.LinAlgError) as exc:
            medians.append(math.nan)
            failures.append(f"{type(exc).__name__}: {exc}")
            continue
        dev = (score or deviations)(model, r, data[held])
        scores[held] = dev
        medians.append(float(np.median(dev)))
        dropped.append(float(np.mean(weights < 0.5)))
    return HeldOut(scores, tuple(medians), tuple(failures), statistics.fmean(dropped or [math.nan]))


def ratio_interval(a: HeldOut, b: HeldOut, seed: int = 0) -> tuple[float, float]:
    """95 % interval of median(a) / median(b) from a paired moving-block bootstrap over the
    samples both scored: consecutive samples of a hand-rotated recording are alike (same
    orientation, same disturbance), so blocks of BLOCK_SHARE of the set are drawn whole."""
    both = np.flatnonzero(np.isfinite(a.scores) & np.isfinite(b.scores))
    if both.size < 2:
        return math.nan, math.nan
    sa, sb = a.scores[both], b.scores[both]
    block = max(2, round(BLOCK_SHARE * both.size))
    starts_max = both.size - block + 1
    count = -(-both.size // block)  # blocks per resample
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, starts_max, size=(BOOTSTRAP, count))
    idx = (starts[:, :, None] + np.arange(block)).reshape(BOOTSTRAP, -1)[:, : both.size]
    ratios = np.median(sa[idx], axis=1) / np.median(sb[idx], axis=1)
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return float(lo), float(hi)


def compare(rec: Recording, scheme: Scheme) -> dict[str, HeldOut]:
    data = load_recording(rec.name)
    return {name: held_out(data, scheme, f) for name, f in fitters(rec.sensor).items()}


@dataclass(frozen=True)
class Refusal:
    method: str
    training_set: str  # "whole" or "without block k"
    error: str | None  # the refusal's message; None when the fit was accepted


def planar_refusals(rec: Recording) -> list[Refusal]:
    """robust and paper on the whole recording and on each time-block training set."""
    data = load_recording(rec.name)
    sets = [("whole", data)]
    for k, held in enumerate(folds(data, "time"), start=1):
        keep = np.ones(data.shape[0], dtype=bool)
        keep[held] = False
        sets.append((f"without block {k}", data[keep]))
    out: list[Refusal] = []
    for method in ("robust", "paper"):
        run = icocal_fitter(method, rec.sensor)
        for label, train in sets:
            try:
                run(train)
            except InsufficientPoseDiversityError as exc:
                out.append(Refusal(method, label, str(exc)))
            else:
                out.append(Refusal(method, label, None))
    return out


def robust_dropped_share(data: FloatArray, sensor: FieldSensor) -> float:
    """Share of the samples that robust's fit of all of ``data`` gives weight < 0.5."""
    _, _, weights = icocal_fitter("robust", sensor)(data)
    return float(np.mean(weights < 0.5))


def sweep_directions(n: int, rng: np.random.Generator, step: float = 0.08) -> FloatArray:
    """A hand sweep: unit vectors moving on the sphere with a smoothly turning heading
    (about 4.6 degrees a sample), as a hand-rotated recording visits directions."""
    u = np.array([0.0, 0.0, 1.0])
    heading = rng.normal(size=3)
    out = np.empty((n, 3))
    for i in range(n):
        heading = 0.9 * heading + 0.45 * rng.normal(size=3)
        heading -= heading.dot(u) * u
        u = u + step * heading / max(float(np.linalg.norm(heading)), 1e-12)
        u /= np.linalg.norm(u)
        out[i] = u
    return out


def ar1_noise(n: int, rho: float, sigma: float, rng: np.random.Generator) -> FloatArray:
    """(n, 3) noise of standard deviation sigma, correlated from sample to sample by rho."""
    e = np.empty((n, 3))
    e[0] = rng.normal(scale=sigma, size=3)
    innovations = rng.normal(scale=sigma * math.sqrt(1.0 - rho * rho), size=(n, 3))
    for i in range(1, n):
        e[i] = rho * e[i - 1] + innovations[i]
    return e


def correlated_noise_check() -> None:
    """Why robust drops so much of two recordings: its moving-offset test on samples whose
    time order is kept or shuffled, and on simulated sweeps with correlated noise."""
    print("Moving-offset false alarms (share of samples robust gives weight < 0.5):")
    print()
    rng = np.random.default_rng(0)
    for name in ("qmc5883l_suarez_filtered", "qmc5883l_suarez_noisy", "jremington_calibrate3_mag"):
        rec = next(r for r in RECORDINGS if r.name == name)
        data = load_recording(name)
        n = data.shape[0]
        ordered = [
            robust_dropped_share(np.delete(data, held, axis=0), rec.sensor)
            for held in folds(data, "time")
        ]
        shuffled = [
            robust_dropped_share(data[rng.permutation(n)[: n * 4 // 5]], rec.sensor)
            for _ in range(FOLDS)
        ]
        print(
            f"- {name}: 4/5 time-block sets in time order "
            f"{' / '.join(f'{100 * v:.1f}' for v in ordered)} %; "
            f"random 4/5 in shuffled order {' / '.join(f'{100 * v:.1f}' for v in shuffled)} %"
        )
    # Simulated sweeps: 32 uT field, 0.6 uT noise (AK8963), mild soft and hard iron.
    for misfit, rho in ((0.0, 0.0), (0.1, 0.0), (0.0, 0.5), (0.0, 0.8)):
        shares = []
        for seed in range(8):
            g = np.random.default_rng(200 + seed)
            u = sweep_directions(2000, g)
            field = 32.0 * u
            # a non-ellipsoidal distortion (a cubic term on x) the model cannot absorb
            field[:, 0] += misfit * 32.0 * (u[:, 0] ** 3 - 0.6 * u[:, 0])
            raw = field @ np.diag([1.05, 0.97, 1.0]) + np.array([20.0, -10.0, 5.0])
            shares.append(robust_dropped_share(raw + ar1_noise(2000, rho, 0.6, g), "mag"))
        print(
            f"- simulated sweep, N 2000, cubic misfit {misfit:.2f}, noise lag-1 correlation "
            f"{rho}: {' / '.join(f'{100 * v:.1f}' for v in shares)} % (seeds 200-207)"
        )


def covariance_ratio(data: FloatArray) -> float:
    values = np.linalg.eigvalsh(np.cov(data.T))
    return float(values[0] / values[-1])


def _pct(x: float) -> str:
    return "failed" if math.isnan(x) else f"{100.0 * x:.3f}"


def _ratio(a: float, b: float) -> str:
    return "-" if math.isnan(a) or math.isnan(b) or b == 0.0 else f"{a / b:.2f}"


def step_diagnosis() -> None:
    """--steps: robust's steps off one at a time, two held-out scores, a simulated check."""
    recs = [r for r in RECORDINGS if not r.planar]
    columns = [(r, s) for r in recs for s in SCHEMES]
    labels = [*STEP_VARIANTS, "alg 2s once"]
    mag: dict[tuple[str, str, str], HeldOut] = {}
    raw: dict[tuple[str, str, str], HeldOut] = {}
    for rec in recs:
        data = load_recording(rec.name)
        scale = training_reference(data)
        for scheme in SCHEMES:
            for label in labels:
                changes: tuple[tuple[Any, str, Any], ...]
                if label == "alg 2s once":
                    method_fit, changes = algebraic_fitter(until_stable=False), ()
                else:
                    method, changes = STEP_VARIANTS[label]
                    method_fit = icocal_fitter(method, rec.sensor)
                with replaced(changes):
                    key = (label, rec.name, scheme)
                    mag[key] = held_out(data, scheme, method_fit)
                    raw[key] = held_out(data, scheme, method_fit, raw_distances(scale))
    head = " | ".join(f"{r.name} {s}" for r, s in columns)
    for title, table in (
        ("held-out median | |calibrated| - r | / r, %", mag),
        ("held-out median raw-space distance to the fitted ellipsoid, % of the raw radius", raw),
    ):
        print(f"{title}:")
        print()
        print(f"| variant | {head} |")
        print("|---|" + "---:|" * len(columns))
        for label in labels:
            cells = " | ".join(_pct(table[(label, r.name, s)].pooled_median) for r, s in columns)
            print(f"| {label} | {cells} |")
        print()
    print("robust / paper and robust / alg 2s once [95 %], magnitude score and raw distance:")
    print()
    print(
        "| recording | folds | / paper, magnitude | / paper, raw distance | "
        "/ alg, magnitude | / alg, raw distance |"
    )
    print("|---|---|---:|---:|---:|---:|")
    for rec, scheme in columns:
        row = []
        for other in ("paper", "alg 2s once"):
            for table in (mag, raw):
                a, b = (
                    table[("robust, all steps", rec.name, scheme)],
                    table[(other, rec.name, scheme)],
                )
                lo, hi = ratio_interval(a, b)
                row.append(f"{_ratio(a.pooled_median, b.pooled_median)} [{lo:.2f}, {hi:.2f}]")
        print(f"| {rec.name} | {scheme} | {' | '.join(row)} |")
    print()
    noise_shape()
    print()
    simulated_noisy_check()


def _robust_sd(values: FloatArray) -> float:
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def noise_shape() -> None:
    """Per recording, at paper's fit of the whole set: how anisotropic the calibration is,
    the residuals' tails and time correlation, and whether the noise is isotropic in raw
    units (the same spread of the raw distance in every third of the samples, ordered by
    the fit's gain |K^T u| along their direction) or in calibrated units."""
    print("Residuals at paper's fit of each whole recording:")
    print()
    print(
        "| recording | K eigenvalue ratio | excess kurtosis | lag-1 correlation | "
        "robust sd by gain third, magnitude % | the same, raw distance % |"
    )
    print("|---|---:|---:|---:|---|---|")
    for rec in RECORDINGS:
        if rec.planar:
            continue
        data = load_recording(rec.name)
        reference = training_reference(data)
        model = fit(
            data, sensor=rec.sensor, reference=reference, model="full", method="paper"
        ).model
        values = np.linalg.eigvalsh(model.K)
        c = model.apply(data)
        magnitude = np.linalg.norm(c, axis=1) / reference - 1.0
        gain = np.linalg.norm((c / np.linalg.norm(c, axis=1)[:, None]) @ model.K, axis=1)
        distance = magnitude / gain  # first order: the raw-space step along the radius
        centred = magnitude - magnitude.mean()
        kurtosis = float(np.mean(centred**4) / np.mean(centred**2) ** 2 - 3.0)
        lag1 = float(np.corrcoef(magnitude[:-1], magnitude[1:])[0, 1])
        thirds = np.array_split(np.argsort(gain), 3)
        spread = [
            " / ".join(f"{100 * _robust_sd(v[t]):.2f}" for t in thirds)
            for v in (magnitude, distance)
        ]
        print(
            f"| {rec.name} | {values[-1] / values[0]:.2f} | {kurtosis:.2f} | {lag1:.2f} | "
            f"{spread[0]} | {spread[1]} |"
        )


def simulated_noisy_check(seeds: int = 10) -> None:
    """Like qmc5883l_suarez_noisy, with truth: N 2275, soft iron with K eigenvalues 1.45 /
    1 / 0.66 (ratio 2.2, as fitted there) about random axes, isotropic Gaussian noise on
    the raw readings of 5 % (and 2 %) of the raw radius; 5 random folds. "truth": the
    magnitude score of the held-out samples without their noise."""
    print("Simulated noisy set (truth known), mean over seeds 0-9 of the pooled medians, %:")
    print()
    print(
        "| noise | method | truth: noiseless held-out samples | held-out magnitude | "
        "held-out raw distance |"
    )
    print("|---:|---|---:|---:|---:|")
    shown = ("robust, all steps", "no Sampson steps", "plain LM (all off)", "paper")
    for noise in (0.05, 0.02):
        sums = {label: np.zeros(3) for label in shown}
        for seed in range(seeds):
            g = np.random.default_rng(seed)
            rotation, _ = np.linalg.qr(g.normal(size=(3, 3)))
            k_true = rotation @ np.diag([1.45, 1.0, 0.66]) @ rotation.T
            u = g.normal(size=(2275, 3))
            u /= np.linalg.norm(u, axis=1)[:, None]
            clean = (1000.0 * u) @ np.linalg.inv(k_true).T + np.array([300.0, -200.0, 100.0])
            scale = training_reference(clean)
            noisy = clean + g.normal(scale=noise * scale, size=clean.shape)
            parts = np.array_split(g.permutation(clean.shape[0]), FOLDS)
            for label in shown:
                method, changes = STEP_VARIANTS[label]
                scores = np.empty((3, clean.shape[0]))
                with replaced(changes):
                    for held in parts:
                        keep = np.ones(clean.shape[0], dtype=bool)
                        keep[held] = False
                        model, r, _ = icocal_fitter(method, "mag")(noisy[keep])
                        scores[0, held] = deviations(model, r, clean[held])
                        scores[1, held] = deviations(model, r, noisy[held])
                        scores[2, held] = raw_distances(scale)(model, r, noisy[held])
                sums[label] += np.median(scores, axis=1)
        for label in shown:
            t, m, d = (100.0 * sums[label] / seeds).tolist()
            print(f"| {100 * noise:.0f} % | {label} | {t:.3f} | {m:.3f} | {d:.3f} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps", action="store_true", help="robust's steps off one at a time (a diagnostic)"
    )
    args = parser.parse_args(argv)
    start = dt.datetime.now(dt.UTC)
    if args.steps:
        print(f"# real recordings, robust's steps: {start:%Y-%m-%d %H:%M:%S} UTC")
        print(f"# machine: {describe()}; load {os.getloadavg()[0]:.1f}")
        print()
        step_diagnosis()
        print()
        print(f"# done {dt.datetime.now(dt.UTC):%H:%M:%S} UTC")
        return 0
    print(f"# real recordings, held-out: {start:%Y-%m-%d %H:%M:%S} UTC")
    print(f"# machine: {describe()}; load {os.getloadavg()[0]:.1f}")
    print("# median | |calibrated| - r | / r over the held-out samples, in %; fits on 4/5")
    print()
    header = (
        "| recording | sensor | N | folds | robust % | paper % | alg 2s once % | "
        "alg 2s stable % | robust / alg once [95 %] | robust / paper [95 %] | "
        "robust dropped % | robust, no moving-offset step % |"
    )
    print(header)
    print("|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    details: list[str] = []
    worse: list[str] = []
    for rec in RECORDINGS:
        if rec.planar:
            continue
        data = load_recording(rec.name)
        for scheme in SCHEMES:
            res = compare(rec, scheme)
            with moving_offset_step_disabled():
                no_step = held_out(data, scheme, icocal_fitter("robust", rec.sensor))
            cols = [_pct(res[m].pooled_median) for m in METHOD_NAMES]
            rob = res["robust"]
            ratios = []
            for other in ("alg 2s once", "paper"):
                lo, hi = ratio_interval(rob, res[other])
                ratios.append(
                    f"{_ratio(rob.pooled_median, res[other].pooled_median)} [{lo:.2f}, {hi:.2f}]"
                )
                if lo > 1.0:
                    worse.append(f"{rec.name} ({scheme}) against {other}: [{lo:.2f}, {hi:.2f}]")
            name = f"| {rec.name} | {rec.sensor} | {data.shape[0]} | {scheme} |"
            figures = f" {' | '.join(cols)} | {' | '.join(ratios)} |"
            print(f"{name}{figures} {100.0 * rob.dropped:.1f} | {_pct(no_step.pooled_median)} |")
            for m in METHOD_NAMES:
                folds_txt = " / ".join(_pct(v) for v in res[m].fold_medians)
                details.append(f"| {rec.name} | {scheme} | {m} | {folds_txt} |")
                for reason in res[m].failures:
                    details.append(f"|  |  | {m} failed | {reason} |")
    print()
    print("Fold medians (%, fold 1 to 5):")
    print()
    print("| recording | folds | method | fold medians % |")
    print("|---|---|---|---|")
    for line in details:
        print(line)
    print()
    print(
        "robust worse than a comparison (whole 95 % interval above 1): "
        + ("; ".join(worse) if worse else "none")
    )
    print()
    print("Nearly planar recordings (robust and paper, whole and each 4/5 time-block set):")
    print()
    for rec in RECORDINGS:
        if not rec.planar:
            continue
        data = load_recording(rec.name)
        refusals = planar_refusals(rec)
        refused = sum(1 for r in refusals if r.error is not None)
        print(
            f"- {rec.name}: N {data.shape[0]}, covariance eigenvalue ratio "
            f"{covariance_ratio(data):.4f}; refused {refused} of {len(refusals)} fits"
        )
        for msg in sorted({r.error for r in refusals if r.error is not None}):
            print(f"    refusal: {msg}")
        for r in refusals:
            if r.error is None:
                print(f"    ACCEPTED: {r.method} {r.training_set}")
        try:
            alg = fit_ellipsoid(data)
        except NotAnEllipsoidError as exc:
            print(f"    alg 2s once: fails ({exc})")
        else:
            k = np.linalg.eigvalsh(alg.model.K)
            print(
                "    alg 2s once: returns a calibration without complaint, K eigenvalues "
                f"{', '.join(f'{v:.3g}' for v in k)} (ratio {k[-1] / k[0]:.3g})"
            )
    print()
    correlated_noise_check()
    end = dt.datetime.now(dt.UTC)
    print()
    print(f"# done {end:%H:%M:%S} UTC, {(end - start).total_seconds():.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
