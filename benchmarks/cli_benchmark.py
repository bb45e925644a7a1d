"""Whole-command timing of `icocal fit` against the targets of issue 12.

Run: .venv/bin/python -m benchmarks.cli_benchmark [--runs N] [--rows N]

(a) `icocal fit --sensor accel` on a 20-row CSV (face means on the icosahedron's
    20 faces) against `python -c "import numpy, scipy.linalg"`: target at most 2x.
(b) `icocal fit --sensor mag --reference 32` on a 200 000-row CSV (15 % scattered
    outliers) against benchmarks/cli_baseline.py (np.loadtxt + scipy least_squares
    + json.dumps on the same file): target at least 2x faster.

Wall time of whole processes, interpreter start-up included. The two commands of a
case run interleaved, their order swapped every round, after one warm-up each, so
that the load of a shared machine falls on both alike; the figures are medians
(with min-max) over --runs rounds. Both fits' answers are compared, so the
baseline is seen to do the same work.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import describe
from icocal.calibration import synthetic as syn
from icocal.geometry import Icosahedron
from icocal.units import STANDARD_GRAVITY

MAG_REF = 32.0  # uT, the paper's field (Peng et al. 2022, Sec. IV-A)
MAG_NOISE = 0.6  # uT, as benchmarks/fit_benchmark.py
FACE_NOISE = 5e-3  # m/s^2, a 10 s face mean at 400 Hz (paper Sec. V)
OUTLIER_FRACTION = 0.15
BASELINE_SCRIPT = Path(__file__).with_name("cli_baseline.py")


def icocal_command() -> list[str]:
    """The installed console script beside this interpreter, else ``python -m icocal``."""
    script = Path(sys.executable).with_name("icocal")
    return [str(script)] if script.exists() else [sys.executable, "-m", "icocal"]


def write_csv(path: Path, raw: np.ndarray) -> Path:
    np.savetxt(path, raw, fmt="%.9g", delimiter=",", header="x,y,z", comments="")
    return path


def wall(cmd: list[str]) -> tuple[float, str]:
    """(seconds, stdout) of one whole process; a failure stops the benchmark."""
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {done.returncode}: {done.stderr.strip()}")
    return elapsed, done.stdout


def interleaved(first: list[str], second: list[str], runs: int) -> tuple[list[float], ...]:
    """Wall times of both commands, ``runs`` each, alternating which goes first."""
    wall(first), wall(second)  # warm-up: page cache, .pyc files
    times: tuple[list[float], list[float]] = ([], [])
    for r in range(runs):
        order = ((0, first), (1, second)) if r % 2 == 0 else ((1, second), (0, first))
        for slot, cmd in order:
            times[slot].append(wall(cmd)[0])
    return times


def summary(times: list[float]) -> str:
    return f"{statistics.median(times):.3f} ({min(times):.3f}-{max(times):.3f})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=9, help="rounds per case (default 9)")
    parser.add_argument("--rows", type=int, default=200_000, help="rows of case (b)")
    args = parser.parse_args(argv)

    rng = np.random.default_rng(12)
    accel_truth = syn.random_model(rng, "diagonal", STANDARD_GRAVITY, bias_fraction=0.1)
    faces = syn.face_means_set(
        accel_truth, STANDARD_GRAVITY, Icosahedron().normals, FACE_NOISE, rng
    )
    mag_truth = syn.random_model(rng, "diagonal", MAG_REF)
    sphere = syn.sphere_set(
        mag_truth, MAG_REF, args.rows, MAG_NOISE, rng, outlier_fraction=OUTLIER_FRACTION
    )
    icocal = icocal_command()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="icocal-cli-bench-") as tmp:
        accel_csv = write_csv(Path(tmp) / "accel20.csv", faces.raw)
        mag_csv = write_csv(Path(tmp) / "mag.csv", sphere.raw)
        imports = [sys.executable, "-c", "import numpy, scipy.linalg"]
        fit20 = [*icocal, "fit", "--sensor", "accel", str(accel_csv)]
        base = [sys.executable, str(BASELINE_SCRIPT), str(mag_csv), str(MAG_REF)]
        fit_big = [*icocal, "fit", "--sensor", "mag", "--reference", str(MAG_REF), str(mag_csv)]

        t_import, t_fit20 = interleaved(imports, fit20, args.runs)
        t_base, t_big = interleaved(base, fit_big, args.runs)
        ours = json.loads(wall(fit_big)[1])
        theirs = json.loads(wall(base)[1])
    load_after = os.getloadavg()

    ratio_a = statistics.median(t_fit20) / statistics.median(t_import)
    ratio_b = statistics.median(t_base) / statistics.median(t_big)
    when = dt.datetime.now(dt.UTC).isoformat(timespec="minutes")
    print(f"# icocal fit, whole command, {when}, {describe()}")
    print(
        f"wall seconds, median (min-max) of {args.runs} interleaved runs; load average "
        f"{load_before[0]:.1f} before, {load_after[0]:.1f} after\n"
    )
    print("| case | baseline | baseline s | `icocal fit` s | ratio | target | met |")
    print("|---|---|---:|---:|---:|---|---|")
    print(
        f'| (a) 20 accel rows | `python -c "import numpy, scipy.linalg"` | '
        f"{summary(t_import)} | {summary(t_fit20)} | {ratio_a:.2f}x the import | <= 2x | "
        f"{'yes' if ratio_a <= 2.0 else 'no'} |"
    )
    print(
        f"| (b) {args.rows} mag rows | loadtxt + least_squares + json.dumps | "
        f"{summary(t_base)} | {summary(t_big)} | {ratio_b:.2f}x faster | >= 2x | "
        f"{'yes' if ratio_b >= 2.0 else 'no'} |"
    )
    bias_gap = np.max(np.abs(np.subtract(ours["bias"], theirs["bias"])))
    scale_gap = np.max(np.abs(np.subtract(ours["scale"], theirs["scale"])))
    bias_err = np.max(np.abs(np.subtract(ours["bias"], mag_truth.b)))
    print(
        f"\n(b) answers: icocal vs baseline max |bias gap| {bias_gap:.3g} uT, "
        f"max |scale gap| {scale_gap:.3g}; icocal max bias error vs truth {bias_err:.3g} uT; "
        f"baseline least_squares evaluations {theirs['nfev']}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
