"""The `icocal` console command.

Each sub-command lives in its own module under `icocal.cli` and exposes
``register(subparsers)``, which adds an argparse parser whose ``run`` default
is a callable taking the parsed namespace and returning an exit code. Modules
are imported lazily so that `icocal fit` does not pay for FastAPI imports.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

from icocal import __version__
from icocal.errors import IcocalError

# Sub-command modules, in the order `icocal --help` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "icocal.cli.fit",
    "icocal.cli.scan",
    "icocal.cli.serve",
    "icocal.cli.token",
)


class CliError(IcocalError):
    """A user-facing failure: printed as one line on stderr, exit code 2 by default."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="icocal", description="Multi-IMU calibration on an icosahedron fixture."
    )
    parser.add_argument("--version", action="version", version=f"icocal {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # that command is not part of this build yet
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
