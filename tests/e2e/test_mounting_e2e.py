"""Boards mounted any way, nothing configured about them, one slipping in its holder.

The simulated boards sit at random orientations (the simulator's default, as real
boards in holders do) and the daemon is told nothing about them. One board turns in
its holder part-way through the session: it fails with its coded reason while the
others collect every face and fit within tolerance of the truth.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from icocal.daemon.bench import HardwareBench
from icocal.geometry import Icosahedron, rotation_about
from icocal.geometry.mounting import rotation_angle_deg, symmetry_group
from icocal.hardware.sim.truth import TruthSpread
from tests.e2e.harness import (
    HOLD_S,
    LiveDaemon,
    device_ids,
    live_daemon,
    read_events,
    session_body,
)

GROUP = symmetry_group(Icosahedron())
SPREAD = TruthSpread()
ACCEL_B_TOL = 10 * SPREAD.accel_noise / math.sqrt(HOLD_S * 500.0)  # as test_calibration_e2e
MOUNTING_TOL_DEG = 6.0  # raw accelerometer directions: see tests/daemon/test_mountings.py
MOVE_AFTER_S = 40.0  # simulated seconds into the session: several faces in


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    with live_daemon(3) as d:
        yield d


def test_a_board_that_moves_in_its_holder_fails_with_its_code_and_the_others_complete(
    daemon: LiveDaemon,
) -> None:
    bench = daemon.app.state.icocal.resources["hardware"]
    assert isinstance(bench, HardwareBench) and bench.sim is not None
    with daemon.client() as client:
        devices = device_ids(client)
        moved = devices[1]
        # Well ahead of the simulated clock, so no frame computed in advance predates it.
        turn = rotation_about(np.array([0.0, 1.0, 0.0]), math.radians(25.0))
        bench.sim.move_in_holder(moved, bench.sim.clock.now() + MOVE_AFTER_S, turn)
        body = session_body(devices, "MOVE", sensors=["accel", "gyro"])
        response = client.post("/v1/sessions", json=body)
        assert response.status_code == 201, response.text
        session_id = response.json()["id"]
        read_events(client, session_id)
        session = client.get(f"/v1/sessions/{session_id}").json()
        truth = {t["device_id"]: t for t in client.get("/v1/simulation/devices").json()}
        documents = {
            d["device_id"]: client.get(f"/v1/units/{d['serial']}/calibration").json()
            for d in session["devices"]
            if d["device_id"] != moved
        }
    by_id = {d["device_id"]: d for d in session["devices"]}
    assert by_id[moved]["state"] == "failed"
    assert by_id[moved]["reason"].startswith("mounting_moved: "), by_id[moved]["reason"]
    symmetries = []
    for dev in devices:
        if dev == moved:
            continue
        device = by_id[dev]
        assert device["state"] == "done", (device["reason"], device["faces_captured"])
        assert device["faces_captured"] == list(range(1, 21))
        accel = next(r for r in device["results"] if r["sensor"] == "accel")
        assert accel["accepted"], accel["reasons"]
        np.testing.assert_allclose(accel["b"], truth[dev]["accel"]["b"], atol=ACCEL_B_TOL)
        found = np.array(device["mounting"]["rotation"])
        # Recorded with the unit's calibration: its provenance names the mounting.
        for entry in documents[dev]["sensors"].values():
            np.testing.assert_allclose(entry["provenance"]["mounting"], found, rtol=0, atol=1e-12)
        rel = found @ np.array(truth[dev]["mounting"]).T
        s = GROUP[int(np.argmax(np.einsum("kij,ij->k", GROUP, rel)))]
        assert rotation_angle_deg(s.T @ rel) < MOUNTING_TOL_DEG
        symmetries.append(s)
    assert np.allclose(symmetries[0], symmetries[1], atol=1e-9)  # one numbering for all
