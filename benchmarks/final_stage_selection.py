"""Can robust choose its last stage from its own training samples? (issue 16, part 1)

Run: .venv/bin/python -m benchmarks.final_stage_selection [--skip-oracle] [--issue12-cost]
(--only-cost / --only-simulated: one part alone)

robust's last stage is the Sampson (geometric) refinement
(icocal.calibration.robust.geometric_refinement). On the real recordings'
held-out magnitude score (benchmarks.real_recordings) it is what puts robust
behind paper on qmc5883l_suarez_noisy by time blocks; in benchmarks.fit's oracle
table it is what brings robust to the likelihood limit. This benchmark measures
three rules that decide, per fit and from the training samples alone (nothing
from the benchmark's held-out folds), whether to keep the refined fit or the fit
before refinement:

- ``cv median``: k-fold cross-validation on the training set, the folds of
  icocal.calibration.validation (the 20 direction cells under the refined fit,
  dealt into 5 folds with its seed); both candidates refitted on each 4/5 and
  scored by the pooled median | |calibrated| / r - 1 | of the held-out 1/5, the
  lower one kept;
- ``cv significant``: the same, but the unrefined fit only when the upper end of a
  95 % moving-block bootstrap interval of the two medians' ratio is below 1;
- ``noise model``: a likelihood choice between the two noise models the two
  candidates are maximum-likelihood for, each at its own fit: noise isotropic on
  the raw readings (the Sampson fit; a residual's spread grows with the fit's gain
  |K^T u| along it) or isotropic on the calibrated field (the squared-norm fit;
  constant spread), from the radial residuals of the samples both fits keep.

For each rule: the real-recording table (ratios against paper and the algebraic
baseline with the paired block-bootstrap interval of benchmarks.real_recordings),
benchmarks.fit's oracle table (same scenarios, seeds and trials), how often the
rule dropped the refinement, and the CPU time of one fit against robust's. Last,
simulated hand sweeps like the noisy QMC recording scored by the real benchmark's
time blocks, where the truth is known (how often its interval for robust / paper
lies entirely above 1 although robust is closer to the truth). docs/calibration.md,
"2026-12-18, choosing the last stage from the training samples", has the results.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from benchmarks import fit_benchmark, fit_oracle
from benchmarks import real_recordings as rr
from benchmarks.machine import describe
from icocal.calibration import CalibrationError, FitResult, SensorModel, fit
from icocal.calibration import robust as robust_module
from icocal.calibration import synthetic as syn
from icocal.calibration.directions import direction_cells
from icocal.calibration.models import FloatArray
from icocal.calibration.validation import DIRECTION_CELLS, FOLD_SEED, K_FOLDS
from icocal.vocabulary import FieldSensor

INTERVAL_RESAMPLES = 500  # bootstrap resamples of the "cv significant" rule
KEPT = 0.5  # a training sample counts as kept by a fit at this outer weight or more


def _unrefined(problem: object, result: object, settings: object) -> object:
    return result


def robust_fit(raw: FloatArray, sensor: FieldSensor, reference: float, refine: bool) -> FitResult:
    """robust, with (refine) or without its Sampson steps (switched off in this process)."""
    if refine:
        return fit(raw, sensor=sensor, reference=reference, model="full", method="robust")
    with rr.replaced(((robust_module, "geometric_refinement", _unrefined),)):
        return fit(raw, sensor=sensor, reference=reference, model="full", method="robust")


@dataclass
class Rule:
    """A rule choosing between robust's fit with and without its Sampson steps."""

    name: str
    choose: Callable[[FloatArray, FieldSensor, float, dict[bool, FitResult]], bool]
    unrefined_chosen: int = 0
    decisions: int = 0
    seconds: list[float] = field(default_factory=list)

    def fit(self, raw: FloatArray, sensor: FieldSensor, reference: float) -> FitResult:
        start = time.process_time()
        both = {refine: robust_fit(raw, sensor, reference, refine) for refine in (True, False)}
        refine = self.choose(raw, sensor, reference, both)
        self.seconds.append(time.process_time() - start)
        self.decisions += 1
        self.unrefined_chosen += 0 if refine else 1
        return both[refine]


