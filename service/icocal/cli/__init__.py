"""The `icocal` console command.

Each sub-command lives in its own module under `icocal.cli` and exposes
``register(subparsers)``, which adds an argparse parser whose ``run`` default
is a callable taking the parsed namespace and returning an exit code.

Only the module of the command being run is imported (``icocal fit ...`` never
loads `icocal.cli.token`, which needs the settings and so pydantic): a command
pays for its own imports and no other's. ``icocal --help``, ``--version`` and
unknown commands build the whole parser.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from typing import Any

from icocal.errors import IcocalError

# Sub-command name -> module, in the order `icocal --help` lists them.
COMMAND_MODULES: dict[str, str] = {
    "fit": "icocal.cli.fit",
    "reference": "icocal.cli.reference",
    "refit": "icocal.cli.refit",
    "scan": "icocal.cli.scan",
    "serve": "icocal.cli.serve",
    "token": "icocal.cli.token",
}


class CliError(IcocalError):
    """A user-facing failure: printed as one line on stderr, exit code 2 by default."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class _VersionAction(argparse.Action):
    """``--version``, reading the installed version only when asked.

    `icocal.__version__` comes from importlib.metadata, whose import is a
    measurable share of a 20-row ``icocal fit``; argparse's own version action
    would need the string while the parser is built.
    """

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS) -> None:
        super().__init__(
            option_strings,
            dest,
            nargs=0,
            default=argparse.SUPPRESS,
            help="show the version and exit",
        )

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        from icocal import __version__  # noqa: PLC0415

        print(f"icocal {__version__}")
        parser.exit()


def build_parser(commands: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser with the given sub-commands (default: all of them)."""
    parser = argparse.ArgumentParser(
        prog="icocal", description="Multi-IMU calibration on an icosahedron fixture."
    )
    parser.add_argument("--version", action=_VersionAction)
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMAND_MODULES if commands is None else commands:
        name = COMMAND_MODULES[command]
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # that command is not part of this build yet
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    # A known command comes first (the top level has no options but -h and
    # --version), so the parser needs that command's module alone.
    chosen = args_in[:1] if args_in and args_in[0] in COMMAND_MODULES else None
    parser = build_parser(chosen)
    args = parser.parse_args(args_in)
    run: Callable[[argparse.Namespace], int] | None = getattr(args, "run", None)
    if run is None:
        parser.print_help()
        return 2
    try:
        return run(args)
    except CliError as exc:
        print(f"icocal {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
