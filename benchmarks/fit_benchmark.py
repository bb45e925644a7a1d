"""Benchmark of the calibration fit against scipy.optimize.least_squares and an oracle.

Run: .venv/bin/python -m benchmarks.fit_benchmark [--quick]   (or python -m benchmarks.fit)

For N = 20 (accelerometer face means on the 20 icosahedron faces), 2 000, 20 000
and 200 000 (magnetometer samples on the sphere), clean and with 15 % scattered
outliers (icocal.calibration.synthetic), both models: max bias error, max scale
error, RMS calibrated-magnitude error against the truth, median fit time.
scipy: trf with loss cauchy / soft_l1 on the same normalised residuals
1 - |K (x + b)|^2, the same algebraic starting point, the analytic Jacobian,
x_scale="jac" and f_scale = 2 x 1.4826 MAD of the residuals at the start.
Oracle: plain LM on the inliers alone (the attainable limit).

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
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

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


def make_set(n: int, kind: str, outliers: bool, rng: np.random.Generator) -> syn.SyntheticSet:
    if n == 20:
        ref = STANDARD_GRAVITY
        truth = syn.random_model(rng, kind, ref, bias_fraction=0.1)
        return syn.face_means_set(
            truth, ref, Icosahedron().normals, FACE_NOISE, rng, outlier_count=3 if outliers else 0
        )
    truth = syn.random_model(rng, kind, MAG_REF)
    return syn.sphere_set(
        truth, MAG_REF, n, MAG_NOISE, rng, outlier_fraction=0.15 if outliers else 0.0
    )


def run_method(method: str, data: syn.SyntheticSet, kind: str) -> tuple[SensorModel, float, bool]:
    """(model, CPU seconds, whether a robust fit found no outliers: one outer iteration)."""
    ref = data.reference
    call: Callable[[], tuple[SensorModel, bool]]
    if method.startswith("scipy-"):
        loss = method.split("-", 1)[1]

        def call() -> tuple[SensorModel, bool]:
            return scipy_fit(data.raw, ref, kind, loss), False
    else:
        raw = data.raw[data.inlier] if method == "oracle" else data.raw
        name = "lm" if method == "oracle" else method

        def call() -> tuple[SensorModel, bool]:
            r = fit(raw, sensor="mag", reference=ref, model=kind, method=name)  # type: ignore[arg-type]
            return r.model, r.quality.outer_iterations == 1

    t0 = time.process_time()
    model, kept = call()
    return model, time.process_time() - t0, kept


def bench_case(
    n: int, kind: str, outliers: bool, trials: int, seed: int
) -> dict[str, dict[str, float]]:
    rng = np.random.default_rng(seed)
    acc: dict[str, dict[str, list[float]]] = {
        m: {"bias": [], "scale": [], "mag": [], "time": []} for m in METHODS
    }
    failures = dict.fromkeys(METHODS, 0)
    kept = 0
    for _ in range(trials):
        data = make_set(n, kind, outliers, rng)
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


def peak_memory_mb(n: int, kind: str) -> tuple[float, float]:
    data = make_set(n, kind, True, np.random.default_rng(1))
    tracemalloc.start()
    fit(data.raw, sensor="mag", reference=data.reference, model=kind)  # type: ignore[arg-type]
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 1e6, data.raw.nbytes / 1e6


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (
        f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}, numpy {np.__version__}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N up to 20 000, 2 trials")
    args = parser.parse_args(argv)
    sizes = (20, 2000, 20000) if args.quick else (20, 2000, 20000, 200000)
    trials = {20: 60, 2000: 10, 20000: 3, 200000: 3}  # N = 20 and 2 000: sub-ms times, noisier
    print(f"# fit benchmark, {dt.datetime.now().isoformat(timespec='minutes')}, {machine()}")
    print("errors: mean over trials; time: median CPU time; mag err: RMS over trials of the RMS")
    print("calibrated-magnitude error against the truth on uniform directions\n")
    print(
        "| N | outliers | model | method | max bias err | max scale err | mag err % | time ms "
        "| failed |"
    )
    print("|---:|---|---|---|---:|---:|---:|---:|---:|")
    summary: list[str] = []
    for n in sizes:
        for outliers in (False, True):
            for kind in ("diagonal", "full"):
                res = bench_case(
                    n, kind, outliers, 2 if args.quick else trials[n], seed=n + outliers
                )
                for m in METHODS:
                    r = res[m]
                    print(
                        f"| {n} | {'15 %' if outliers else 'none'} | {kind} | {m} | "
                        f"{r['bias']:.2e} | {r['scale']:.2e} | {r['mag_pct']:.4f} | "
                        f"{r['time_ms']:.2f} | {r['failed']}/{r['trials']} |"
                    )
                rob = res["robust"]
                best_scipy = min(("scipy-cauchy", "scipy-soft_l1"), key=lambda k: res[k]["mag_pct"])
                summary.append(
                    f"| {n} | {'15 %' if outliers else 'none'} | {kind} | "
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
    print("\nPeak traced memory of one robust fit (tracemalloc), input size beside it:\n")
    for kind in ("diagonal", "full"):
        for n in sorted({2000, n_mem}):
            peak, size = peak_memory_mb(n, kind)
            print(
                f"- {kind}, N = {n}: peak {peak:.2f} MB for {size:.2f} MB of input "
                f"({peak / size:.2f}x)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
