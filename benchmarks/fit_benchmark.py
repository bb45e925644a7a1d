"""Benchmark of the calibration fit against scipy.optimize.least_squares and an oracle.

Run: .venv/bin/python -m benchmarks.fit [--quick] [--sizes 20 200000]
(or python -m benchmarks.fit_benchmark). --sizes runs only those N and leaves out the
oracle-per-scenario table (``--sizes 20``: the face-means rows and targets in seconds).

For N = 20 (accelerometer face means on the 20 icosahedron faces), 2 000, 20 000
and 200 000 (magnetometer samples on the sphere), clean and with 15 % scattered
outliers (icocal.calibration.synthetic; 3 of the 20 faces), plus 10 % at
N = 200 000 (issue 12's case), both models: max bias error, max scale error,
RMS calibrated-magnitude error against the truth, median fit time. A last
table checks issue 12's targets: robust at least 5x faster than scipy-cauchy
on 200 000 samples with 10 % disturbed (with an error no worse) and on 20
face means, and a peak memory under 3x the input at 200 000 samples.
scipy: trf with loss cauchy / soft_l1 on the same normalised residuals
1 - |K (x + b)|^2, the same algebraic starting point, the analytic Jacobian,
x_scale="jac" and f_scale = 2 x 1.4826 MAD of the residuals at the start.
Oracle: LM on Sampson's distance over the undisturbed samples alone, the likelihood
limit (benchmarks.fit_oracle; issue 16). A last table measures robust against it
per outlier scenario.

Times are CPU time of the calling process (time.process_time), with BLAS
limited to one thread for every method: on a shared 2-core machine wall time
swings 2-3x with other jobs, CPU time much less, and one BLAS thread keeps
threading overhead out of both our fit and scipy's.
"""

from __future__ import annotations

import os

# Before numpy loads: one BLAS thread for every method (see the module doc).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime as dt  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from benchmarks.fit_oracle import (  # noqa: E402
    RATIO_MAX_TARGET,
    RATIO_MEDIAN_TARGET,
    likelihood_rows,
    sampson_oracle,
)
from benchmarks.machine import describe  # noqa: E402
from icocal.calibration import CalibrationError, SensorModel, fit  # noqa: E402
from icocal.calibration import synthetic as syn  # noqa: E402
from icocal.calibration.initial import algebraic_start, sphere_start  # noqa: E402
from icocal.calibration.normal_equations import MomentSums, jacobian_rows  # noqa: E402
from icocal.geometry import Icosahedron  # noqa: E402
from icocal.units import STANDARD_GRAVITY  # noqa: E402

MAG_REF = 32.0  # uT, the paper's field (Peng et al. 2022, Sec. IV-A)
MAG_NOISE = 0.6  # uT, roughly one AK8963 sample's noise at 0.15 uT/LSB
FACE_NOISE = 5e-3  # m/s^2, a 10 s face mean at 400 Hz (paper Sec. V)
METHODS = ("lm", "paper", "robust", "scipy-cauchy", "scipy-soft_l1", "oracle")
# Shares of disturbed samples per size: none and 15 % everywhere (the earlier tables'
# cases, same seeds), and issue 12's 10 % at 200 000.
FRACTIONS: dict[int, tuple[float, ...]] = {
    20: (0.0, 0.15),
    2000: (0.0, 0.15),
    20000: (0.0, 0.15),
    200000: (0.0, 0.15, 0.10),
}
SPEED_TARGET = 5.0  # issue 12: at least 5x faster than scipy-cauchy
MEMORY_TARGET = 3.0  # issue 12: peak under 3x the input's size


