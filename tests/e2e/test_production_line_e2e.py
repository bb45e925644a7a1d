"""The production line's view of a unit, on a simulated bench through real HTTP with tokens.

One unit is calibrated and accepted; its recalibration after a rework then stops after
five faces, which cannot determine the accelerometer model, and fails its verdict. The
line's fetch must refuse (409, and icocal-ctl exits 4) instead of serving the board as
it was, while the accepted session stays reachable by name and the history keeps
everything. The same daemon shows chip binding (a serial moved to another chip is
refused unless an administrator rebinds it), the scopes, the session list and the
refusals of bad input, none of which change what is stored.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from icocal.store import Registry
from tests.clients.helpers import ctl
from tests.e2e.harness import HOLD_S, TERMINAL, LiveDaemon, device_ids, live_daemon, wait_for

TOKENS = {
    "admin": "icocal_e2e-admin",
    "operator": "icocal_e2e-operator",
    "reader": "icocal_e2e-reader",
}
SENSORS = ["accel", "gyro"]
UNIT = "LINE-1"
# Five faces leave the 9-parameter accelerometer model undetermined: a rejected verdict.
TOO_FEW_FACES = 5


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    # As on a line: the operator's token also reads (the device list needs reader).
    scopes = {"admin": ["admin"], "operator": ["operator", "reader"], "reader": ["reader"]}
    entries = [
        {"name": f"e2e-{s}", "sha256": hashlib.sha256(t.encode()).hexdigest(), "scopes": scopes[s]}
        for s, t in TOKENS.items()
    ]
    with live_daemon(2, auth={"tokens": entries}) as d:
        yield d


def _client(daemon: LiveDaemon, scope: str) -> httpx.Client:
    return daemon.client(TOKENS[scope])


def _problem(response: httpx.Response, status: int, code: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    body: dict[str, Any] = response.json()
    assert body["code"] == code, body
    return body


def _run(client: httpx.Client, devices: dict[str, str], faces: int = 16) -> dict[str, Any]:
    # 16 of 20 faces leave slack for a face a loaded machine misses, and fix a full model.
    body = {
        "devices": [{"device_id": d, "serial": s} for d, s in devices.items()],
        "sensors": SENSORS,
        "hold_s": HOLD_S,
        "faces_required": faces,
    }
    response = client.post("/v1/sessions", json=body)
    assert response.status_code == 201, response.text
    return wait_for(client, response.json()["id"], TERMINAL)


def _stored(daemon: LiveDaemon) -> dict[str, Any]:
    """Everything a refused request must leave as it was."""
    with Registry.open(daemon.app.state.icocal.settings.store.url) as registry:
        return {
            "history": [
                (c.calibration_id, c.record, c.retired) for c in registry.history("LINE-1")
            ],
            "bindings": registry.bindings(UNIT),
            "sessions": registry.session_page(limit=500).sessions,
        }


@pytest.fixture(scope="module")
def line(daemon: LiveDaemon) -> dict[str, Any]:
    """An accepted session of LINE-1 and LINE-2, then a failed recalibration of LINE-1."""
    with _client(daemon, "operator") as operator:
        first, second = device_ids(operator)
        accepted = _run(operator, {first: "LINE-1", second: "LINE-2"})
        assert accepted["state"] == "completed", accepted["devices"]
        with _client(daemon, "reader") as reader:
            before = reader.get("/v1/units/LINE-1/calibration")
        assert before.status_code == 200, before.text
        failed = _run(operator, {first: "LINE-1"}, faces=TOO_FEW_FACES)
    return {
        "devices": (first, second),
        "accepted": accepted,
        "failed": failed,
        "before": before.json(),
    }


def test_the_accepted_calibration_is_one_session_and_says_so(line: dict[str, Any]) -> None:
    doc = line["before"]
    assert (doc["selection"], doc["session_id"]) == ("current", line["accepted"]["id"])
    assert sorted(doc["sensors"]) == SENSORS
    assert {e["session_id"] for e in doc["sensors"].values()} == {line["accepted"]["id"]}


def test_a_failed_recalibration_is_refused_and_the_history_is_intact(
    daemon: LiveDaemon, line: dict[str, Any]
) -> None:
    failed, accepted = line["failed"], line["accepted"]
    results = {r["sensor"]: r for r in failed["devices"][0]["results"]}
    assert sorted(results) == SENSORS
    result = results["accel"]
    assert not result["accepted"] and result["reasons"]
    with _client(daemon, "reader") as reader:
        for fmt in ("json", "yaml", "c"):
            body = _problem(
                reader.get("/v1/units/LINE-1/calibration", params={"format": fmt}),
                409,
                "latest-calibration-failed",
            )
            assert body["session_id"] == failed["id"]
            assert body["failures"] == {
                s: r["reasons"] for s, r in results.items() if not r["accepted"]
            }
            assert failed["id"] in body["detail"]
        # The line's client exits non-zero and writes nothing.
        fetched = ctl(daemon.url, "fetch", "LINE-1", env={"ICOCAL_TOKEN": TOKENS["reader"]})
        assert fetched.returncode == 4 and fetched.stdout == ""
        assert "latest-calibration-failed" in fetched.stderr

        # The accepted session is still there, by name, exactly as it was served.
        by_name = reader.get(
            "/v1/units/LINE-1/calibration", params={"session": accepted["id"]}
        ).json()
        assert by_name == {**line["before"], "selection": "session"}
        history = reader.get("/v1/units/LINE-1/calibrations").json()
        assert [(h["session_id"], h["sensor"]) for h in history] == [
            (accepted["id"], "accel"),
            (accepted["id"], "gyro"),
            (failed["id"], "accel"),
            (failed["id"], "gyro"),
        ]
        assert [h["calibration_id"] for h in history[:2]] == [
            line["before"]["sensors"][s]["calibration_id"] for s in SENSORS
        ]
        # Mixing sessions only when asked: each sensor's newest accepted, each named.
        mixed = reader.get("/v1/units/LINE-1/calibration", params={"mix": "true"}).json()
        assert (mixed["selection"], mixed["session_id"]) == ("mixed", None)
        assert mixed["sensors"]["accel"]["session_id"] == accepted["id"]
        gyro_from = failed["id"] if results["gyro"]["accepted"] else accepted["id"]
        assert mixed["sensors"]["gyro"]["session_id"] == gyro_from
        # A named session with mix: its sensors (it has all), a failed one still refused.
        both = {"session": accepted["id"], "mix": "true"}
        anchored = reader.get("/v1/units/LINE-1/calibration", params=both).json()
        assert anchored["selection"] == "mixed"
        assert {e["session_id"] for e in anchored["sensors"].values()} == {accepted["id"]}
        _problem(
            reader.get(
                "/v1/units/LINE-1/calibration", params={"session": failed["id"], "mix": "true"}
            ),
            409,
            "calibration-failed",
        )
        # An id no session can have (ids never carry surrounding whitespace) is a 404 too.
        for unknown in ("no-such-session", f" {accepted['id']}", "\r\x00"):
            missing = _problem(
                reader.get("/v1/units/LINE-1/calibration", params={"session": unknown}),
                404,
                "session-not-found",
            )
            assert repr(unknown) in missing["detail"]
        # The other unit of the first session is untouched.
        other = reader.get("/v1/units/LINE-2/calibration").json()
        assert other["session_id"] == accepted["id"]


def test_a_serial_on_another_chip_needs_an_administrators_rebind(
    daemon: LiveDaemon, line: dict[str, Any]
) -> None:
    first, second = line["devices"]
    stored = _stored(daemon)
    body = {"devices": [{"device_id": second, "serial": "LINE-1"}], "sensors": SENSORS}
    with _client(daemon, "operator") as operator:
        refused = _problem(operator.post("/v1/sessions", json=body), 409, "serial-bound-elsewhere")
        assert refused["serial"] == "LINE-1"
        assert refused["bound_session_id"] == line["accepted"]["id"]
        assert refused["bound_chip"] != refused["requested_chip"]
        body["devices"][0]["rebind"] = True
        _problem(operator.post("/v1/sessions", json=body), 403, "forbidden")
        assert all(d["session_id"] is None for d in operator.get("/v1/devices").json())
    assert _stored(daemon) == stored  # refused: no session, no binding, no unit changed

    with _client(daemon, "admin") as admin:
        moved = admin.post("/v1/sessions", json=body)
        assert moved.status_code == 201, moved.text
        session_id = moved.json()["id"]
        assert admin.post(f"/v1/sessions/{session_id}/cancel").status_code == 200
        bindings = admin.get("/v1/units/LINE-1/bindings").json()
    assert [(b["kind"], b["slot"], b["session_id"]) for b in bindings] == [
        ("bound", first, line["accepted"]["id"]),
        ("rebound", second, session_id),
    ]
    assert bindings[1]["bound_by"] == "e2e-admin"
    assert bindings[0]["fingerprint"] != bindings[1]["fingerprint"]


def test_readers_list_sessions_by_serial_and_state_a_page_at_a_time(
    daemon: LiveDaemon, line: dict[str, Any]
) -> None:
    with _client(daemon, "reader") as reader:
        everything = reader.get("/v1/sessions", params={"serial": "LINE-1"}).json()
        ids = [s["id"] for s in everything]
        assert line["accepted"]["id"] in ids and line["failed"]["id"] in ids
        assert ids.index(line["failed"]["id"]) < ids.index(line["accepted"]["id"])  # newest first
        completed = reader.get(
            "/v1/sessions", params={"serial": "LINE-2", "state": "completed"}
        ).json()
        assert [s["id"] for s in completed] == [line["accepted"]["id"]]
        assert completed[0]["serials"] == ["LINE-1", "LINE-2"]

        paged, params = [], {"serial": "LINE-1", "limit": "1"}
        while True:
            page = reader.get("/v1/sessions", params=params)
            assert page.status_code == 200, page.text
            paged += [s["id"] for s in page.json()]
            cursor = page.headers.get("next-cursor")
            if cursor is None:
                assert "link" not in page.headers
                break
            assert page.headers["link"].endswith('>; rel="next"') and cursor in page.headers["link"]
            params = {**params, "cursor": cursor}
        assert paged == ids
        # Readers also see a session and its results (the dashboard's view).
        session = reader.get(f"/v1/sessions/{line['failed']['id']}").json()
        assert session["devices"][0]["results"]


def test_bad_input_gets_its_own_problem_and_changes_nothing(
    daemon: LiveDaemon, line: dict[str, Any]
) -> None:
    stored = _stored(daemon)
    first, _ = line["devices"]
    with _client(daemon, "admin") as admin:
        _problem(admin.get("/v1/units/NO-SUCH-UNIT/calibration"), 404, "unit-not-found")
        _problem(admin.get("/v1/units/-bad-serial/calibration"), 422, "invalid-serial")
        _problem(
            admin.get("/v1/units/LINE-1/calibration", params={"session": "no-such-session"}),
            404,
            "session-not-found",
        )
        _problem(
            admin.get("/v1/units/LINE-2/calibration", params={"session": line["failed"]["id"]}),
            404,
            "no-calibration",
        )
        _problem(
            admin.get("/v1/units/LINE-1/calibration", params={"session": line["failed"]["id"]}),
            409,
            "calibration-failed",
        )
        _problem(admin.get("/v1/sessions", params={"cursor": "garbage"}), 422, "invalid-cursor")
        # Lookups of ids that no record can carry find nothing, and the detail says why.
        padded = admin.get("/v1/units/LINE-1/calibration", params={"session": " padded "})
        assert "whitespace" in _problem(padded, 404, "session-not-found")["detail"]
        padded = admin.get("/v1/sessions", params={"serial": " LINE-1"})
        assert "whitespace" in _problem(padded, 404, "unit-not-found")["detail"]
        _problem(
            admin.get("/v1/sessions", params={"serial": "NO-SUCH-UNIT"}), 404, "unit-not-found"
        )
        retire = "/v1/units/LINE-1/calibrations/999999/retire"
        _problem(admin.post(retire, json={"reason": "x"}), 404, "calibration-not-found")
        other = line["before"]["sensors"]["accel"]["calibration_id"]
        _problem(
            admin.post(f"/v1/units/LINE-2/calibrations/{other}/retire", json={"reason": "x"}),
            404,
            "calibration-not-found",
        )
        # A body over server.max_body_bytes (64 KiB) is refused before it is parsed,
        # with a length and chunked.
        huge = json.dumps({"devices": [{"device_id": first, "serial": "X" * 70_000}]})
        _problem(admin.post("/v1/sessions", content=huge), 413, "body-too-large")
        chunks = (huge[i : i + 8192].encode() for i in range(0, len(huge), 8192))
        _problem(admin.post("/v1/sessions", content=chunks), 413, "body-too-large")
    assert _stored(daemon) == stored


def test_an_administrator_retires_the_failed_session_and_the_accepted_one_is_current(
    daemon: LiveDaemon, line: dict[str, Any]
) -> None:
    failed_ids = [r["calibration_id"] for r in line["failed"]["devices"][0]["results"]]
    with _client(daemon, "operator") as operator:
        url = f"/v1/units/LINE-1/calibrations/{failed_ids[0]}/retire"
        _problem(operator.post(url, json={"reason": "bench fault"}), 403, "forbidden")
    with _client(daemon, "admin") as admin:
        for cid in failed_ids:
            url = f"/v1/units/LINE-1/calibrations/{cid}/retire"
            retired = admin.post(url, json={"reason": "gyro replaced; bench fault"})
            assert retired.status_code == 200, retired.text
            assert retired.json()["retired"]["retired_by"] == "e2e-admin"
        _problem(admin.post(url, json={"reason": "again"}), 409, "calibration-retired")
        current = admin.get("/v1/units/LINE-1/calibration")
        assert current.status_code == 200, current.text
        assert current.json() == line["before"]
        history = admin.get("/v1/units/LINE-1/calibrations").json()
        assert [h["retired"] is not None for h in history] == [False, False, True, True]
