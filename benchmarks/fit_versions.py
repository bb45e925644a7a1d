"""Two versions of the 20-face fit side by side in one process, against scipy-cauchy.

Run: .venv/bin/python -m benchmarks.fit_versions OLD_SERVICE_DIR [--rounds 8]
(e.g. the ``service`` folder of a ``git worktree add --detach /tmp/base <commit>``; the
version under test is the ``icocal`` this process imports, as for the other benchmarks).

On a shared machine the time of one fit swings by tens of % between runs a minute
apart, more than a speed-up of a few % moves it. Here both versions and scipy run on
the same sets in the same process, interleaved set by set, and each fit's time is the
minimum CPU time over ``--rounds`` rounds (the fit without the other jobs' interference,
as far as CPU time shows it); the table gives the mean of those minima over the
benchmark's 60 sets per case (benchmarks.fit: same seeds), for plain ``lm`` and the
default ``robust``, and their ratios to scipy-cauchy (benchmarks.fit.scipy_fit).
The version timed first after scipy pays a few % for it (measured by timing the new
version twice, first and last): the old version takes that place here.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.machine import describe  # noqa: E402

FitFunction = Callable[..., Any]


def _load_fit(service_dir: str | None) -> FitFunction:
    """icocal's fit from service_dir (None: the one on the path), as a separate copy."""
    for name in [m for m in sys.modules if m == "icocal" or m.startswith("icocal.")]:
        del sys.modules[name]
    if service_dir is not None:
        sys.path.insert(0, service_dir)
    try:
        from icocal.calibration import fit  # noqa: PLC0415  (loaded per version on purpose)
    finally:
        if service_dir is not None:
            sys.path.remove(service_dir)
    return fit


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", help="the service folder of the version to compare with")
    parser.add_argument("--rounds", type=int, default=8)
    args = parser.parse_args(argv)
    old_fit = _load_fit(args.old)
    new_fit = _load_fit(None)
    # (imported after the versions: the benchmark's helpers use the version under test)
    from benchmarks.fit_benchmark import make_set, scipy_fit, seed_of  # noqa: PLC0415

    print(f"# 20-face fit, two versions, {describe()}, load {os.getloadavg()[0]:.1f}")
    print("(us per fit: mean over the sets of each fit's minimum CPU time)\n")
    print(
        "| case | scipy-cauchy | lm old | lm new | robust old | robust new "
        "| robust ratio old -> new |"
    )
    print("|---|---:|---:|---:|---:|---:|---|")
    for fraction in (0.0, 0.15):
        for kind in ("diagonal", "full"):
            rng = np.random.default_rng(seed_of(20, fraction))
            sets = [make_set(20, kind, fraction, rng) for _ in range(60)]

            def ours(f: FitFunction, method: str, k: str = kind) -> Callable[[Any], object]:
                return lambda data: f(
                    data.raw, sensor="accel", reference=data.reference, model=k, method=method
                )

            def scipy_cauchy(data: Any, k: str = kind) -> object:
                return scipy_fit(data.raw, data.reference, k, "cauchy")

            runs: dict[str, Callable[[Any], object]] = {
                "scipy": scipy_cauchy,
                "lm old": ours(old_fit, "lm"),
                "lm new": ours(new_fit, "lm"),
                "robust old": ours(old_fit, "robust"),
                "robust new": ours(new_fit, "robust"),
            }
            best = {name: [float("inf")] * len(sets) for name in runs}
            for _ in range(args.rounds):
                for i, d in enumerate(sets):
                    for name, run in runs.items():
                        t0 = time.process_time_ns()
                        run(d)
                        spent = float(time.process_time_ns() - t0)
                        best[name][i] = min(best[name][i], spent)
            us = {name: sum(v) / len(v) / 1000.0 for name, v in best.items()}
            s = us["scipy"]
            label = f"{kind}, {round(20 * fraction) or 'none'} of 20 disturbed"
            print(
                f"| {label} | {s:.0f} | {us['lm old']:.0f} | {us['lm new']:.0f} | "
                f"{us['robust old']:.0f} | {us['robust new']:.0f} | "
                f"{s / us['robust old']:.2f}x -> {s / us['robust new']:.2f}x |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