def scipy_fit(raw: np.ndarray, reference: float, kind: str, loss: str) -> SensorModel:
    centre = np.median(raw, axis=0)
    x = (raw - centre) / reference
    start = algebraic_start(MomentSums(x, np.ones(len(x))).G, kind)  # type: ignore[arg-type]
    if start is None:
        start = sphere_start(x, np.ones(len(x)), kind)  # type: ignore[arg-type]

    def residual(t: np.ndarray) -> np.ndarray:
        return 1.0 - jacobian_rows(x, t, kind)[0]  # type: ignore[arg-type]

    def jac(t: np.ndarray) -> np.ndarray:
        return -jacobian_rows(x, t, kind)[1]  # type: ignore[arg-type]

    r0 = residual(start)
    f_scale = 2.0 * 1.4826 * float(np.median(np.abs(r0 - np.median(r0))))
    out = least_squares(
        residual, start, jac=jac, method="trf", loss=loss, f_scale=f_scale, x_scale="jac"
    )
    est = SensorModel.from_theta(out.x, kind)  # type: ignore[arg-type]
    return SensorModel(est.K, reference * est.b - centre, kind)  # type: ignore[arg-type]


def make_set(n: int, kind: str, fraction: float, rng: np.random.Generator) -> syn.SyntheticSet:
    if n == 20:
        ref = STANDARD_GRAVITY
        truth = syn.random_model(rng, kind, ref, bias_fraction=0.1)
        return syn.face_means_set(
            truth, ref, Icosahedron().normals, FACE_NOISE, rng, outlier_count=round(fraction * n)
        )
    truth = syn.random_model(rng, kind, MAG_REF)
    return syn.sphere_set(truth, MAG_REF, n, MAG_NOISE, rng, outlier_fraction=fraction)


def seed_of(n: int, fraction: float) -> int:
    """The earlier tables' seeds (n, n + 1 for 15 %), so their error columns stay comparable."""
    return n + {0.0: 0, 0.15: 1}.get(fraction, 2)


def label(fraction: float) -> str:
    return f"{round(100 * fraction)} %" if fraction else "none"


def run_method(method: str, data: syn.SyntheticSet, kind: str) -> tuple[SensorModel, float, bool]:
    """(model, CPU seconds, whether a robust fit found no outliers: one outer iteration)."""
    ref = data.reference
    sensor = "accel" if data.raw.shape[0] == 20 else "mag"
    call: Callable[[], tuple[SensorModel, bool]]
    if method.startswith("scipy-"):
        loss = method.split("-", 1)[1]

        def call() -> tuple[SensorModel, bool]:
            return scipy_fit(data.raw, ref, kind, loss), False
    elif method == "oracle":

        def call() -> tuple[SensorModel, bool]:
            return sampson_oracle(data.raw[data.inlier], ref, kind), False  # type: ignore[arg-type]
    else:

        def call() -> tuple[SensorModel, bool]:
            r = fit(data.raw, sensor=sensor, reference=ref, model=kind, method=method)  # type: ignore[arg-type]
            return r.model, r.quality.outer_iterations == 1

    t0 = time.process_time()
    model, kept = call()
    return model, time.process_time() - t0, kept


def bench_case(
    n: int, kind: str, fraction: float, trials: int, seed: int
) -> dict[str, dict[str, float]]:
    rng = np.random.default_rng(seed)
    acc: dict[str, dict[str, list[float]]] = {
        m: {"bias": [], "scale": [], "mag": [], "time": []} for m in METHODS
    }
    failures = dict.fromkeys(METHODS, 0)
    kept = 0
    for _ in range(trials):
        data = make_set(n, kind, fraction, rng)
        for method in METHODS:
            try:
                model, seconds, lm_kept = run_method(method, data, kind)
            except CalibrationError:
                failures[method] += 1  # counted and shown, not averaged in
                continue
            kept += int(method == "robust" and lm_kept)
            a = acc[method]
            a["bias"].append(float(np.max(np.abs(model.b - data.truth.b))))
            a["scale"].append(float(np.max(np.abs(model.K - data.truth.K))))
            a["mag"].append(syn.magnitude_error_vs_truth(model, data.truth, data.reference) ** 2)
            a["time"].append(seconds)
    return {
        m: {
            "bias": float(np.mean(v["bias"])),
            "scale": float(np.mean(v["scale"])),
            "mag_pct": 100.0 * float(np.sqrt(np.mean(v["mag"]))),
            "time_ms": 1000.0 * statistics.median(v["time"]) if v["time"] else float("nan"),
            "failed": failures[m],
            "trials": trials,
            "kept": kept if m == "robust" else 0,
        }
        for m, v in acc.items()
    }


