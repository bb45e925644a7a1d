"""`icocal serve`: run the daemon (one uvicorn worker, lifespan on)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from icocal.cli import CliError

SWITCH_INTERVAL_S = 0.001


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="run the calibration daemon and its REST API",
        description="Settings come from --config, ICOCAL_* variables and the flags below.",
    )
    parser.add_argument("--config", metavar="FILE", help="TOML settings file (see docs/api.md)")
    parser.add_argument(
        "--simulate", metavar="N", type=int, help="run on a simulated bench of N devices"
    )
    parser.add_argument(
        "--speed", metavar="X", type=float, help="simulated time runs X times faster"
    )
    parser.add_argument(
        "--realtime",
        action="store_const",
        const=True,
        help="simulated chips on the wall clock, unpaced, transfers at 400 kHz bus time",
    )
    parser.add_argument("--host", metavar="H", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", metavar="P", type=int, help="TCP port (default 8155)")
    parser.add_argument(
        "--log-level",
        default="info",
        choices=("critical", "error", "warning", "info", "debug"),
        help="server log level",
    )
    parser.set_defaults(run=run)


def cli_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """Only the flags that were given, as nested settings (so they merge with the file)."""
    overrides: dict[str, dict[str, Any]] = {}
    for section, key, value in (
        ("server", "host", args.host),
        ("server", "port", args.port),
        ("simulation", "devices", args.simulate),
        ("simulation", "speed", args.speed),
        ("simulation", "realtime", args.realtime),
    ):
        if value is not None:
            overrides.setdefault(section, {})[key] = value
    return overrides


def run(args: argparse.Namespace) -> int:
    # Imported here so that other sub-commands do not pay for FastAPI and uvicorn.
    import uvicorn  # noqa: PLC0415

    from icocal.api.app import create_app  # noqa: PLC0415
    from icocal.api.auth import BindRefusedError, check_bind_allowed  # noqa: PLC0415
    from icocal.daemon.runtime import daemon_runtime  # noqa: PLC0415
    from icocal.settings import SettingsError, load_settings  # noqa: PLC0415

    try:
        settings = load_settings(args.config, **cli_overrides(args))
    except SettingsError as exc:
        raise CliError(str(exc)) from None
    try:
        check_bind_allowed(settings.server.host, settings)
    except BindRefusedError as exc:
        raise CliError(str(exc)) from None
    app = create_app(settings, runtime_factory=daemon_runtime)
    config = uvicorn.Config(
        app,
        host=settings.server.host,
        port=settings.server.port,
        workers=1,  # the buses and their owners live in this one process
        lifespan="on",  # the lifespan acquires the store, workers and hardware
        log_level=args.log_level,
        ws="none",
        timeout_graceful_shutdown=10,
    )
    server = uvicorn.Server(config)
    # The bus threads and the event loop share one interpreter lock. At the default
    # 5 ms switch interval a request can wait several intervals behind busy bus
    # threads; 1 ms bounds that wait at a cost of more, cheaper, switches.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    server.run()
    # After a graceful stop on SIGTERM/SIGINT, uvicorn re-raises the signal, so the
    # process ends by it (systemd and Docker count that as a clean stop) and this line
    # is reached only when the server stopped otherwise: a failed start-up leaves
    # `started` False.
    return 0 if server.started else 1
