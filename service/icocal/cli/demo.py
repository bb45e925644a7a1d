"""``icocal demo`` (interim): fit simulated sensors and print the result table.

Simulates the paper's Section IV magnetometer and an accelerometer on the 20
faces of the icosahedron with three disturbed faces, fits each with ``lm``,
``paper`` and ``robust``, and prints truth beside the estimates.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from icocal.calibration import SensorModel, fit
from icocal.calibration import synthetic as syn
from icocal.calibration.reference import STANDARD_GRAVITY
from icocal.geometry import Icosahedron


def _rows(
    name: str, raw: np.ndarray[Any, Any], truth: SensorModel, sensor: str, ref: float
) -> list[str]:
    lines = [f"{name}: {raw.shape[0]} samples, reference {ref:g}"]
    lines.append(
        f"  {'method':<9}{'s_x':>8}{'s_y':>8}{'s_z':>8}{'b_x':>9}{'b_y':>9}{'b_z':>9}"
        f"{'|m| err %':>11}{'outliers':>10}"
    )
    lines.append(
        f"  {'truth':<9}"
        + "".join(f"{v:8.4f}" for v in np.diag(truth.K))
        + "".join(f"{v:9.4f}" for v in truth.b)
    )
    for method in ("lm", "paper", "robust"):
        result = fit(raw, sensor=sensor, reference=ref, method=method)  # type: ignore[arg-type]
        err = 100.0 * syn.magnitude_error_vs_truth(result.model, truth, ref)
        lines.append(
            f"  {method:<9}"
            + "".join(f"{v:8.4f}" for v in np.diag(result.model.K))
            + "".join(f"{v:9.4f}" for v in result.model.b)
            + f"{err:11.3f}{result.quality.outlier_fraction:10.2f}"
        )
    return lines


def run(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    mag = syn.paper_section4(rng)
    lines = _rows(
        "magnetometer, paper Section IV scenario", mag.raw, mag.truth, "mag", mag.reference
    )
    truth = SensorModel(np.diag([1.02, 0.98, 1.01]), np.array([0.25, -0.15, 0.4]))
    faces = Icosahedron().normals
    # Face means of 10 s at 400 Hz: 0.03 m/s^2 noise averages to ~5e-4 (paper Sec. V).
    raw = syn.simulate(truth, STANDARD_GRAVITY, faces, 5e-4, rng)
    raw[[3, 11, 17]] += syn.random_directions(3, rng) * 0.6  # knocked while collecting
    lines += [
        "",
        *_rows("accelerometer, 20 face means, 3 disturbed", raw, truth, "accel", STANDARD_GRAVITY),
    ]
    print("\n".join(lines))
    return 0


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("demo", help="fit simulated sensors and print the table")
    parser.add_argument("--seed", type=int, default=1, help="simulation seed (default 1)")
    parser.set_defaults(run=run)
