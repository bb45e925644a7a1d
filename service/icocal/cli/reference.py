"""`icocal reference`: the local gravity and Earth field the daemon would fit to."""

from __future__ import annotations

import argparse
import datetime as dt
import json
from typing import Any

from icocal.cli import CliError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "reference",
        help="print the gravity and Earth field a bench at this place uses",
        description=(
            "WGS84 normal gravity and the World Magnetic Model's main field at a latitude, "
            "longitude and height, for a date (today by default): the references the "
            "daemon fits to when [calibration] gives this place."
        ),
    )
    parser.add_argument("--lat", type=float, required=True, help="latitude, degrees north")
    parser.add_argument("--lon", type=float, required=True, help="longitude, degrees east")
    parser.add_argument("--alt", type=float, default=0.0, help="height, metres (default 0)")
    parser.add_argument("--date", help="YYYY-MM-DD (default: today, UTC)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from icocal.calibration.errors import CalibrationError  # noqa: PLC0415
    from icocal.calibration.reference import earth_field, normal_gravity  # noqa: PLC0415

    try:
        day = dt.date.fromisoformat(args.date) if args.date else dt.datetime.now(dt.UTC).date()
    except ValueError:
        raise CliError(f"--date must be YYYY-MM-DD, got {args.date!r}") from None
    try:
        gravity = normal_gravity(args.lat, args.alt)
        field = earth_field(args.lat, args.lon, args.alt, day)
    except CalibrationError as exc:
        raise CliError(str(exc)) from exc
    out = {
        "latitude_deg": args.lat,
        "longitude_deg": args.lon,
        "height_m": args.alt,
        "date": day.isoformat(),
        "gravity_ms2": round(gravity, 6),
        "field_ut": round(field.total_ut, 3),
        "field_north_ut": round(field.north_ut, 3),
        "field_east_ut": round(field.east_ut, 3),
        "field_down_ut": round(field.down_ut, 3),
        "model": field.model,
        "warning": field.outside_validity,
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"gravity   {out['gravity_ms2']:.6f} m/s^2 (WGS84 normal gravity)")
    print(
        f"field     {out['field_ut']:.3f} uT (north {out['field_north_ut']:.3f}, "
        f"east {out['field_east_ut']:.3f}, down {out['field_down_ut']:.3f}; {field.model} "
        f"for {day.isoformat()})"
    )
    if field.outside_validity:
        print(f"warning   {field.outside_validity}")
    return 0
