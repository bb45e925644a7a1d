"""A full auto-mode session on a simulated bench of 4 devices, through real HTTP.

The virtual operator turns the fixture through all 20 faces with its default
perturbations (bumps, vibration, magnetic disturbances) and ends with a hand-held
rotation; every unit's fit must land within a noise-derived tolerance of the
simulator's truth, be stored, and come back from the export endpoints. The same
session's event stream is checked for order, content, resumption and rate.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import yaml

from icocal.daemon.sessions.events import PoseEvent
from icocal.exports import c_identifier
from icocal.hardware.sim.truth import TruthSpread
from tests.e2e.harness import (
    HOLD_S,
    LiveDaemon,
    Sse,
    device_ids,
    live_daemon,
    read_events,
    session_body,
)

DEVICES = 4
RATE_HZ = 500.0  # the daemon's default sample rate (settings.hardware.sample_rate_hz)
SPREAD = TruthSpread()  # the simulator's noise levels (rms per sample and axis)
# Standard error of one face's mean: per-sample noise over the hold's samples.
FACE_SAMPLES = HOLD_S * RATE_HZ
ACCEL_FACE_SE = SPREAD.accel_noise / math.sqrt(FACE_SAMPLES)  # ~7e-4 m/s^2
GYRO_FACE_SE = SPREAD.gyro_noise / math.sqrt(FACE_SAMPLES)  # ~7e-5 rad/s
# Tolerances: 10 face standard errors for the accelerometer offset (20 faces, 9
# unknowns, plus vibration and bump residue the segmenter lets through), the same
# relative to g for K; 5 for the gyro bias (a weighted mean of 20 such faces).
ACCEL_B_TOL = 10 * ACCEL_FACE_SE
ACCEL_K_TOL = 10 * ACCEL_FACE_SE / 9.8
GYRO_BIAS_TOL = 5 * GYRO_FACE_SE
# The gyroscope's K from the 19 turns between holds (issue 16, part 2).
GYRO_K_TOL = 2e-3
# The magnetometer fit uses thousands of whole-run samples over half the sphere:
# one sample's noise bounds b, and the same relative to the field bounds K.
MAG_B_TOL = SPREAD.mag_noise  # 0.3 uT


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    with live_daemon(DEVICES) as d:
        yield d


@pytest.fixture(scope="module")
def run(daemon: LiveDaemon) -> dict[str, Any]:
    """Start one session, follow its event stream live to the end, then fetch the result."""
    with daemon.client() as client:
        devices = device_ids(client)
        assert len(devices) == DEVICES
        response = client.post("/v1/sessions", json=session_body(devices, "E2E"))
        assert response.status_code == 201, response.text
        session_id = response.json()["id"]
        assert response.headers["location"] == f"/v1/sessions/{session_id}"
        events = read_events(client, session_id)
        session = client.get(f"/v1/sessions/{session_id}").json()
        truth = {t["device_id"]: t for t in client.get("/v1/simulation/devices").json()}
    return {"id": session_id, "events": events, "session": session, "truth": truth}


def _result(device: dict[str, Any], sensor: str) -> dict[str, Any]:
    return next(r for r in device["results"] if r["sensor"] == sensor)


def test_session_completes_and_every_unit_matches_the_simulated_truth(run: dict[str, Any]) -> None:
    session = run["session"]
    assert session["state"] == "completed", session["reason"]
    assert len(session["devices"]) == DEVICES
    for device in session["devices"]:
        truth = run["truth"][device["device_id"]]
        assert device["state"] == "done", device["reason"]
        assert device["faces_captured"] == list(range(1, 21))
        accel, gyro, mag = (_result(device, s) for s in ("accel", "gyro", "mag"))
        for result in (accel, gyro, mag):
            assert result["accepted"], (device["device_id"], result["sensor"], result["reasons"])
        np.testing.assert_allclose(accel["K"], truth["accel"]["K"], rtol=0, atol=ACCEL_K_TOL)
        np.testing.assert_allclose(accel["b"], truth["accel"]["b"], rtol=0, atol=ACCEL_B_TOL)
        field = truth["field_ut"]
        np.testing.assert_allclose(mag["K"], truth["mag"]["K"], rtol=0, atol=MAG_B_TOL / field)
        np.testing.assert_allclose(mag["b"], truth["mag"]["b"], rtol=0, atol=MAG_B_TOL)
        # calibrated = raw + b, so b is minus the bias a still gyro reads.
        np.testing.assert_allclose(
            -np.asarray(gyro["b"]), truth["gyro_bias"], rtol=0, atol=GYRO_BIAS_TOL
        )
        # The truth is not trivially close to identity: the fit had something to find.
        assert np.abs(np.asarray(truth["mag"]["b"])).max() > 20 * MAG_B_TOL


def test_gyroscope_k_from_the_transitions_matches_the_simulated_truth(run: dict[str, Any]) -> None:
    for device in run["session"]["devices"]:
        truth = run["truth"][device["device_id"]]
        gyro = _result(device, "gyro")
        assert (gyro["model"], gyro["accepted"]) == ("full", True), gyro["reasons"]
        expected = np.asarray(truth["gyro"]["K"])
        # There was a misalignment to find, not only a scale.
        assert np.abs(expected - np.diag(np.diag(expected))).max() > GYRO_K_TOL
        np.testing.assert_allclose(gyro["K"], expected, rtol=0, atol=GYRO_K_TOL)
        np.testing.assert_allclose(gyro["b"], truth["gyro"]["b"], rtol=0, atol=GYRO_BIAS_TOL)
        quality = gyro["quality"]
        assert quality["transitions_used"] >= 15, quality
        assert quality["turn_median_deg"] > 30.0


def _c_array(header: str, name: str) -> np.ndarray:
    match = re.search(rf"{name}\[3\](?:\[3\])? = (\{{.*?\}});\n", header)
    assert match is not None, f"{name} missing from the header"
    return np.array([float(v) for v in re.findall(r"(-?[0-9.e+-]+)f", match.group(1))])


def test_results_are_stored_and_exported_as_json_yaml_and_c(
    daemon: LiveDaemon, run: dict[str, Any]
) -> None:
    with daemon.client() as client:
        for device in run["session"]["devices"]:
            serial = device["serial"]
            url = f"/v1/units/{serial}/calibration"
            as_json = client.get(url)
            assert as_json.status_code == 200, as_json.text
            doc = as_json.json()
            assert doc["serial"] == serial
            assert sorted(doc["sensors"]) == ["accel", "gyro", "mag"]
            for sensor, entry in doc["sensors"].items():
                result = _result(device, sensor)
                assert entry["calibration_id"] == result["calibration_id"]
                assert entry["session_id"] == run["id"]
                np.testing.assert_allclose(entry["K"], result["K"], rtol=1e-12, atol=0)
                np.testing.assert_allclose(entry["b"], result["b"], rtol=1e-12, atol=0)
                # What the numbers assume: the driver's setup, recorded with the fit.
                setup = entry["acquisition"]
                assert setup == entry["provenance"]["acquisition"]
                assert (setup["sample_rate_hz"], setup["dlpf_bandwidth_hz"]) == (500.0, 92.0)
                assert (setup["accel_range_g"], setup["gyro_range_dps"]) == (4, 500)
                assert setup["mag_remap"] == "x = m_y, y = m_x, z = -m_z"
                assert setup["mag_asa_applied"] is True

            as_yaml = client.get(url, params={"format": "yaml"})
            assert as_yaml.status_code == 200
            assert as_yaml.headers["content-type"].startswith("application/yaml")
            assert yaml.safe_load(as_yaml.text) == doc

            header = client.get(url, params={"format": "c"})
            assert header.status_code == 200
            assert header.headers["content-type"].startswith("text/x-chdr")
            ident = c_identifier(serial)
            for sensor, entry in doc["sensors"].items():
                # The header is in offset + matrix form: offset = -b, matrix = K (float32).
                offset = _c_array(header.text, f"icocal_{ident}_{sensor}_offset")
                matrix = _c_array(header.text, f"icocal_{ident}_{sensor}_matrix")
                np.testing.assert_allclose(offset, -np.asarray(entry["b"]), rtol=1e-6, atol=1e-9)
                np.testing.assert_allclose(matrix, np.ravel(entry["K"]), rtol=1e-6, atol=1e-9)
                assert f"#define ICOCAL_{ident}_{sensor.upper()}_ACCEPTED 1" in header.text

            history = client.get(f"/v1/units/{serial}/calibrations").json()
            assert sorted(h["sensor"] for h in history) == ["accel", "gyro", "mag"]


def test_events_arrive_in_order_with_states_and_every_face(run: dict[str, Any]) -> None:
    events: list[Sse] = run["events"]
    ids = [e.id for e in events]
    assert ids == sorted(set(ids)), "event ids must be strictly increasing"
    states = [e.data["state"] for e in events if e.type == "state"]
    assert states == ["created", "collecting", "fitting", "completed"]
    assert events[-1].type == "state" and events[-1].data["state"] == "completed"
    faces: dict[str, list[int]] = defaultdict(list)
    for event in events:
        if event.type == "face":
            faces[event.data["device_id"]].append(event.data["face"])
    assert sorted(faces) == sorted(d["device_id"] for d in run["session"]["devices"])
    for device, captured in faces.items():
        assert sorted(captured) == list(range(1, 21)), device
    # Every face event comes after "collecting" and before "fitting".
    collecting = next(e.id for e in events if e.data.get("state") == "collecting")
    fitting = next(e.id for e in events if e.data.get("state") == "fitting")
    assert all(collecting < e.id < fitting for e in events if e.type == "face")
    results = [e for e in events if e.type == "result"]
    assert len(results) == DEVICES and all(e.id > fitting for e in results)


def test_resume_with_last_event_id_gives_exactly_the_later_events(
    daemon: LiveDaemon, run: dict[str, Any]
) -> None:
    events: list[Sse] = run["events"]
    middle = events[len(events) // 2].id
    with daemon.client() as client:
        resumed = read_events(client, run["id"], last_event_id=middle)
        by_query = client.get(f"/v1/sessions/{run['id']}/events", params={"after": middle})
    expected = [(e.id, e.type, e.data) for e in events if e.id > middle]
    assert [(e.id, e.type, e.data) for e in resumed] == expected
    assert by_query.status_code == 200
    assert by_query.text.count("\nevent: ") == len(expected)


def test_pose_events_stay_within_a_few_per_second_per_device(
    daemon: LiveDaemon, run: dict[str, Any]
) -> None:
    # Timed where they are made (the session's event log), not where the test's client
    # happens to read them: the client shares this process with the daemon.
    logged = daemon.sessions.get(run["id"]).events.since(0)
    assert [e.id for e in logged if e.type == "pose"] == [
        e.id for e in run["events"] if e.type == "pose"
    ]
    poses: dict[str, list[float]] = defaultdict(list)
    for event in logged:
        if isinstance(event.data, PoseEvent):
            poses[event.data.device_id].append(event.at)
    assert len(poses) == DEVICES
    for device, times in poses.items():
        gaps = np.diff(times)
        # At most one pose event per device per 0.25 s of wall time (4 per second).
        assert gaps.min() >= 0.25 - 1e-3, f"{device}: pose events {gaps.min():.3f} s apart"
