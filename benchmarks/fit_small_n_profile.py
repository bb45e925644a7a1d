"""Where the time of a 20-face-mean fit goes: robust's pieces beside plain LM and scipy.

Run: .venv/bin/python -m benchmarks.fit_small_n_profile [--rounds 5]

The benchmark's N = 20 sets (benchmarks.fit: same seeds, 60 per case), fitted again and
again in one warm process; each piece is timed by a wrapper around the function that
does it (CPU time, one BLAS thread, the wrappers' own cost included, about 0.3 us a
call): the least-median search with its comparison against the start (``search``),
the sequential t-test with its Jacobian (``t-test``), the re-weighting loop with its
weights, LM steps and residuals (``outer loop``: with outliers only), every other LM run
with its normal equations (``LM``: the first fit, the concentration step, the finishing
runs), the pass/fail checks (planarity, identifiability at the start),
the report's condition number, standard errors and magnitude errors (``report``) and
the rest (validation, medians, moment sums, algebraic start, residuals, the outer
records, the Python between them). Times are means per fit over the cases' sets,
the minimum over ``--rounds`` rounds. The last column is what robust's ratio to
scipy-cauchy would be if the search and the t-test cost nothing: what the shared
path alone allows.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.fit_benchmark import make_set, scipy_fit, seed_of  # noqa: E402
from benchmarks.machine import describe  # noqa: E402
from icocal.calibration import fit, lm, outer, robust  # noqa: E402
from icocal.calibration import synthetic as syn  # noqa: E402
from icocal.vocabulary import MODEL_KINDS, ModelKind  # noqa: E402

FIT_MODULE = sys.modules["icocal.calibration.fit"]  # (the package exports the function)
PIECES = ("search", "t-test", "outer loop", "LM", "checks", "report")
_spent: dict[str, float] = defaultdict(float)
_depth = [0]


def _timed(piece: str | Callable[..., str], function: Callable[..., Any]) -> Callable[..., Any]:
    """function, adding its CPU time to piece (outermost wrapped call only: no double count)."""

    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if _depth[0]:
            return function(*args, **kwargs)
        name = piece if isinstance(piece, str) else piece(*args, **kwargs)
        _depth[0] += 1
        t0 = time.process_time()
        try:
            return function(*args, **kwargs)
        finally:
            _spent[name] += time.process_time() - t0
            _depth[0] -= 1

    return wrapper


def _evidence_piece(*args: Any, **kwargs: Any) -> str:
    search = kwargs["search"] if "search" in kwargs else args[3]
    return "search" if search else "t-test"


def _install() -> None:
    """Wrap the pieces where the fit looks them up (module attributes, set by name)."""
    setattr(robust, "_evidence", _timed(_evidence_piece, robust._evidence))  # noqa: B010
    setattr(robust, "iterate", _timed("outer loop", outer.iterate))  # noqa: B010
    lm_timed = _timed("LM", lm.levenberg_marquardt)
    for module in (outer, robust, FIT_MODULE):
        setattr(module, "levenberg_marquardt", lm_timed)  # noqa: B010
    for name in ("_check_not_planar", "_check_diversity"):
        setattr(FIT_MODULE, name, _timed("checks", getattr(FIT_MODULE, name)))
    for name in ("condition_and_standard_errors", "magnitude_errors_from_residuals"):
        setattr(FIT_MODULE, name, _timed("report", getattr(FIT_MODULE, name)))


def _mean_cpu_us(sets: list[syn.SyntheticSet], one: Callable[[syn.SyntheticSet], object]) -> float:
    """Mean CPU time of one(d) over the sets, in us."""
    t0 = time.process_time()
    for d in sets:
        one(d)
    return 1e6 * (time.process_time() - t0) / len(sets)


def _runner(kind: ModelKind, method: str) -> Callable[[syn.SyntheticSet], object]:
    if method == "scipy-cauchy":
        return lambda d: scipy_fit(d.raw, d.reference, kind, "cauchy")
    return lambda d: fit(
        d.raw,
        sensor="accel",
        reference=d.reference,
        model=kind,
        method=method,  # type: ignore[arg-type]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    print(f"# 20-face fit profile, {describe()}, load {os.getloadavg()[0]:.1f}")
    print("(us per fit, CPU time; pieces of robust: see the module doc)\n")
    print(
        "| case | scipy-cauchy | lm | robust | "
        + " | ".join(PIECES)
        + " | rest | ratio | ratio without search and t-test |"
    )
    print("|---|" + "---:|" * (len(PIECES) + 6))
    cases: list[tuple[float, ModelKind, list[syn.SyntheticSet]]] = []
    for fraction in (0.0, 0.15):
        for kind in MODEL_KINDS:
            rng = np.random.default_rng(seed_of(20, fraction))
            cases.append((fraction, kind, [make_set(20, kind, fraction, rng) for _ in range(60)]))
    methods = ("scipy-cauchy", "lm", "robust")
    plain: list[dict[str, float]] = []
    for _, kind, sets in cases:  # before the wrappers go in: the plain timings
        plain.append(
            {
                method: min(_mean_cpu_us(sets, _runner(kind, method)) for _ in range(args.rounds))
                for method in methods
            }
        )
    _install()
    for (fraction, kind, sets), best in zip(cases, plain, strict=True):
        pieces: dict[str, float] = {"total": float("inf")}
        for _ in range(args.rounds):
            _spent.clear()
            total = _mean_cpu_us(sets, _runner(kind, "robust"))
            if total < pieces["total"]:
                pieces = {k: 1e6 * v / len(sets) for k, v in _spent.items()}
                pieces["total"] = total
        shown = [pieces.get(p, 0.0) for p in PIECES]
        rest = pieces["total"] - sum(shown)
        tests = pieces.get("search", 0.0) + pieces.get("t-test", 0.0)
        robust_us = best["robust"]
        shared = robust_us * (1.0 - tests / pieces["total"])
        label = f"{kind}, {round(20 * fraction) or 'none'} of 20 disturbed"
        print(
            f"| {label} | {best['scipy-cauchy']:.0f} | {best['lm']:.0f} | {robust_us:.0f} | "
            + " | ".join(f"{v:.0f}" for v in shown)
            + f" | {rest:.0f} | {best['scipy-cauchy'] / robust_us:.1f}x | "
            f"{best['scipy-cauchy'] / shared:.1f}x |"
        )
    print(
        "\n(scipy-cauchy, lm and robust: unwrapped runs in the same process; the pieces: a"
        " wrapped robust run, whose total is a little larger)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