def peak_memory_mb(n: int, kind: str, fraction: float) -> tuple[float, float]:
    data = make_set(n, kind, fraction, np.random.default_rng(1))
    tracemalloc.start()
    fit(data.raw, sensor="mag", reference=data.reference, model=kind)  # type: ignore[arg-type]
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 1e6, data.raw.nbytes / 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N up to 20 000, 2 trials")
    parser.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        choices=sorted(FRACTIONS),
        help="only these N, without the oracle-per-scenario table (20: the face means alone)",
    )
    args = parser.parse_args(argv)
    sizes: tuple[int, ...] = (20, 2000, 20000) if args.quick else (20, 2000, 20000, 200000)
    if args.sizes:
        sizes = tuple(sorted(set(args.sizes)))
    trials = {20: 60, 2000: 10, 20000: 3, 200000: 3}  # N = 20 and 2 000: sub-ms times, noisier
    print(f"# fit benchmark, {dt.datetime.now().isoformat(timespec='minutes')}, {describe()}")
    print("errors: mean over trials; time: median CPU time; mag err: RMS over trials of the RMS")
    print("calibrated-magnitude error against the truth on uniform directions\n")
    print(
        "| N | outliers | model | method | max bias err | max scale err | mag err % | time ms "
        "| failed |"
    )
    print("|---:|---|---|---|---:|---:|---:|---:|---:|")
    summary: list[str] = []
    targets: list[str] = []
    for n in sizes:
        for fraction in FRACTIONS[n]:
            for kind in ("diagonal", "full"):
                res = bench_case(
                    n, kind, fraction, 2 if args.quick else trials[n], seed=seed_of(n, fraction)
                )
                for m in METHODS:
                    r = res[m]
                    print(
                        f"| {n} | {label(fraction)} | {kind} | {m} | "
                        f"{r['bias']:.2e} | {r['scale']:.2e} | {r['mag_pct']:.4f} | "
                        f"{r['time_ms']:.2f} | {r['failed']}/{r['trials']} |"
                    )
                rob = res["robust"]
                best_scipy = min(("scipy-cauchy", "scipy-soft_l1"), key=lambda k: res[k]["mag_pct"])
                speed_row = speed_target(n, fraction, kind, res)
                if speed_row:
                    targets.append(speed_row)
                summary.append(
                    f"| {n} | {label(fraction)} | {kind} | "
                    f"{rob['mag_pct'] / res['oracle']['mag_pct']:.2f} | "
                    f"{rob['mag_pct'] / res['lm']['mag_pct']:.2f} | "
                    f"{rob['mag_pct'] / res['paper']['mag_pct']:.2f} | "
                    f"{res['scipy-cauchy']['time_ms'] / rob['time_ms']:.1f} | "
                    f"{res['scipy-soft_l1']['time_ms'] / rob['time_ms']:.1f} | "
                    f"{best_scipy} {res[best_scipy]['mag_pct'] / rob['mag_pct']:.2f} | "
                    f"{1e6 * rob['time_ms'] / 1000 / n:.2f} | {rob['kept']}/{rob['trials']} |"
                )
    print("\nRatios (robust against the others):\n")
    print(
        "| N | outliers | model | err / oracle | err / lm | err / paper | cauchy time / robust "
        "| soft_l1 time / robust | best scipy: err / robust err | robust us per sample "
        "| robust found no outliers |"
    )
    print("|---:|---|---|---:|---:|---:|---:|---:|---|---:|---:|")
    print("\n".join(summary))
    n_mem = sizes[-1]
    memory_sizes = [n for n in sorted({2000, n_mem}) if n in sizes and n > 20]
    if memory_sizes:
        print("\nPeak traced memory of one robust fit (tracemalloc), input size beside it:\n")
    for kind in ("diagonal", "full") if memory_sizes else ():
        for n in memory_sizes:
            for fraction in (0.15, 0.10) if n == 200000 else (0.15,):
                peak, size = peak_memory_mb(n, kind, fraction)
                print(
                    f"- {kind}, N = {n}, {label(fraction)} disturbed: peak {peak:.2f} MB "
                    f"for {size:.2f} MB of input ({peak / size:.2f}x)"
                )
                if n == 200000 and fraction == 0.10:
                    met = "yes" if peak / size < MEMORY_TARGET else "NO"
                    targets.append(
                        f"| memory, N = {n}, 10 % disturbed, {kind} | peak {peak:.2f} MB | "
                        f"input {size:.2f} MB | {peak / size:.2f}x | "
                        f"< {MEMORY_TARGET:g}x the input | {met} |"
                    )
    print("\nIssue 12 targets (robust against scipy-cauchy, same run):\n")
    print("| case | ours | scipy-cauchy | ratio | target | met? |")
    print("|---|---:|---:|---:|---|---|")
    print("\n".join(targets))
    if args.sizes:  # (the oracle table has sizes of its own)
        return 0
    print("\nThe likelihood limit: robust against the oracle per scenario (magnetometer,")
    print("full K, 0.6 uT noise on 32 uT; RMS over trials of the calibrated-magnitude error):\n")
    print("| scenario | N | trials | robust err % | oracle err % | ratio |")
    print("|---|---:|---:|---:|---:|---:|")
    rows, ratios = likelihood_rows({2000: 2, 20000: 1} if args.quick else {2000: 8, 20000: 3})
    print("\n".join(rows))
    median, largest = statistics.median(ratios), max(ratios)
    median_met = "met" if median <= RATIO_MEDIAN_TARGET else "NOT met"
    largest_met = "met" if largest <= RATIO_MAX_TARGET else "NOT met"
    print(
        f"\nmedian ratio {median:.2f} (target <= {RATIO_MEDIAN_TARGET:g}: {median_met}); "
        f"largest {largest:.2f} (target <= {RATIO_MAX_TARGET:g}: {largest_met})"
    )
    if args.quick:
        print("\n(--quick: no N = 200 000 rows; run without it for the magnetometer targets.)")
    return 0


