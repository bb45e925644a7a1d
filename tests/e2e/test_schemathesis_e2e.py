"""Property-based API test: `schemathesis run --checks all`, as a new user would run it.

The CLI walks every operation of the served OpenAPI document through all of its
phases (coverage, fuzzing, stateful) and checks: no 5xx, status codes, content
types, headers, bodies and server-sent events as declared, auth as declared,
invalid input refused and valid input accepted. It runs against a daemon on a
simulated bench with its real runtime, once with no tokens configured (the
document then declares no security) and once with tokens (the requests carry
the admin token; schemathesis also sends none and a made-up one, which must get
401). The one adjustment is the repository's schemathesis.toml, which says why.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from icocal.api.tokens import generate_token, hash_token
from tests.e2e.harness import LiveDaemon, live_daemon
from tests.support.env import ISOLATED_VARIABLES

ROOT = Path(__file__).resolve().parents[2]
SCHEMATHESIS = Path(sys.executable).parent / "schemathesis"
ADMIN_TOKEN = generate_token()
# Fewer than the CLI's default 100 per operation, to keep the suite short on 2 cores;
# the coverage phase still sends every boundary and missing-part case.
MAX_EXAMPLES = 25
OPERATIONS = 15
RUN_TIMEOUT_S = 240.0


@pytest.fixture(scope="module", params=[False, True], ids=["no-tokens", "tokens"])
def daemon(request: pytest.FixtureRequest) -> Iterator[tuple[LiveDaemon, bool]]:
    tokens: bool = request.param
    auth = {"tokens": [{"name": "admin", "sha256": hash_token(ADMIN_TOKEN), "scopes": ["admin"]}]}
    with live_daemon(2, **({"auth": auth} if tokens else {})) as d:
        yield d, tokens


def _environment() -> dict[str, str]:
    return {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("ICOCAL_", "SCHEMATHESIS_")) and k not in ISOLATED_VARIABLES
    }


def test_schemathesis_run_checks_all_finds_nothing(
    daemon: tuple[LiveDaemon, bool], tmp_path: Path
) -> None:
    live, tokens = daemon
    command = [
        str(SCHEMATHESIS),
        "--no-color",
        "--config-file",
        str(ROOT / "schemathesis.toml"),
        "run",
        "--checks",
        "all",
        "--max-examples",
        str(MAX_EXAMPLES),
        *(["-H", f"Authorization: Bearer {ADMIN_TOKEN}"] if tokens else []),
        f"{live.url}/v1/openapi.json",
    ]
    # cwd: the CLI keeps its cache and reports in the working directory.
    run = subprocess.run(
        command,
        cwd=tmp_path,
        env=_environment(),
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        check=False,
    )
    output = run.stdout + run.stderr
    assert run.returncode == 0, output[-12000:]
    tested = re.search(r"Tested: (\d+)", output)
    assert tested is not None and int(tested.group(1)) >= OPERATIONS, output[-4000:]
    assert re.search(r"\d+ generated, \d+ passed", output), output[-4000:]
