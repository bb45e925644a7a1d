"""``icocal compile``: build the fit engine's machine code into its disk cache.

The compiled fit engine (icocal.calibration.compiled) takes about 40 s to
compile on a small machine; the first fit after an install or upgrade would
otherwise pay it. Run this once after installing (deploy/install.sh, the
container build and scripts/bootstrap.sh do); when the cache is already there
it only loads it.
"""

from __future__ import annotations

import argparse
from typing import Any

from icocal.cli import CliError


def run(args: argparse.Namespace) -> int:
    try:
        from icocal.calibration import compiled  # noqa: PLC0415  # loads numba
        from icocal.calibration.compiled.jit import CACHE_DIR  # noqa: PLC0415

        seconds = compiled.warm()
    except OSError as exc:  # no writable cache directory, typically
        raise CliError(f"cannot compile the fit engine: {exc}") from None
    if not args.quiet:
        print(f"fit engine ready in {seconds:.1f} s (cache: {CACHE_DIR})")
    return 0


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "compile",
        help="compile the fit engine into its disk cache (once after install)",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    parser.add_argument("--quiet", action="store_true", help="print nothing on success")
    parser.set_defaults(run=run)
