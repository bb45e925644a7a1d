"""Fit-by-fit agreement of two versions of the fit on the benchmark's small sets.

Run: .venv/bin/python -m benchmarks.fit_agreement save before.npz   (on the old code)
     .venv/bin/python -m benchmarks.fit_agreement compare before.npz (on the new code)

The sets are benchmarks.fit's own (same sizes, seeds and trial counts; N = 20 face
means by default, ``--sizes 20 2000`` for more), fitted by our three methods and
both models. ``compare`` prints the largest relative change of K, b, the weights and
every quality figure, and counts the fits whose iteration counts, failure or
outlier verdict changed: a speed-up that must not move results shows zeros there.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from benchmarks.fit_benchmark import FRACTIONS, make_set, seed_of
from icocal.calibration import CalibrationError, fit
from icocal.vocabulary import MODEL_KINDS, FieldSensor

METHODS = ("lm", "paper", "robust")
TRIALS = {20: 60, 2000: 10, 20000: 3}
FIGURES = (
    "residual_rms",
    "magnitude_error_rms_pct",
    "magnitude_error_max_pct",
    "outlier_fraction",
    "effective_sample_count",
    "condition_number",
)
COUNTS = ("outer_iterations", "lm_iterations", "weights_settled")


def run_all(sizes: list[int], face_sets: int = TRIALS[20]) -> dict[str, np.ndarray]:
    """Every fit's numbers, keyed "N/fraction/model/trial/method/what"; face_sets: how
    many N = 20 sets per case (the benchmark's 60 first, then more from the same seed)."""
    out: dict[str, np.ndarray] = {}
    for n in sizes:
        for fraction in FRACTIONS[n]:
            for kind in MODEL_KINDS:
                rng = np.random.default_rng(seed_of(n, fraction))
                for trial in range(face_sets if n == 20 else TRIALS[n]):
                    data = make_set(n, kind, fraction, rng)
                    sensor: FieldSensor = "accel" if n == 20 else "mag"
                    for method in METHODS:
                        key = f"{n}/{fraction}/{kind}/{trial}/{method}"
                        try:
                            r = fit(
                                data.raw,
                                sensor=sensor,
                                reference=data.reference,
                                model=kind,
                                method=method,  # type: ignore[arg-type]
                            )
                        except CalibrationError as exc:
                            out[f"{key}/failed"] = np.array(type(exc).__name__)
                            continue
                        q = r.quality
                        out[f"{key}/K"] = r.model.K
                        out[f"{key}/b"] = r.model.b
                        out[f"{key}/weights"] = r.weights
                        out[f"{key}/se"] = np.array(q.standard_errors)
                        out[f"{key}/figures"] = np.array([getattr(q, f) for f in FIGURES])
                        out[f"{key}/counts"] = np.array([getattr(q, c) for c in COUNTS])
    return out


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    scale = np.maximum(np.abs(a), np.abs(b))
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(scale > 0, np.abs(a - b) / scale, 0.0)
    both_nan = np.isnan(a) & np.isnan(b)
    rel = np.where(both_nan, 0.0, rel)
    return float(np.nanmax(rel)) if rel.size else 0.0


def compare(before: dict[str, np.ndarray], after: dict[str, np.ndarray]) -> int:
    if set(before) != set(after):
        missing = sorted(set(before) ^ set(after))
        print(f"different fits or failures: {len(missing)} keys, e.g. {missing[:5]}")
        return 1
    worst: dict[str, float] = {}
    changed_counts = 0
    fits = 0
    for key, old in before.items():
        what = key.rsplit("/", 1)[1]
        new = after[key]
        if what == "failed":
            changed_counts += int(str(old) != str(new))
            continue
        if what == "counts":
            fits += 1
            changed_counts += int(not np.array_equal(old, new))
            continue
        method = key.split("/")[4]
        label = f"{method} {what}"
        worst[label] = max(worst.get(label, 0.0), _relative(old, new))
    print(f"{fits} fits compared; iteration counts or failures changed in {changed_counts}")
    print("| method / figure | largest relative change |")
    print("|---|---:|")
    for label in sorted(worst):
        print(f"| {label} | {worst[label]:.2e} |")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("save", "compare"))
    parser.add_argument("path")
    parser.add_argument("--sizes", type=int, nargs="+", default=[20], choices=sorted(TRIALS))
    parser.add_argument(
        "--face-sets",
        type=int,
        default=TRIALS[20],
        help="N = 20 sets per case (more than the benchmark's 60 test more decisions)",
    )
    args = parser.parse_args(argv)
    results = run_all(args.sizes, args.face_sets)
    if args.action == "save":
        np.savez(args.path, **results)  # type: ignore[arg-type]
        print(f"{len(results)} arrays saved to {args.path}")
        return 0
    with np.load(args.path) as stored:
        before = {k: stored[k] for k in stored.files}
    return compare(before, results)


if __name__ == "__main__":
    sys.exit(main())
