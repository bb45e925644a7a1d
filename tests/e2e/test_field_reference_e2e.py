"""The magnetometer's reference: refused at once without one, or estimated on request.

The simulated world stands at `simulation.location`, and the daemon is told that place
as a real bench is told its own; it computes its references from it (normal gravity,
the World Magnetic Model for the session's date), never from the simulator's values.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from datetime import UTC, datetime

import numpy as np
import pytest

from icocal.calibration.reference import earth_field_magnitude_ut
from icocal.calibration.unreferenced import SCALE_UNREFERENCED
from icocal.daemon.sessions.fits import References
from tests.e2e.harness import LiveDaemon, device_ids, live_daemon, read_events, session_body

DEVICES = 2
MAG_B_TOL = 0.3  # one sample's noise (TruthSpread.mag_noise), as in test_calibration_e2e


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    with live_daemon(DEVICES) as d:
        yield d


def test_the_daemon_takes_its_field_from_the_configured_place_not_the_simulator(
    daemon: LiveDaemon,
) -> None:
    loc = daemon.app.state.icocal.settings.simulation.location
    references = daemon.sessions.references
    assert references.field_ut is None
    assert references.location == (loc.latitude_deg, loc.longitude_deg, loc.height_m)
    today = datetime.now(UTC).date()
    expected = earth_field_magnitude_ut(loc.latitude_deg, loc.longitude_deg, loc.height_m, today)
    assert references.field_on(today) == pytest.approx(expected)
    with daemon.client() as client:
        truth = client.get("/v1/simulation/devices").json()
    # The simulated world's field is the WMM field at that place: the two agree.
    assert truth[0]["field_ut"] == pytest.approx(expected, rel=1e-9)


def test_a_session_with_the_magnetometer_and_no_reference_is_refused_before_any_face(
    daemon: LiveDaemon,
) -> None:
    sessions = daemon.sessions
    kept = sessions.references
    # A bench configured with neither calibration.field_ut nor a location.
    sessions.references = References(kept.gravity_ms2, None, None)
    try:
        with daemon.client() as client:
            devices = device_ids(client)
            before = client.get("/v1/sessions").json()
            answer = client.post("/v1/sessions", json=session_body(devices, "NOREF"))
            assert answer.status_code == 422, answer.text
            problem = answer.json()
            assert answer.headers["content-type"].startswith("application/problem+json")
            assert problem["code"] == "no-field-reference"
            for key in ("calibration.field_ut", "calibration.latitude_deg", "mag_reference"):
                assert key in problem["detail"]
            assert client.get("/v1/sessions").json() == before  # nothing was started
            assert all(d["session_id"] is None for d in client.get("/v1/devices").json())
    finally:
        sessions.references = kept


def test_an_estimated_reference_fits_the_field_magnitude_and_says_so(daemon: LiveDaemon) -> None:
    with daemon.client() as client:
        devices = device_ids(client)
        body = session_body(devices, "EST", mag_reference="estimated")
        answer = client.post("/v1/sessions", json=body)
        assert answer.status_code == 201, answer.text
        session_id = answer.json()["id"]
        read_events(client, session_id)
        session = client.get(f"/v1/sessions/{session_id}").json()
        truth = {t["device_id"]: t for t in client.get("/v1/simulation/devices").json()}
        documents = {
            d["serial"]: client.get(f"/v1/units/{d['serial']}/calibration").json()
            for d in session["devices"]
        }
    assert session["state"] == "completed", session["reason"]
    for device in session["devices"]:
        mag = next(r for r in device["results"] if r["sensor"] == "mag")
        assert SCALE_UNREFERENCED in mag["reasons"]
        accel = next(r for r in device["results"] if r["sensor"] == "accel")
        assert SCALE_UNREFERENCED not in accel["reasons"]
        t = truth[device["device_id"]]
        # Without a reference K is known up to one factor: the fit's K is the truth's
        # times a constant, and the offset b is the truth's.
        k = np.asarray(mag["K"])
        k_true = np.asarray(t["mag"]["K"])
        factor = float(np.linalg.det(k_true)) ** (-1.0 / 3.0)
        np.testing.assert_allclose(k, factor * k_true, atol=MAG_B_TOL / t["field_ut"])
        np.testing.assert_allclose(mag["b"], t["mag"]["b"], atol=MAG_B_TOL)
        # The magnitude the fit found is recorded, with the unit's calibration.
        entry = documents[device["serial"]]["sensors"]["mag"]
        recorded = entry["provenance"]["reference_magnitude"]
        assert recorded == pytest.approx(t["field_ut"] * factor, rel=MAG_B_TOL / t["field_ut"])
        assert SCALE_UNREFERENCED in entry["reasons"]
        assert math.isfinite(recorded)
