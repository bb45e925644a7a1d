"""The accelerometer bias's temperature coefficient, recovered from a live session.

Two simulated chips warm up by several degrees during the session (each its own
curve) while their accelerometer biases drift with temperature; the virtual operator
visits the faces in a random walk (docs/calibration.md, "Temperature": the sequential
order ties temperature to the fixture's tilt). Every unit reports the coefficient,
within a tolerance derived from its own standard error of the simulator's truth, with
the bias at the session's reference temperature; the unit document carries both, and
the temperature range, in JSON and in the C header.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from icocal.exports import c_identifier
from icocal.hardware.sim.truth import TruthSpread
from tests.e2e.harness import (
    HOLD_S,
    LiveDaemon,
    device_ids,
    live_daemon,
    read_events,
    session_body,
)

DEVICES = 2
DRIFT_MS2_PER_C = 0.015  # 1-sigma per axis: the datasheet's +-1.5 mg/degC (DS 3.2)
SIMULATION = {
    # A slow warm-up, so the span seen does not hinge on when the session starts (the
    # simulated clock runs from the daemon's start): 3-5 degC over the faces.
    "warmup_rise_c": 15.0,
    "warmup_tau_s": 150.0,
    "accel_bias_drift_ms2_per_c": DRIFT_MS2_PER_C,
    "operator": {"face_order": "random"},
}
# The coefficient's t statistic has faces - parameters = 20 - 12 = 8 degrees of
# freedom; P(|t_8| > 5) is about 1e-3, so six axes pass unless the estimate is biased.
COEFFICIENT_SE_TOL = 5.0
# The bias at the reference temperature carries the coefficient's error times the
# distance to T0 besides its own: tolerances as test_calibration_e2e's, doubled.
ACCEL_B_TOL = 2 * 10 * TruthSpread().accel_noise / math.sqrt(HOLD_S * 500.0)


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    with live_daemon(DEVICES, simulation=SIMULATION) as d:
        yield d


@pytest.fixture(scope="module")
def run(daemon: LiveDaemon) -> dict[str, Any]:
    with daemon.client() as client:
        devices = device_ids(client)
        body = session_body(devices, "TEMP", sensors=["accel", "gyro"])
        response = client.post("/v1/sessions", json=body)
        assert response.status_code == 201, response.text
        session_id = response.json()["id"]
        read_events(client, session_id)
        session = client.get(f"/v1/sessions/{session_id}").json()
        truth = {t["device_id"]: t for t in client.get("/v1/simulation/devices").json()}
        documents = {
            d["serial"]: client.get(f"/v1/units/{d['serial']}/calibration").json()
            for d in session["devices"]
        }
        headers = {
            serial: client.get(f"/v1/units/{serial}/calibration", params={"format": "c"}).text
            for serial in documents
        }
    return {"session": session, "truth": truth, "documents": documents, "headers": headers}


def _accel(device: dict[str, Any]) -> dict[str, Any]:
    return next(r for r in device["results"] if r["sensor"] == "accel")


def test_every_unit_recovers_its_bias_temperature_coefficient(run: dict[str, Any]) -> None:
    session = run["session"]
    assert session["state"] == "completed", session["reason"]
    for device in session["devices"]:
        truth = run["truth"][device["device_id"]]
        accel = _accel(device)
        assert accel["accepted"], accel["reasons"]
        temperature = accel["quality"]["temperature"]
        assert temperature["observable"], temperature["reason"]
        span = temperature["max_c"] - temperature["min_c"]
        assert span > 2.0  # the warm-up was seen
        found = np.asarray(temperature["bias_per_c"])
        se = np.asarray(temperature["bias_per_c_standard_errors"])
        true_c = np.asarray(truth["accel_b_per_c"])
        assert np.all(np.abs(found - true_c) <= COEFFICIENT_SE_TOL * se), (found, true_c, se)
        # The errors are small against what was found: the coefficient is known.
        assert np.all(se < np.abs(true_c).max() / 5)
        # b is the bias at the reference temperature T0.
        start = truth["warmup"]["start_c"]
        b_at_t0 = np.asarray(truth["accel"]["b"]) + true_c * (temperature["reference_c"] - start)
        np.testing.assert_allclose(accel["b"], b_at_t0, rtol=0, atol=ACCEL_B_TOL)


def test_the_unit_document_states_the_range_and_the_coefficient(run: dict[str, Any]) -> None:
    for device in run["session"]["devices"]:
        serial = device["serial"]
        entry = run["documents"][serial]["sensors"]["accel"]
        quality = _accel(device)["quality"]["temperature"]
        temperature = entry["temperature"]
        assert temperature["min_c"] == entry["provenance"]["temp_min_c"]
        assert temperature["max_c"] == entry["provenance"]["temp_max_c"]
        assert temperature["reference_c"] == quality["reference_c"]
        assert temperature["bias_per_c"] == quality["bias_per_c"]
        gyro = run["documents"][serial]["sensors"]["gyro"]["temperature"]
        assert gyro["min_c"] == temperature["min_c"]
        assert gyro["bias_per_c"] is None  # no coefficient is fitted for the gyroscope
        header = run["headers"][serial]
        name = f"icocal_{c_identifier(serial)}_accel_offset_per_c"
        match = re.search(rf"{name}\[3\] = \{{(.*?)\}};", header)
        assert match is not None, header
        values = [float(v) for v in re.findall(r"(-?[0-9.e+-]+)f", match.group(1))]
        # offset = -b, so the offset moves by -bias_per_c per degC.
        np.testing.assert_allclose(values, -np.asarray(quality["bias_per_c"]), rtol=1e-6)
