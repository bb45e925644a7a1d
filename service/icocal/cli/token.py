"""`icocal token new`: make an API token, print it once with the config snippet holding its hash."""

from __future__ import annotations

import argparse
import re
from typing import Any

from icocal.api.tokens import ALL_SCOPES, generate_token, hash_token, toml_snippet
from icocal.cli import CliError

_NAME = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("token", help="create API tokens")
    actions = parser.add_subparsers(dest="token_command", metavar="ACTION", required=True)
    new = actions.add_parser(
        "new",
        help="create a token; prints it once and the TOML that configures its hash",
        description="The token is shown only here; the server stores just its SHA-256.",
    )
    new.add_argument("--name", required=True, help="label for logs, e.g. line-3 or operator-anna")
    new.add_argument(
        "--scope",
        dest="scopes",
        action="append",
        choices=ALL_SCOPES,
        required=True,
        help="repeat for several: operator (sessions), reader (units, exports, devices), admin",
    )
    new.set_defaults(run=run_new)


def run_new(args: argparse.Namespace) -> int:
    if not _NAME.match(args.name):
        raise CliError(f"--name {args.name!r}: use 1-64 characters of A-Z a-z 0-9 . _ -")
    scopes = list(dict.fromkeys(args.scopes))  # keep order, drop repeats
    token = generate_token()
    print(f"Token for {args.name!r} (shown once; give it to the client now):")
    print()
    print(f"    {token}")
    print()
    print("Add this to the config file, or to the systemd credential icocal-tokens:")
    print()
    print(toml_snippet(args.name, hash_token(token), scopes), end="")
    return 0
