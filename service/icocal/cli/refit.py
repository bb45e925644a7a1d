"""`icocal refit`: fit units' archived session inputs again with the code installed now.

Works on the registry itself (the settings' `[store] url`, or `--db`), not through a
running daemon: the same refit as `POST /v1/units/{serial}/refit` (daemon/refit.py),
fitted in this process. Exit 0 when every refit asked for was stored (or, with
--dry-run, computed), 1 when any was refused; --all passes over units whose current
session archived no inputs (sessions from before the archive) and says so.
"""

from __future__ import annotations

import argparse
from typing import Any

from icocal.cli import CliError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "refit",
        help="re-fit archived session inputs with the installed code",
        description="Fits again what sessions archived and stores new calibrations whose "
        "provenance names this version and the source session. Only a refit of a unit's "
        "current session is stored (it becomes current); older ones need --dry-run.",
    )
    parser.add_argument("--config", metavar="FILE", help="TOML settings file (see docs/api.md)")
    parser.add_argument("--db", metavar="URL", help="registry URL (default: the settings')")
    parser.add_argument("--session", metavar="ID", help="every unit this session calibrated")
    parser.add_argument("--serial", metavar="S", help="this unit (its current session)")
    parser.add_argument("--all", action="store_true", help="every unit's current session")
    parser.add_argument("--dry-run", action="store_true", help="fit and report, store nothing")
    parser.set_defaults(run=run)


def _targets(args: argparse.Namespace, registry: Any) -> list[tuple[str, str | None]]:
    """(serial, session id or None for the unit's current one) to refit."""
    if args.all:
        return [(serial, None) for serial in registry.unit_serials()]
    if args.session is not None and args.serial is not None:
        return [(args.serial, args.session)]
    if args.serial is not None:
        return [(args.serial, None)]
    from icocal.daemon.refit import serials_of_session  # noqa: PLC0415

    return [(serial, args.session) for serial in serials_of_session(registry, args.session)]


def run(args: argparse.Namespace) -> int:
    if args.all and (args.session is not None or args.serial is not None):
        raise CliError("--all refits every unit; it takes neither --session nor --serial")
    if not args.all and args.session is None and args.serial is None:
        raise CliError("say what to refit: --session ID, --serial S or --all")
    from icocal.daemon.errors import DaemonError, NoRawArchiveError  # noqa: PLC0415
    from icocal.daemon.refit import refit_unit  # noqa: PLC0415
    from icocal.settings import SettingsError, load_settings  # noqa: PLC0415
    from icocal.store import (  # noqa: PLC0415
        NoCalibrationError,
        NotFoundError,
        Registry,
        RegistryError,
    )

    try:
        url = args.db or load_settings(args.config).store.url
    except SettingsError as exc:
        raise CliError(str(exc)) from None
    try:
        registry = Registry.open(url)
    except RegistryError as exc:
        raise CliError(f"cannot open the registry {url}: {exc}") from None
    refused = 0
    with registry:
        try:
            targets = _targets(args, registry)
        except NotFoundError as exc:
            raise CliError(str(exc)) from None
        if not targets:
            raise CliError(f"session {args.session} stored no calibration to refit")
        print(f"{'serial':<20} {'session':<36} {'outcome':<10} sensors (largest change of K, b)")
        for serial, session_id in targets:
            try:
                done = refit_unit(registry, serial, session_id, dry_run=args.dry_run)
            except (NoRawArchiveError, NoCalibrationError) as exc:
                # --all passes over units with nothing to refit: no archive, or never
                # calibrated (a unit is made when a session names it, before any fit).
                if args.all:
                    print(f"{serial:<20} {'-':<36} {'skipped':<10} {exc}")
                    continue
                refused += 1
                code = getattr(exc, "code", type(exc).__name__)
                print(f"{serial:<20} {session_id or '-':<36} {'refused':<10} {code}: {exc}")
                continue
            except (DaemonError, RegistryError) as exc:
                refused += 1
                code = getattr(exc, "code", type(exc).__name__)
                print(f"{serial:<20} {session_id or '-':<36} {'refused':<10} {code}: {exc}")
                continue
            sensors = ", ".join(
                f"{r.sensor} {'accepted' if r.accepted else 'rejected'}"
                + (
                    f" ({done.largest_change[r.sensor]:.3g})"
                    if r.sensor in done.largest_change
                    else ""
                )
                + (f" #{r.calibration_id}" if r.calibration_id is not None else "")
                for r in done.results
            )
            outcome = "stored" if done.stored else "dry-run"
            print(f"{serial:<20} {done.session_id:<36} {outcome:<10} {sensors}")
    return 1 if refused else 0
