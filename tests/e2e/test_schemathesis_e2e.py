"""Property-based API test: schemathesis drives every operation of the OpenAPI document.

Checks: no 5xx, status codes, content types, headers and bodies as declared (the
schemathesis defaults of `call_and_validate`). The app runs on a simulated bench
with its real runtime. Operations are walked by hand with hypothesis, because the
schemathesis pytest plugin's `from_fixture` does not run under pytest 9.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings

from icocal.api.tokens import generate_token, hash_token
from tests.e2e.harness import LiveDaemon, live_daemon

MAX_EXAMPLES = 30
# With tokens configured, so that schemathesis's auth checks (a made-up token must
# get 401) apply too; every generated request carries the admin token otherwise.
ADMIN_TOKEN = generate_token()
# The one check left out, on one operation: POST /v1/sessions refuses two devices
# with the same serial (or device id) with a 422, as it must, but JSON Schema cannot
# say "unique by member" across array items, so schemathesis counts such a body as
# schema-valid and expects it accepted. Every other check runs everywhere.
NOT_APPLICABLE = {"POST /v1/sessions": [schemathesis.checks.positive_data_acceptance]}


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    admin = {"name": "admin", "sha256": hash_token(ADMIN_TOKEN), "scopes": ["admin"]}
    with live_daemon(2, auth={"tokens": [admin]}) as d:
        yield d


def _exercise(operation: Any, url: str) -> Callable[[], None]:
    """A hypothesis test of one operation (a factory, so each binds its own operation)."""
    excluded = NOT_APPLICABLE.get(operation.label)

    @given(case=operation.as_strategy())
    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        database=None,
    )
    def exercise(case: Any) -> None:
        case.call_and_validate(
            base_url=url,
            headers={"Authorization": f"Bearer {ADMIN_TOKEN}"},
            excluded_checks=excluded,
        )

    return exercise


def test_every_operation_keeps_to_its_schema(daemon: LiveDaemon) -> None:
    schema = schemathesis.openapi.from_url(f"{daemon.url}/v1/openapi.json")
    failures: dict[str, str] = {}
    operations = 0
    for result in schema.get_all_operations():
        operation = result.ok()  # type: ignore[union-attr]  # an Err fails the test here
        operations += 1
        try:
            _exercise(operation, daemon.url)()
        # Collect every operation's failure, then report them all.
        except (Exception, BaseExceptionGroup) as exc:
            failures[operation.label] = f"{type(exc).__name__}: {exc}"[:3000]
    assert operations >= 14
    assert not failures, "\n\n".join(f"{k}:\n{v}" for k, v in failures.items())