def _cell_fold_scores(
    raw: FloatArray, sensor: FieldSensor, reference: float, both: dict[bool, FitResult]
) -> dict[bool, FloatArray]:
    """Held-out | |calibrated| / r - 1 | of each candidate over validation's cell folds."""
    n = raw.shape[0]
    cells = direction_cells(both[True].model.apply(raw))
    order = np.random.default_rng(FOLD_SEED).permutation(DIRECTION_CELLS)
    groups = [np.flatnonzero(np.isin(cells, part)) for part in np.array_split(order, K_FOLDS)]
    scores = {refine: np.full(n, math.nan) for refine in (True, False)}
    for held in groups:
        if held.size == 0:
            continue
        keep = np.ones(n, dtype=bool)
        keep[held] = False
        for refine in (True, False):
            try:
                model = robust_fit(raw[keep], sensor, reference, refine).model
            except CalibrationError:
                continue
            scores[refine][held] = rr.deviations(model, reference, raw[held])
    return scores


def cv_median(
    raw: FloatArray, sensor: FieldSensor, reference: float, both: dict[bool, FitResult]
) -> bool:
    scores = _cell_fold_scores(raw, sensor, reference, both)
    ok = np.isfinite(scores[True]) & np.isfinite(scores[False])
    return bool(np.median(scores[True][ok]) <= np.median(scores[False][ok]))


