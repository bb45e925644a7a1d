"""The client's models against the daemon's OpenAPI document, so the two cannot drift.

The client writes its own models (it must install without the server package), so
nothing but this test keeps them in step with the daemon. For each client model
and the schema it mirrors, fetched over HTTP from a running daemon: the same field
names, compatible types, and required fields that agree. Events are compared
exactly but for one leniency they share with the REST models: a field the daemon
may send as null is optional in the client (older daemons left it out), so the
client never requires what the daemon does not.
"""

from __future__ import annotations

from typing import Any

import httpx
import pytest
from pydantic import BaseModel

import icocal_client._models as m
from icocal_client._events import PAYLOAD_MODELS
from tests.clients.helpers import Daemon

EVENTS = "/v1/sessions/{session_id}/events"
# Client response model -> the server schema it mirrors.
RESPONSES: dict[type[BaseModel], str] = {
    m.Health: "Health",
    m.Info: "Info",
    m.Device: "DeviceOut",
    m.Session: "SessionOut",
    m.SessionSummary: "SessionSummary",
    m.CaptureResponse: "CaptureResponse",
    m.Calibration: "CalibrationOut",
    m.Retirement: "RetirementOut",
    m.Binding: "BindingOut",
    m.UnitCalibration: "UnitCalibration",
    m.SimulatedDevice: "SimulatedDeviceTruth",
    m.Fixture: "FixtureOut",
    m.Problem: "Problem",
}
REQUESTS: dict[type[BaseModel], str] = {
    m.SessionCreate: "SessionCreate",
    m.CaptureRequest: "CaptureRequest",
    m.RetireRequest: "RetireRequest",
    m.DeviceAssignment: "DeviceAssignment",
}


@pytest.fixture(scope="module")
def document(daemon: Daemon) -> dict[str, Any]:
    answer = httpx.get(f"{daemon.url}/v1/openapi.json", timeout=30.0)
    answer.raise_for_status()
    document: dict[str, Any] = answer.json()
    return document


class Schemas:
    """Resolves $refs of one JSON Schema document (the server's, or a client model's)."""

    def __init__(self, defs: dict[str, Any]) -> None:
        self.defs = defs

    def resolve(self, schema: dict[str, Any]) -> dict[str, Any]:
        while "$ref" in schema:
            schema = self.defs[schema["$ref"].rsplit("/", 1)[1]]
        return schema

    def alternatives(self, schema: dict[str, Any]) -> tuple[list[dict[str, Any]], bool]:
        """Non-null alternatives, and whether null is allowed."""
        schema = self.resolve(schema)
        options = schema.get("anyOf") or schema.get("oneOf") or [schema]
        resolved = [self.resolve(o) for o in options]
        nullable = any(o.get("type") == "null" for o in resolved)
        return [o for o in resolved if o.get("type") != "null"], nullable


def _kind(schema: dict[str, Any]) -> str:
    if "enum" in schema or "const" in schema:
        return "enum"
    if schema.get("type") == "object" or "properties" in schema:
        return "model" if "properties" in schema else "dict"
    return str(schema.get("type", "any"))


def _values(schema: dict[str, Any]) -> set[Any]:
    return set(schema["enum"]) if "enum" in schema else {schema["const"]}


