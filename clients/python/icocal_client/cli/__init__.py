"""`icocal-ctl`: the operator's and the production line's command line.

Exit codes (see ExitCode and docs/clients.md): 0 ok, 1 daemon error, 2 usage or
rejected input, 3 not found, 4 failed verdict / session / capture, 5 daemon
unreachable, 6 auth, 7 conflict (busy, wrong state, not finished), 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

from rich.console import Console

from icocal_client._exceptions import ApiError, IcocalError
from icocal_client._version import __version__
from icocal_client.cli import _commands, _demo
from icocal_client.cli._exit import CtlError, ExitCode, exit_code_for

PIPED_WIDTH = 160  # columns for tables written to a file or a pipe

__all__ = ["ExitCode", "build_parser", "main"]


def _common_options() -> argparse.ArgumentParser:
    # Accepted after the sub-command too (`icocal-ctl devices --url ...`); SUPPRESS keeps
    # the sub-parser from overwriting a value given before the sub-command.
    common = argparse.ArgumentParser(add_help=False)
    group = common.add_argument_group("daemon")
    group.add_argument(
        "--url",
        default=argparse.SUPPRESS,
        help="daemon base URL (default $ICOCAL_URL, then http://127.0.0.1:8155)",
    )
    group.add_argument(
        "--token", default=argparse.SUPPRESS, help="bearer token (default $ICOCAL_TOKEN)"
    )
    group.add_argument(
        "--timeout",
        type=float,
        default=argparse.SUPPRESS,
        help="seconds to wait for each answer (default 10)",
    )
    return common


def build_parser() -> argparse.ArgumentParser:
    common = _common_options()
    parser = argparse.ArgumentParser(
        prog="icocal-ctl",
        description="Operate an icocal calibration daemon: sessions, live guidance, exports.",
        parents=[common],
        epilog="exit codes: 0 ok, 1 daemon error, 2 usage/bad input, 3 not found, "
        "4 failed verdict or session, 5 daemon unreachable, 6 auth, 7 conflict",
    )
    parser.add_argument("--version", action="version", version=f"icocal-ctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _demo.register(sub, common)
    _commands.register(sub, common)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    for name, default in (("url", None), ("token", None), ("timeout", 10.0)):
        if not hasattr(args, name):
            setattr(args, name, default)
    run: Callable[[argparse.Namespace, Console], int] | None = getattr(args, "run", None)
    if run is None:
        parser.print_help()
        return ExitCode.USAGE
    # Piped into a file or a CI log, rich would assume 80 columns and cut the tables;
    # there is no terminal to fit, so give them room (COLUMNS still wins when set).
    piped = not sys.stdout.isatty() and "COLUMNS" not in os.environ
    out = Console(highlight=False, width=PIPED_WIDTH if piped else None)
    err = Console(stderr=True, highlight=False)
    prefix = f"icocal-ctl {args.command}"
    try:
        return int(run(args, out))
    except CtlError as exc:
        err.print(f"{prefix}: {exc}", markup=False)
        return exc.code
    except ApiError as exc:
        err.print(f"{prefix}: {exc.message} ({exc.status} {exc.code})", markup=False)
        return exit_code_for(exc)
    except IcocalError as exc:
        err.print(f"{prefix}: {exc}", markup=False)
        return exit_code_for(exc)
    except KeyboardInterrupt:
        err.print(f"{prefix}: interrupted")
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