def _upper_ratio(a: FloatArray, b: FloatArray) -> float:
    """Upper end of the 95 % moving-block bootstrap interval of median(a) / median(b)."""
    n = a.size
    block = max(2, round(rr.BLOCK_SHARE * n))
    count = -(-n // block)
    starts = np.random.default_rng(0).integers(0, n - block + 1, size=(INTERVAL_RESAMPLES, count))
    idx = (starts[:, :, None] + np.arange(block)).reshape(INTERVAL_RESAMPLES, -1)[:, :n]
    ratios = np.median(a[idx], axis=1) / np.median(b[idx], axis=1)
    return float(np.percentile(ratios, 97.5))


def cv_significant(
    raw: FloatArray, sensor: FieldSensor, reference: float, both: dict[bool, FitResult]
) -> bool:
    scores = _cell_fold_scores(raw, sensor, reference, both)
    ok = np.isfinite(scores[True]) & np.isfinite(scores[False])
    return not _upper_ratio(scores[False][ok], scores[True][ok]) < 1.0


def _log_likelihood(
    result: FitResult, raw: FloatArray, reference: float, kept: np.ndarray, raw_isotropic: bool
) -> float:
    """Profile log likelihood (constants dropped) of the radial residuals eps = 1 - |c|^2
    (c calibrated, in reference units) under isotropic raw noise (spread of eps
    proportional to the gain |K^T c|) or isotropic calibrated noise (constant spread).
    The gain term is the Jacobian between the two radial coordinates."""
    c = result.model.apply(raw) / reference
    eps = (1.0 - np.einsum("ij,ij->i", c, c))[kept]
    if not raw_isotropic:
        return -0.5 * float(eps.size) * math.log(float(np.mean(eps * eps)))
    gain = np.linalg.norm(c @ result.model.K, axis=1)[kept]
    spread = float(np.mean((eps / gain) ** 2))
    return -0.5 * float(eps.size) * math.log(spread) - float(np.log(gain).sum())


def noise_model(
    raw: FloatArray, sensor: FieldSensor, reference: float, both: dict[bool, FitResult]
) -> bool:
    kept = (both[True].weights >= KEPT) & (both[False].weights >= KEPT)
    kept = np.broadcast_to(kept, (raw.shape[0],))
    raw_iso = _log_likelihood(both[True], raw, reference, kept, True)
    calibrated_iso = _log_likelihood(both[False], raw, reference, kept, False)
    return raw_iso >= calibrated_iso


def rules() -> list[Rule]:
    return [
        Rule("cv median", cv_median),
        Rule("cv significant", cv_significant),
        Rule("noise model", noise_model),
    ]


def rule_fitter(rule: Rule, sensor: FieldSensor) -> rr.Fitter:
    def run(train: FloatArray) -> tuple[SensorModel, float, FloatArray]:
        reference = rr.training_reference(train)
        result = rule.fit(train, sensor, reference)
        return result.model, reference, np.broadcast_to(result.weights, (train.shape[0],))

    return run


def _interval_text(a: rr.HeldOut, b: rr.HeldOut) -> tuple[str, float, bool]:
    lo, hi = rr.ratio_interval(a, b)
    ratio = a.pooled_median / b.pooled_median
    return f"{ratio:.2f} [{lo:.2f}, {hi:.2f}]", ratio, lo > 1.0


def real_tables(all_rules: list[Rule]) -> None:
    recs = [r for r in rr.RECORDINGS if not r.planar]
    names = ["robust", *[r.name for r in all_rules]]
    print("Real recordings: held-out median | |calibrated| - r | / r, %, and the ratios")
    print("against paper and alg 2s once [95 % paired block bootstrap]:")
    print()
    head = " | ".join(f"{n} % | {n} / paper | {n} / alg" for n in names)
    print(f"| recording | folds | paper % | alg 2s once % | {head} |")
    print("|---|---|---:|---:|" + "---:|---:|---:|" * len(names))
    summary: dict[str, dict[str, list[tuple[float, bool]]]] = {
        n: {"paper": [], "alg 2s once": []} for n in names
    }
    for rec in recs:
        data = rr.load_recording(rec.name)
        for scheme in rr.SCHEMES:
            base = {
                "paper": rr.held_out(data, scheme, rr.icocal_fitter("paper", rec.sensor)),
                "alg 2s once": rr.held_out(data, scheme, rr.algebraic_fitter(False)),
            }
            cells = [rr._pct(base[m].pooled_median) for m in ("paper", "alg 2s once")]
            for name in names:
                if name == "robust":
                    fitter = rr.icocal_fitter("robust", rec.sensor)
                else:
                    rule = next(r for r in all_rules if r.name == name)
                    fitter = rule_fitter(rule, rec.sensor)
                ours = rr.held_out(data, scheme, fitter)
                cells.append(rr._pct(ours.pooled_median))
                for other in ("paper", "alg 2s once"):
                    text, ratio, above = _interval_text(ours, base[other])
                    cells.append(text)
                    summary[name][other].append((ratio, above))
            print(f"| {rec.name} | {scheme} | {' | '.join(cells)} |")
    print()
    print(
        "| variant | / paper: median (range), rows <= 1, intervals above 1 | "
        "/ alg: the same | unrefined chosen |"
    )
    print("|---|---|---|---:|")
    for name in names:
        parts = []
        for other in ("paper", "alg 2s once"):
            values = summary[name][other]
            ratios = [v for v, _ in values]
            parts.append(
                f"{statistics.median(ratios):.3f} ({min(ratios):.2f}-{max(ratios):.2f}), "
                f"{sum(1 for v in ratios if v <= 1.0)} of {len(ratios)}, "
                f"{sum(1 for _, above in values if above)}"
            )
        found = next((r for r in all_rules if r.name == name), None)
        chosen = "-" if found is None else f"{found.unrefined_chosen} of {found.decisions}"
        print(f"| {name} | {parts[0]} | {parts[1]} | {chosen} |")
    print()


def oracle_tables(all_rules: list[Rule]) -> None:
    """benchmarks.fit's oracle table (fit_oracle.likelihood_rows' scenarios, seeds and
    trials) for robust and each rule, the oracle fitted once per set."""
    trials = {2000: 8, 20000: 3}
    names = ["robust", *[r.name for r in all_rules]]
    for rule in all_rules:
        rule.unrefined_chosen = rule.decisions = 0
    ratios: dict[str, list[float]] = {n: [] for n in names}
    print("benchmarks.fit's oracle table: RMS over trials of the calibrated-magnitude error")
    print("against the truth, % (ratio to the oracle):")
    print()
    print(f"| scenario | N | trials | oracle % | {' | '.join(names)} |")
    print("|---|---:|---:|---:|" + "---:|" * len(names))
    for index, (name, make) in enumerate(fit_oracle.SCENARIOS.items()):
        for n, count in trials.items():
            rng = np.random.default_rng(1_600_000 + 1000 * index + n)
            squares: dict[str, list[float]] = {m: [] for m in ["oracle", *names]}
            for _ in range(count):
                case = make(rng, n)
                ref = fit_oracle.MAG_REF
                oracle = fit_oracle.sampson_oracle(case.undisturbed, ref, "full")
                squares["oracle"].append(syn.magnitude_error_vs_truth(oracle, case.truth, ref) ** 2)
                for m in names:
                    if m == "robust":
                        model = fit(case.raw, sensor="mag", reference=ref, model="full").model
                    else:
                        rule = next(r for r in all_rules if r.name == m)
                        model = rule.fit(case.raw, "mag", ref).model
                    squares[m].append(syn.magnitude_error_vs_truth(model, case.truth, ref) ** 2)
            rms = {m: 100.0 * math.sqrt(statistics.fmean(v)) for m, v in squares.items()}
            cells = []
            for m in names:
                ratios[m].append(rms[m] / rms["oracle"])
                cells.append(f"{rms[m]:.4f} ({rms[m] / rms['oracle']:.2f})")
            print(f"| {name} | {n} | {count} | {rms['oracle']:.4f} | {' | '.join(cells)} |")
    print()
    print(
        "| variant | median ratio (target <= 1.05) | largest (target <= 1.25) | unrefined chosen |"
    )
    print("|---|---:|---:|---:|")
    for m in names:
        found = next((r for r in all_rules if r.name == m), None)
        chosen = "-" if found is None else f"{found.unrefined_chosen} of {found.decisions}"
        print(f"| {m} | {statistics.median(ratios[m]):.3f} | {max(ratios[m]):.3f} | {chosen} |")
    print()


def _cpu_ms(call: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.process_time()
        call()
        times.append(time.process_time() - start)
    return 1e3 * statistics.median(times)


def cost_table(all_rules: list[Rule], issue12_case: bool) -> None:
    """CPU time of one fit, each rule against robust (median of 3; 1 run per rule on
    the issue-12 set, whose row also gives scipy-cauchy's time, as benchmarks.fit does:
    set OPENBLAS_NUM_THREADS=1 for its one-BLAS-thread conditions)."""
    print("CPU time of one fit (full K; median of 3 runs, 1 per rule at N = 200 000):")
    print()
    rule_heads = " | ".join(f"{r.name} ms (x robust)" for r in all_rules)
    print(f"| set | robust ms | {rule_heads} | scipy-cauchy ms (x robust) |")
    print("|---|---:|" + "---:|" * len(all_rules) + "---:|")
    ref = fit_oracle.MAG_REF
    cases: list[tuple[str, FloatArray, int]] = [
        (f"clean, N = {n}", fit_oracle.clean(np.random.default_rng(5), n).raw, 3)
        for n in (2000, 20000)
    ]
    if issue12_case:
        # benchmarks.fit's issue-12 set: 200 000 samples, 10 % disturbed, its seed
        n, fraction = 200000, 0.10
        rng = np.random.default_rng(fit_benchmark.seed_of(n, fraction))
        data = fit_benchmark.make_set(n, "full", fraction, rng)
        cases.append(("N = 200000, 10 % disturbed (issue 12)", data.raw, 1))
    for label, raw, repeats in cases:
        b = _cpu_ms(partial(fit, raw, sensor="mag", reference=ref, model="full"), 3)
        cells = []
        for rule in all_rules:
            t = _cpu_ms(partial(rule.fit, raw, "mag", ref), repeats)
            cells.append(f"{t:.1f} ({t / b:.1f}x)")
        scipy = "-"
        if repeats == 1:
            s = _cpu_ms(partial(fit_benchmark.scipy_fit, raw, ref, "full", "cauchy"), 3)
            scipy = f"{s:.1f} ({s / b:.1f}x)"
        print(f"| {label} | {b:.1f} | {' | '.join(cells)} | {scipy} |")
    print()


def simulated_time_blocks(seeds: int = 10) -> None:
    """Hand sweeps like qmc5883l_suarez_noisy (N 2275, K eigenvalues 1.45 / 1 / 0.66
    about random axes, isotropic raw noise of 5 % of the raw radius, in sweep order),
    scored as the real benchmark scores a recording by time blocks. "truth": the same
    score of the held-out samples without their noise (the calibration's own error)."""
    print("Simulated noisy hand sweeps, scored by the real benchmark's time blocks (seeds 0-9):")
    print()
    print(
        "| seed | robust / paper held-out [95 %] | interval above 1? | "
        "truth robust % | truth paper % |"
    )
    print("|---:|---|---|---:|---:|")
    above = 0
    for seed in range(seeds):
        g = np.random.default_rng(seed)
        rotation, _ = np.linalg.qr(g.normal(size=(3, 3)))
        k_true = rotation @ np.diag([1.45, 1.0, 0.66]) @ rotation.T
        truth = SensorModel(k_true, np.array([-300.0, 200.0, -100.0]))
        u = rr.sweep_directions(2275, g)
        clean = truth.invert(1000.0 * u)
        scale = rr.training_reference(clean)
        noisy = clean + g.normal(scale=0.05 * scale, size=clean.shape)
        held = {
            m: rr.held_out(noisy, "time", rr.icocal_fitter(m, "mag")) for m in ("robust", "paper")
        }
        truth_err = {}
        for m in ("robust", "paper"):
            noiseless = np.empty(clean.shape[0])
            for part in rr.folds(noisy, "time"):
                keep = np.ones(noisy.shape[0], dtype=bool)
                keep[part] = False
                model, r, _ = rr.icocal_fitter(m, "mag")(noisy[keep])
                noiseless[part] = rr.deviations(model, r, clean[part])
            truth_err[m] = 100.0 * float(np.median(noiseless))
        text, _, is_above = _interval_text(held["robust"], held["paper"])
        above += is_above
        print(
            f"| {seed} | {text} | {'yes' if is_above else 'no'} | "
            f"{truth_err['robust']:.3f} | {truth_err['paper']:.3f} |"
        )
    print()
    print(f"intervals entirely above 1: {above} of {seeds}")
    print()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-oracle", action="store_true", help="no oracle table")
    parser.add_argument("--only-simulated", action="store_true", help="the simulated sweeps alone")
    parser.add_argument(
        "--issue12-cost",
        action="store_true",
        help="also time the rules on benchmarks.fit's 200 000-sample set, with scipy-cauchy",
    )
    parser.add_argument("--only-cost", action="store_true", help="the cost table alone")
    args = parser.parse_args(argv)
    start = dt.datetime.now(dt.UTC)
    print(f"# final-stage selection: {start:%Y-%m-%d %H:%M:%S} UTC")
    print(f"# machine: {describe()}; load {os.getloadavg()[0]:.1f}")
    print()
    if args.only_cost:
        cost_table(rules(), args.issue12_cost)
    elif not args.only_simulated:
        all_rules = rules()
        real_tables(all_rules)
        if not args.skip_oracle:
            oracle_tables(all_rules)
        cost_table(all_rules, args.issue12_cost)
    if not args.only_cost:
        simulated_time_blocks()
    end = dt.datetime.now(dt.UTC)
    seconds = (end - start).total_seconds()
    print(f"# done {end:%H:%M:%S} UTC, {seconds:.0f} s; load {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
