"""The daemon on the realtime bench: drivers in the acquisition process, chips in theirs.

Over HTTP, as a client sees it: the devices the acquisition process found, a session
whose devices capture faces from the blocks it sends, counters and /metrics that move,
and, when the daemon stops, no process left behind (the module's fixture checks that).
"""

from __future__ import annotations

import re
from collections.abc import Iterator

import httpx
import pytest

from tests.e2e.harness import LiveDaemon, device_ids, live_daemon, session_body, wait_until

DEVICES = 4
FACES_SEEN = 2  # enough to show the blocks reach the segmenters, few enough to stay short


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    with live_daemon(DEVICES, speed=1.0, simulation={"realtime": True}) as d:
        yield d


def samples_total(client: httpx.Client) -> float:
    text = client.get("/metrics").text
    return sum(float(v) for v in re.findall(r"^icocal_samples_total\{[^}]*\} (\S+)$", text, re.M))


def test_a_realtime_session_captures_faces_from_the_acquisition_process(
    daemon: LiveDaemon,
) -> None:
    with daemon.client() as client:
        devices = client.get("/v1/devices").json()
        assert [d["id"] for d in devices] == [
            "i2c-1/0x68",
            "i2c-1/0x69",
            "i2c-2/0x68",
            "i2c-2/0x69",
        ]
        assert {d["status"] for d in devices} == {"ok"}
        assert all(d["chip"] == "MPU-9255" and d["has_magnetometer"] for d in devices)
        # Health and counters come from the acquisition process; they move on their own.
        before = {d["id"]: d["counters"]["samples"] for d in devices}
        wait_until(
            lambda: all(
                d["counters"]["samples"] > before[d["id"]] for d in client.get("/v1/devices").json()
            ),
            10.0,
            "every device's sample counter to move",
        )
        assert samples_total(client) > 0
        ids = device_ids(client)
        response = client.post("/v1/sessions", json=session_body(ids, "RT"))
        assert response.status_code == 201, response.text
        session_id = response.json()["id"]

        def faces_seen() -> bool:
            body = client.get(f"/v1/sessions/{session_id}").json()
            assert body["state"] in ("created", "starting", "collecting"), body
            return all(len(d["faces_captured"]) >= FACES_SEEN for d in body["devices"])

        wait_until(faces_seen, 60.0, f"{FACES_SEEN} faces on every device")
        busy = {d["id"]: d["session_id"] for d in client.get("/v1/devices").json()}
        assert busy == dict.fromkeys(ids, session_id)
        cancelled = client.post(f"/v1/sessions/{session_id}/cancel")
        assert cancelled.status_code == 200 and cancelled.json()["state"] == "cancelled"