class Comparison:
    def __init__(self, client: Schemas, server: Schemas, *, exact: bool, request: bool) -> None:
        self.client, self.server = client, server
        self.exact, self.request = exact, request
        self.problems: list[str] = []

    def model(self, where: str, c: dict[str, Any], s: dict[str, Any]) -> None:
        c, s = self.client.resolve(c), self.server.resolve(s)
        c_fields, s_fields = set(c.get("properties", {})), set(s.get("properties", {}))
        if c_fields != s_fields:
            self.problems.append(
                f"{where}: fields only in the client {sorted(c_fields - s_fields)}, "
                f"only in the server {sorted(s_fields - c_fields)}"
            )
        c_required, s_required = set(c.get("required", [])), set(s.get("required", []))
        if self.exact and not self.request and c_required | self._nullable(s) != s_required:
            # Exact but for the nullable fields, which the client may leave optional.
            self.problems.append(f"{where}: required {sorted(c_required)} != {sorted(s_required)}")
        elif self.request and not s_required <= c_required:
            # The client would let a caller leave out what the daemon requires.
            self.problems.append(f"{where}: the client may omit {sorted(s_required - c_required)}")
        elif not self.request and not c_required <= s_required:
            # The client would reject an answer the daemon may give.
            self.problems.append(f"{where}: the client requires {sorted(c_required - s_required)}")
        for name in sorted(c_fields & s_fields):
            self.value(
                f"{where}.{name}",
                c["properties"][name],
                s["properties"][name],
                server_required=name in s_required,
            )

    def _nullable(self, schema: dict[str, Any]) -> set[str]:
        return {
            name
            for name, field in schema.get("properties", {}).items()
            if self.server.alternatives(field)[1]
        }

    def value(
        self, where: str, c: dict[str, Any], s: dict[str, Any], *, server_required: bool = True
    ) -> None:
        c_options, c_null = self.client.alternatives(c)
        s_options, s_null = self.server.alternatives(s)
        if s_null and not c_null:
            self.problems.append(f"{where}: the server allows null, the client does not")
        if c_null and not s_null and (self.exact or (self.request and server_required)):
            # A response model may read null where the daemon never sends it (e.g.
            # Session.mag_coverage_required, for daemons that do not report it); a
            # request model drops None before sending (model_dump(exclude_none=True)),
            # so that is fine too unless the daemon requires the field.
            self.problems.append(f"{where}: the client allows null, the server does not")
        if len(c_options) != 1 or len(s_options) != 1:
            kinds = (sorted(map(_kind, c_options)), sorted(map(_kind, s_options)))
            if kinds[0] != kinds[1]:
                self.problems.append(f"{where}: types {kinds[0]} != {kinds[1]}")
            return
        self.single(where, c_options[0], s_options[0])

    def single(self, where: str, c: dict[str, Any], s: dict[str, Any]) -> None:
        ck, sk = _kind(c), _kind(s)
        if (ck, sk) == ("string", "enum") and all(isinstance(v, str) for v in _values(s)):
            return  # states and codes: the client takes any string, new ones included
        if (ck, sk) == ("number", "integer") or ck == "any":
            return  # a float field reads an integer; Any reads everything
        if ck != sk:
            self.problems.append(f"{where}: the client reads {ck}, the server sends {sk}")
        elif ck == "enum" and _values(c) != _values(s):
            self.problems.append(f"{where}: values {_values(c)} != {_values(s)}")
        elif ck == "model":
            self.model(where, c, s)
        elif ck == "array":
            self.value(f"{where}[]", c.get("items", {}), s.get("items", {}))
        elif ck == "dict":
            c_items, s_items = c.get("additionalProperties"), s.get("additionalProperties")
            if isinstance(c_items, dict) and isinstance(s_items, dict):
                self.value(f"{where}{{}}", c_items, s_items)


def _compare(
    model: type[BaseModel], name: str, document: dict[str, Any], *, exact: bool, request: bool
) -> list[str]:
    client = model.model_json_schema(mode="validation")
    comparison = Comparison(
        Schemas(client.get("$defs", {})),
        Schemas(document["components"]["schemas"]),
        exact=exact,
        request=request,
    )
    comparison.model(model.__name__, client, {"$ref": f"#/components/schemas/{name}"})
    return comparison.problems


def _declared_events(document: dict[str, Any]) -> dict[str, str]:
    """Event type -> the schema of its data, as the events route declares them."""
    schemas = document["components"]["schemas"]
    stream = document["paths"][EVENTS]["get"]["responses"]["200"]["content"]
    out = {}
    for alternative in stream["text/event-stream"]["schema"]["oneOf"]:
        message = schemas[alternative["$ref"].rsplit("/", 1)[1]]["properties"]
        out[message["event"]["const"]] = message["data"]["contentSchema"]["$ref"].rsplit("/")[-1]
    return out


def test_the_client_knows_every_event_type_the_daemon_declares(
    document: dict[str, Any],
) -> None:
    assert set(PAYLOAD_MODELS) == set(_declared_events(document))


def test_each_event_payload_matches_its_declared_schema_exactly(
    document: dict[str, Any],
) -> None:
    problems = []
    for event, schema in _declared_events(document).items():
        problems += _compare(PAYLOAD_MODELS[event], schema, document, exact=True, request=False)
    assert not problems, "\n".join(problems)


def test_response_models_read_what_the_daemon_declares(document: dict[str, Any]) -> None:
    problems = []
    for model, schema in RESPONSES.items():
        problems += _compare(model, schema, document, exact=False, request=False)
    assert not problems, "\n".join(problems)


def test_request_models_send_what_the_daemon_accepts(document: dict[str, Any]) -> None:
    problems = []
    for model, schema in REQUESTS.items():
        problems += _compare(model, schema, document, exact=False, request=True)
    assert not problems, "\n".join(problems)


def test_the_comparison_catches_a_drift(document: dict[str, Any]) -> None:
    """A model with a renamed field, a wrong type and a dropped null is reported."""

    class DriftedCoverage(BaseModel):
        device: str
        fraction: str

    class DriftedDevice(BaseModel):
        device_id: str
        state: str
        reason: str

    coverage = _compare(DriftedCoverage, "CoverageEvent", document, exact=True, request=False)
    device = _compare(DriftedDevice, "DeviceEvent", document, exact=True, request=False)
    assert any("only in the client ['device']" in p for p in coverage)
    assert any("fraction: the client reads string, the server sends number" in p for p in coverage)
    assert any("reason: the server allows null" in p for p in device)