def speed_target(n: int, fraction: float, kind: str, res: dict[str, dict[str, float]]) -> str:
    """A row of the targets table for issue 12's cases, or "" for the other cases."""
    ours, scipy = res["robust"], res["scipy-cauchy"]
    ratio = scipy["time_ms"] / ours["time_ms"]
    if n == 20:
        met = ratio >= SPEED_TARGET
        return (
            f"| accel, 20 face means, {round(fraction * n) or 'none'} of 20 disturbed, {kind} | "
            f"{ours['time_ms']:.2f} ms | {scipy['time_ms']:.2f} ms | {ratio:.1f}x | "
            f">= {SPEED_TARGET:g}x | {'yes' if met else 'NO'} |"
        )
    if n == 200000 and fraction == 0.10:
        no_worse = ours["mag_pct"] <= scipy["mag_pct"]
        met = ratio >= SPEED_TARGET and no_worse
        return (
            f"| mag, N = {n}, 10 % disturbed, {kind} (mag err {ours['mag_pct']:.4f} % "
            f"vs {scipy['mag_pct']:.4f} %) | {ours['time_ms']:.2f} ms | "
            f"{scipy['time_ms']:.2f} ms | {ratio:.1f}x | >= {SPEED_TARGET:g}x, error no worse | "
            f"{'yes' if met else 'NO'} |"
        )
    return ""


if __name__ == "__main__":
    raise SystemExit(main())
