"""The operator and production-line sub-commands of icocal-ctl."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rich.console import Console

from icocal_client._client import Client
from icocal_client._models import ALL_SENSORS, EXPORT_FORMATS, Sensor, Session
from icocal_client.cli._exit import CtlError, ExitCode
from icocal_client.cli._render import (
    bindings_table,
    devices_table,
    history_table,
    parameters_view,
    print_json,
    results_view,
)
from icocal_client.cli._watch import watch_json, watch_live


def _client(args: argparse.Namespace) -> Client:
    try:
        return Client(args.url, token=args.token, timeout_s=args.timeout)
    except ValueError as exc:
        raise CtlError(str(exc)) from None


def session_exit(session: Session) -> ExitCode:
    if session.passed:
        return ExitCode.OK
    if not session.terminal:
        return ExitCode.CONFLICT
    return ExitCode.FAILED


def _device_pairs(values: list[str]) -> dict[str, str]:
    pairs: dict[str, str] = {}
    for value in values:
        device, sep, serial = value.partition("=")
        if not sep or not device or not serial:
            raise CtlError(f"--device wants ID=SERIAL (e.g. i2c-1/0x68=SN-0001), got {value!r}")
        if device in pairs:
            raise CtlError(f"device {device} is listed twice")
        pairs[device] = serial
    return pairs


def _sensors(value: str | None) -> list[Sensor] | None:
    if value is None:
        return None
    out: list[Sensor] = []
    for name in (v.strip() for v in value.split(",")):
        if name not in ALL_SENSORS:
            raise CtlError(f"unknown sensor {name!r}; use a comma list of {', '.join(ALL_SENSORS)}")
        out.append(name)
    return out


def cmd_devices(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        devices = client.devices()
    if args.json:
        print_json(out, devices)
    else:
        out.print(devices_table(devices))
    return ExitCode.OK


def cmd_sessions(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        page = client.session_page(
            limit=args.limit, serial=args.serial, states=args.state or (), cursor=args.cursor
        )
    if args.json:
        print_json(out, page.sessions)  # a list, as before paging; the cursor goes to stderr
    else:
        for s in page.sessions:
            when = f"{s.created_at:%Y-%m-%d %H:%M:%S}"
            units = ",".join(s.serials)
            out.print(f"{s.id}  {s.state:<11} {when}  {units}  {s.reason or ''}")
        if page.next_cursor is not None:
            Console(stderr=True).print(f"more: --cursor {page.next_cursor}", markup=False)
    return ExitCode.OK


def cmd_info(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        info = client.info()
        health = client.health()
    if args.json:
        print_json(out, {"info": info.model_dump(mode="json"), "health": health.model_dump()})
    else:
        sim = info.simulation
        bench = f"simulated, {sim.devices} devices, speed {sim.speed:g}" if sim.enabled else "real"
        out.print(f"icocal {info.server_version} (API {info.api_version}) at {client.url}")
        out.print(f"bench {info.bench_id}: {bench}; auth {'on' if info.auth_enabled else 'off'}")
        out.print(f"health {health.status}, up {health.uptime_s:.0f} s")
    return ExitCode.OK


def cmd_start(args: argparse.Namespace, out: Console) -> int:
    pairs = _device_pairs(args.device)
    with _client(args) as client:
        session = client.create_session(
            pairs,
            sensors=_sensors(args.sensors),
            mode=args.mode,
            hold_s=args.hold,
            faces_required=args.faces,
            mag_coverage_required=args.mag_coverage,
            timeout_s=args.session_timeout,
        )
        if not args.watch:
            if args.json:
                print_json(out, session)
            else:
                out.file.write(session.id + "\n")  # bare id: SID=$(icocal-ctl start ...)
            return ExitCode.OK
        return _watch(client, session, args, out)


def _watch(client: Client, session: Session, args: argparse.Namespace, out: Console) -> int:
    if args.json:
        final = watch_json(client, session, out)
    else:
        err = Console(stderr=True)
        if session.mode == "triggered":
            err.print(
                f"Triggered mode: declare each face with `icocal-ctl capture {session.id} FACE`."
            )
        final = watch_live(
            client, session, out, bell=not args.no_bell, mag_coverage_required=args.mag_coverage
        )
        out.print(parameters_view(final))
        out.print(results_view(final))
    return session_exit(final)


def cmd_watch(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        session = client.session(args.session)
        return _watch(client, session, args, out)


def cmd_capture(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        answer = client.capture(args.session, args.face, args.device or None)
    if args.json:
        print_json(out, answer)
    else:
        for dev, a in answer.devices.items():
            why = f" ({a.reason})" if a.reason else ""
            out.print(f"{dev}: face {answer.face} {a.status}{why}")
    refused = any(a.status == "refused" for a in answer.devices.values())
    return ExitCode.FAILED if refused else ExitCode.OK


def cmd_cancel(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        session = client.cancel_session(args.session)
    if args.json:
        print_json(out, session)
    else:
        out.print(f"session {session.id}: {session.state}")
    return ExitCode.OK


def cmd_results(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        session = client.session(args.session)
    if args.json:
        print_json(out, session)
    else:
        out.print(parameters_view(session))
        out.print(results_view(session))
    return session_exit(session)


def cmd_fetch(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        # A failed latest calibration is a ConflictError (latest-calibration-failed):
        # main() prints why and exits 4, and nothing is written.
        text = client.export_calibration(
            args.serial, args.format, session=args.session, mix=args.mix
        )
    if args.output is None or args.output == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return ExitCode.OK
    path = Path(args.output)
    try:
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)  # a line script never sees a half-written file
    except OSError as exc:
        raise CtlError(f"cannot write {path}: {exc.strerror or exc}") from None
    Console(stderr=True).print(f"wrote {args.format} calibration of {args.serial} to {path}")
    return ExitCode.OK


def cmd_history(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        history = client.calibration_history(args.serial)
    if args.json:
        print_json(out, history)
    else:
        out.print(history_table(args.serial, history))
    return ExitCode.OK


def cmd_bindings(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        bindings = client.bindings(args.serial)
    if args.json:
        print_json(out, bindings)
    else:
        out.print(bindings_table(args.serial, bindings))
    return ExitCode.OK


def cmd_retire(args: argparse.Namespace, out: Console) -> int:
    with _client(args) as client:
        retired = client.retire_calibration(args.serial, args.calibration_id, args.reason)
    if args.json:
        print_json(out, retired)
    else:
        out.print(f"calibration {retired.calibration_id} of {retired.serial} retired")
    return ExitCode.OK


def positive(value: str) -> float:
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {value!r}") from None
    if number <= 0:
        raise argparse.ArgumentTypeError(f"must be above 0, got {value}")
    return number


def register(sub: Any, common: argparse.ArgumentParser) -> None:
    def add(name: str, run: Any, help_: str, json_flag: bool = True) -> argparse.ArgumentParser:
        p: argparse.ArgumentParser = sub.add_parser(name, help=help_, parents=[common])
        if json_flag:
            p.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
        p.set_defaults(run=run)
        return p

    add("info", cmd_info, "daemon version, bench and health")
    add("devices", cmd_devices, "list the devices on the bench")
    p = add("sessions", cmd_sessions, "list stored sessions, newest first, a page at a time")
    p.add_argument("--serial", help="only sessions that calibrate this unit")
    p.add_argument("--state", action="append", help="only sessions in this state (repeat)")
    p.add_argument("--limit", type=int, default=50, help="sessions per page (1-500)")
    p.add_argument("--cursor", help="continue where the previous page ended")

    p = add("start", cmd_start, "start a calibration session")
    p.add_argument(
        "--device",
        action="append",
        required=True,
        metavar="ID=SERIAL",
        help="a device and the serial of the unit on it; repeat for each device",
    )
    p.add_argument("--sensors", metavar="LIST", help="comma list of accel,gyro,mag (default all)")
    p.add_argument("--mode", choices=("auto", "triggered"), help="default auto")
    p.add_argument("--hold", type=positive, metavar="S", help="hold time per face in seconds")
    p.add_argument("--faces", type=int, metavar="N", help="faces to capture (default 20)")
    p.add_argument("--mag-coverage", type=float, metavar="F", help="coverage needed, 0-1")
    p.add_argument("--session-timeout", type=positive, metavar="S", help="give up after S s")
    p.add_argument("--watch", action="store_true", help="follow the session live")
    p.add_argument("--no-bell", action="store_true", help="no terminal bell on a capture")

    p = add("watch", cmd_watch, "follow a session live, then show its results")
    p.add_argument("session")
    p.add_argument("--no-bell", action="store_true", help="no terminal bell on a capture")
    p.set_defaults(mag_coverage=None)

    p = add("capture", cmd_capture, "declare the face now down (triggered mode)")
    p.add_argument("session")
    p.add_argument("face", type=int, choices=range(1, 21), metavar="FACE")
    p.add_argument("--device", action="append", metavar="ID", help="only these devices")

    p = add("cancel", cmd_cancel, "cancel a running session")
    p.add_argument("session")

    p = add("results", cmd_results, "a session's verdicts (exit 4 if any unit failed)")
    p.add_argument("session")

    p = add(
        "fetch",
        cmd_fetch,
        "a unit's current calibration (exit 4 if its latest session failed)",
        json_flag=False,
    )
    p.add_argument("serial")
    p.add_argument("--format", choices=EXPORT_FORMATS, default="json")
    p.add_argument("--output", "-o", metavar="FILE", help="write to FILE instead of stdout")
    choice = p.add_mutually_exclusive_group()
    choice.add_argument("--session", metavar="ID", help="this session's calibration instead")
    choice.add_argument(
        "--mix", action="store_true", help="newest accepted of each sensor, across sessions"
    )

    p = add("history", cmd_history, "every calibration of a unit, oldest first")
    p.add_argument("serial")

    p = add("bindings", cmd_bindings, "the chips a unit's serial was bound to, oldest first")
    p.add_argument("serial")

    p = add("retire", cmd_retire, "withdraw a calibration (admin token)")
    p.add_argument("serial")
    p.add_argument("calibration_id", type=int, metavar="ID")
    p.add_argument("--reason", required=True, help="why it must not be used")
