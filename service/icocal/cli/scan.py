"""`icocal scan`: list the MPU-9255s on the given I2C buses or on a simulated bench."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

from icocal.cli import CliError

if TYPE_CHECKING:
    from icocal.hardware.bus import I2CBus, Timebase
    from icocal.hardware.discovery import DeviceInfo


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "scan",
        help="list the IMUs found on I2C buses (or on a simulated bench)",
        description="Probe 0x68/0x69 on each bus, and behind the TCA9548A/PCA9548A muxes "
        "named with --mux (none by default, as the daemon's hardware.mux_addresses: other "
        "parts, a BMP280 at 0x76/0x77 say, would take a mux probe as a register write).",
    )
    parser.add_argument(
        "--mux",
        type=_address,
        action="append",
        default=[],
        metavar="ADDR",
        help="probe a multiplexer at this 7-bit address, e.g. 0x70 (repeatable)",
    )
    parser.add_argument(
        "--bus", type=int, action="append", metavar="N", help="scan /dev/i2c-N (repeatable)"
    )
    parser.add_argument(
        "--simulate", type=int, metavar="N", help="scan a simulated bench with N devices instead"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the simulated bench")
    parser.add_argument("--json", action="store_true", help="print a JSON list")
    parser.set_defaults(run=run)


def _address(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an address: {text!r} (e.g. 0x70)") from None
    # 0x08-0x77: the addresses the I2C specification does not reserve (NXP UM10204 rev 7,
    # 3.1.12), as hardware.mux_addresses takes them.
    if not 0x08 <= value <= 0x77:
        raise argparse.ArgumentTypeError(f"mux address {text} is outside 0x08-0x77")
    return value


def _buses(args: argparse.Namespace) -> tuple[dict[str, I2CBus], Timebase | None]:
    # The driver and the simulated bench are imported here, not at module level, so that
    # `icocal --help` (which registers every command) loads neither, and a scan of real
    # buses never loads the simulator.
    if args.simulate is not None:
        from icocal.hardware.sim import SimBench, SteppedClock  # noqa: PLC0415

        if args.bus:
            raise CliError("use either --bus or --simulate, not both")
        if not 1 <= args.simulate <= 64:
            raise CliError(f"--simulate takes 1..64 devices, got {args.simulate}")
        bench = SimBench.create(args.simulate, seed=args.seed, clock=SteppedClock())
        return bench.buses, bench.clock
    if not args.bus:
        raise CliError("name at least one bus with --bus N, or use --simulate N")
    from icocal.hardware.bus import open_bus  # noqa: PLC0415

    buses: dict[str, I2CBus] = {}
    for number in args.bus:
        try:
            buses[f"i2c-{number}"] = open_bus(number)
        except (OSError, ValueError) as exc:
            raise CliError(str(exc)) from exc
    return buses, None


def _table(rows: list[DeviceInfo]) -> str:
    head = ("ID", "CHIP", "WHO_AM_I", "FINGERPRINT", "STATUS")
    body = [
        (
            r.id,
            r.chip or "?",
            f"0x{r.who_am_i:02x}" if r.who_am_i is not None else "-",
            r.fingerprint or "-",
            r.status + (f" ({r.detail})" if r.detail and r.status != "ok" else ""),
        )
        for r in rows
    ]
    widths = [max(len(row[i]) for row in [head, *body]) for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(row[:4], widths, strict=True)) + "  " + row[4]
             for row in [head, *body]]  # fmt: skip
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from icocal.hardware.discovery import scan  # noqa: PLC0415

    buses, timebase = _buses(args)
    rows = scan(buses, timebase=timebase, mux_addresses=args.mux)
    if args.json:
        keys = ("id", "chip", "who_am_i", "fingerprint", "status", "detail")
        print(json.dumps([{k: r.as_json()[k] for k in keys} for r in rows], indent=2))
    elif rows:
        print(_table(rows))
    else:
        print("no devices found")
    return 0
