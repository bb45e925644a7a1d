"""``icocal fit``: fit one sensor's calibration from a CSV and print one JSON object.

Contract (issue 2): the CSV has a header row with columns x, y, z (raw samples in
m/s^2 or uT; other columns are ignored). stdout gets
{"sensor", "model", "method", "reference", "scale" (K, 3x3), "bias" (b, so that
calibrated = K (raw + b)), "quality"}. Bad input: exit 2, one line on stderr.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from icocal.calibration import CalibrationError, fit
from icocal.cli import CliError
from icocal.units import STANDARD_GRAVITY

AXES = ("x", "y", "z")


def read_xyz_csv(path: Path) -> np.ndarray[Any, np.dtype[np.float64]]:
    """The x, y, z columns of a CSV file as an (N, 3) array; CliError names any problem."""
    try:
        handle = path.open(newline="", encoding="utf-8-sig")
    except FileNotFoundError:
        raise CliError(f"input file not found: {path}") from None
    except OSError as exc:
        raise CliError(f"cannot read {path}: {exc.strerror or exc}") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = next(reader, None)
            if header is None:
                raise CliError(f"{path} is empty; expected a header row with x,y,z")
            names = [name.strip().lower() for name in header]
            missing = [axis for axis in AXES if axis not in names]
            if missing:
                raise CliError(
                    f"{path}: header has no column(s) {','.join(missing)} "
                    f"(found: {','.join(header) or 'nothing'})"
                )
            repeated = [axis for axis in AXES if names.count(axis) > 1]
            if repeated:
                raise CliError(
                    f"{path}: header names column(s) {','.join(repeated)} more than once"
                )
            columns = [names.index(axis) for axis in AXES]
            rows: list[list[float]] = []
            for line_no, row in enumerate(reader, start=2):
                if not row or all(not cell.strip() for cell in row):
                    continue
                values: list[float] = []
                for axis, col in zip(AXES, columns, strict=True):
                    cell = row[col].strip() if col < len(row) else ""
                    try:
                        value = float(cell)
                    except ValueError:
                        raise CliError(
                            f"{path}: line {line_no}, column {axis}: {cell!r} is not a number"
                        ) from None
                    if not math.isfinite(value):
                        raise CliError(
                            f"{path}: line {line_no}, column {axis}: {cell!r} is not finite"
                        )
                    values.append(value)
                rows.append(values)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise CliError(f"{path} is not a readable CSV file: {exc}") from None
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def run(args: argparse.Namespace) -> int:
    raw = read_xyz_csv(Path(args.input))
    if args.reference is None:
        if args.sensor == "mag":
            raise CliError("--reference is required for --sensor mag (local field magnitude in uT)")
        reference = STANDARD_GRAVITY
    else:
        reference = args.reference
        if not (math.isfinite(reference) and reference > 0):
            raise CliError(f"--reference must be a positive number, got {reference}")
    if not (math.isfinite(args.kappa) and args.kappa > 0):
        raise CliError(f"--kappa must be a positive number, got {args.kappa}")
    try:
        result = fit(
            raw,
            sensor=args.sensor,
            reference=reference,
            model=args.model,
            method=args.method,
            kappa=args.kappa,
        )
    except CalibrationError as exc:
        raise CliError(f"{exc.code}: {exc}") from None
    output = {
        "sensor": args.sensor,
        "model": args.model,
        "method": args.method,
        "reference": reference,
        "scale": result.model.K.tolist(),
        "bias": result.model.b.tolist(),
        "quality": result.quality.to_dict(),
    }
    print(json.dumps(output, allow_nan=False))
    return 0


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "fit",
        help="fit an accelerometer or magnetometer calibration from a CSV of raw x,y,z samples",
        description="Fit calibrated = K (raw + b) with |calibrated| = reference; prints JSON.",
    )
    parser.add_argument("--sensor", choices=("accel", "mag"), required=True)
    parser.add_argument("input", metavar="INPUT.csv", help="CSV with a header row containing x,y,z")
    parser.add_argument(
        "--reference",
        type=float,
        default=None,
        help=f"field magnitude: m/s^2 for accel (default {STANDARD_GRAVITY}), uT for mag (needed)",
    )
    parser.add_argument("--model", choices=("diagonal", "full"), default="diagonal")
    parser.add_argument("--method", choices=("robust", "paper", "lm"), default="robust")
    parser.add_argument("--kappa", type=float, default=2.0, help="weight kernel width (default 2)")
    parser.set_defaults(run=run)
