"""``icocal fit``: fit one sensor's calibration from a CSV and print one JSON object.

Contract (issue 2): the CSV has a header row with columns x, y, z (raw samples in
m/s^2 or uT; other columns are ignored). stdout gets
{"sensor", "model", "method", "reference", "scale" (K, 3x3), "bias" (b, so that
calibrated = K (raw + b)), "quality"}. Bad input: exit 2, one line on stderr.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from icocal.calibration import CalibrationError, fit
from icocal.cli import CliError
from icocal.units import STANDARD_GRAVITY

AXES = ("x", "y", "z")

FloatArray = np.ndarray[Any, np.dtype[np.float64]]


def read_xyz_csv(path: Path) -> FloatArray:
    """The x, y, z columns of a CSV file as an (N, 3) array; CliError names any problem.

    The file is read once. Plain files (no quotes, no NUL) go to numpy's C parser;
    anything it refuses, or a value that is not finite, sends the text through
    the csv module row by row, which either names the offending line or (for
    cells numpy does not take but Python's float does, such as ``1_000``)
    returns the same numbers. So the fast path changes speed, never the answer
    or the message.
    """
    text = _read_text(path)
    xyz = _parse_plain(path, text)
    return xyz if xyz is not None else _parse_rows(path, text)


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CliError(f"input file not found: {path}") from None
    except OSError as exc:
        raise CliError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise CliError(f"{path} is not a readable CSV file: {exc}") from None


def _columns(path: Path, header: list[str] | None) -> list[int]:
    """Indices of x, y, z in the header row (case and surrounding blanks ignored)."""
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
        raise CliError(f"{path}: header names column(s) {','.join(repeated)} more than once")
    return [names.index(axis) for axis in AXES]


def _parse_plain(path: Path, text: str) -> FloatArray | None:
    """The data by np.loadtxt, or None where only the row-by-row reader can judge.

    Quotes are left to the csv module because a quoted comma in an unused column
    would shift numpy's columns without an error; without quotes a csv record is
    one line split at commas, which is what np.loadtxt reads.
    """
    if not text or '"' in text or "\0" in text:
        return None
    header_line, _, body = text.partition("\n")
    header_line = header_line.removesuffix("\r")
    if "\r" in header_line:  # a lone CR ends a csv record: not one line per record
        return None
    columns = _columns(path, header_line.split(","))
    if not body or body.isspace():
        return np.empty((0, 3))  # np.loadtxt would warn about the empty input
    try:
        xyz: FloatArray = np.loadtxt(
            io.StringIO(body),
            delimiter=",",
            comments=None,  # the row-by-row reader has no comments either: '#' is a bad cell
            usecols=columns,
            dtype=np.float64,
            ndmin=2,
        )
    except ValueError:  # a bad or missing cell, a blank-only line: find it row by row
        return None
    return xyz if np.isfinite(xyz).all() else None


def _parse_rows(path: Path, text: str) -> FloatArray:
    """The row-by-row reader: blank rows skipped, the first bad cell named by line."""
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        columns = _columns(path, next(reader, None))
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
                    raise CliError(f"{path}: line {line_no}, column {axis}: {cell!r} is not finite")
                values.append(value)
            rows.append(values)
    except csv.Error as exc:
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
