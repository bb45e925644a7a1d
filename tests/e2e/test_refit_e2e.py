"""Refits of a stored session, on a simulated bench through real HTTP and the command line.

A session calibrates two units with every sensor and archives each device's fit inputs.
Re-fitting every unit of it with the same code, through `POST /v1/units/{serial}/refit`
and through `icocal refit` on the registry file, must give the session's parameters
again (to 1e-9; the inputs are archived bit for bit) as new calibrations that name this
version and the source session, and become current. Refused refits (no archive, an old
session, bad names, a reader's token) store nothing.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

import httpx
import numpy as np
import pytest

from icocal import __version__
from icocal.cli import main as icocal_main
from icocal.daemon.fit_archive import LABEL, floats_per_face, raw_bytes_bound
from icocal.hardware import DriverConfig
from icocal.quality import FitFailure
from icocal.segmentation import SegmenterConfig
from icocal.store import CalibrationRecord, Provenance, Registry
from tests.e2e.harness import HOLD_S, TERMINAL, LiveDaemon, device_ids, live_daemon, wait_for

TOKENS = {"admin": "icocal_refit-admin", "reader": "icocal_refit-reader"}
SERIALS = ("REFIT-0", "REFIT-1")
TOLERANCE = 1e-9


@pytest.fixture(scope="module")
def daemon() -> Iterator[LiveDaemon]:
    entries = [
        {"name": f"e2e-{s}", "sha256": hashlib.sha256(t.encode()).hexdigest(), "scopes": [s]}
        for s, t in TOKENS.items()
    ]
    with live_daemon(2, auth={"tokens": entries}) as d:
        yield d


def _admin(daemon: LiveDaemon) -> httpx.Client:
    return daemon.client(TOKENS["admin"])


def _registry(daemon: LiveDaemon) -> Registry:
    return Registry.open(daemon.app.state.icocal.settings.store.url)


def _run(client: httpx.Client, devices: dict[str, str], **extra: Any) -> dict[str, Any]:
    body = {
        "devices": [{"device_id": d, "serial": s} for d, s in devices.items()],
        "hold_s": HOLD_S,
        **extra,
    }
    response = client.post("/v1/sessions", json=body)
    assert response.status_code == 201, response.text
    return wait_for(client, response.json()["id"], TERMINAL, timeout_s=240.0)


@pytest.fixture(scope="module")
def session(daemon: LiveDaemon) -> dict[str, Any]:
    """One completed session of both units with accel, gyro and mag."""
    with _admin(daemon) as admin:
        devices = device_ids(admin)
        done = _run(admin, dict(zip(devices, SERIALS, strict=True)))
    assert done["state"] == "completed", done
    assert all(d["state"] == "done" for d in done["devices"]), done["devices"]
    return done


def _originals(session: dict[str, Any], serial: str) -> dict[str, dict[str, Any]]:
    run = next(d for d in session["devices"] if d["serial"] == serial)
    return {r["sensor"]: r for r in run["results"]}


def _problem(response: httpx.Response, status: int, code: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    body: dict[str, Any] = response.json()
    assert body["code"] == code, body
    return body


def _assert_reproduced(original: dict[str, Any], K: Any, b: Any) -> None:
    assert original["K"] is not None and K is not None
    np.testing.assert_allclose(np.array(K), np.array(original["K"]), rtol=0, atol=TOLERANCE)
    np.testing.assert_allclose(np.array(b), np.array(original["b"]), rtol=0, atol=TOLERANCE)


def _stored(daemon: LiveDaemon) -> dict[str, Any]:
    """Everything a refused refit must leave as it was."""
    with _registry(daemon) as registry:
        return {
            serial: [(c.calibration_id, c.record, c.retired) for c in registry.history(serial)]
            for serial in registry.unit_serials()
        }


def test_the_session_archived_each_devices_fit_inputs(
    daemon: LiveDaemon, session: dict[str, Any]
) -> None:
    with _registry(daemon) as registry:
        archives = registry.raw_archives(session["id"])
        loaded = [registry.load_raw(a.archive_id) for a in archives]
    assert len(archives) == len(SERIALS)
    assert len({a.device_id for a in archives}) == len(SERIALS)
    for archive in archives:
        assert archive.label == LABEL
        for name in ("face_accel", "face_counts", "face_gyro", "mag_samples", "face_temp_c"):
            assert name in archive.array_names
        assert archive.settings is not None
        assert archive.settings["fit_job"]["sensors"] == ["accel", "gyro", "mag"]
        assert 0 < archive.stored_bytes < archive.raw_bytes
    for archive, arrays in zip(archives, loaded, strict=True):
        # Every face at most once and the magnetometer reservoir at most full.
        assert archive.raw_bytes <= raw_bytes_bound(
            SegmenterConfig(), floats_per_face(arrays), DriverConfig().rate_hz
        )


def test_refit_of_every_unit_through_the_api_reproduces_its_parameters(
    daemon: LiveDaemon, session: dict[str, Any]
) -> None:
    with _admin(daemon) as admin:
        for serial in SERIALS:
            originals = _originals(session, serial)
            answer = admin.post(f"/v1/units/{serial}/refit", json={"session_id": session["id"]})
            assert answer.status_code == 200, answer.text
            refit = answer.json()
            assert (refit["stored"], refit["current"]) == (True, True)
            assert refit["software_version"] == __version__
            assert sorted(r["sensor"] for r in refit["results"]) == sorted(originals)
            for result in refit["results"]:
                original = originals[result["sensor"]]
                _assert_reproduced(original, result["K"], result["b"])
                assert (result["accepted"], result["reasons"]) == (
                    original["accepted"],
                    original["reasons"],
                )
                assert result["calibration_id"] != original["calibration_id"]
                assert refit["largest_change"][result["sensor"]] <= TOLERANCE
            new_ids = {r["sensor"]: r["calibration_id"] for r in refit["results"]}
            # The refit is what the line now fetches, and its provenance says what it is.
            doc = admin.get(f"/v1/units/{serial}/calibration").json()
            assert doc["session_id"] == session["id"]
            for sensor, entry in doc["sensors"].items():
                assert entry["calibration_id"] == new_ids[sensor]
            history = {
                c["calibration_id"]: c for c in admin.get(f"/v1/units/{serial}/calibrations").json()
            }
            for sensor, cid in new_ids.items():
                provenance = history[cid]["provenance"]
                assert provenance["software_version"] == __version__
                assert provenance["source_session_id"] == session["id"]
                before = history[originals[sensor]["calibration_id"]]["provenance"]
                assert before["source_session_id"] is None
                # The very same inputs: the digest over the archived arrays is unchanged.
                assert provenance["input_digest"] == before["input_digest"]


def test_refit_of_every_unit_through_the_command_line_reproduces_its_parameters(
    daemon: LiveDaemon, session: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    url = daemon.app.state.icocal.settings.store.url
    with _registry(daemon) as registry:
        before = {s: {c.calibration_id for c in registry.history(s)} for s in SERIALS}
    assert icocal_main(["refit", "--db", url, "--session", session["id"]]) == 0
    out = capsys.readouterr().out
    assert out.count(" stored ") == len(SERIALS), out
    with _registry(daemon) as registry:
        for serial in SERIALS:
            originals = _originals(session, serial)
            new = [c for c in registry.history(serial) if c.calibration_id not in before[serial]]
            assert sorted(c.sensor for c in new) == sorted(originals)
            current = registry.current_calibration(serial)
            for stored in new:
                assert current.calibrations[stored.sensor].calibration_id == stored.calibration_id
                assert stored.record.provenance.source_session_id == session["id"]
                assert stored.record.provenance.software_version == __version__
                original = originals[stored.sensor]
                _assert_reproduced(original, stored.record.K, stored.record.b)
    # --all refits every unit's current session: here the same two.
    assert icocal_main(["refit", "--db", url, "--all", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.count(" dry-run ") == len(SERIALS), out


def test_refused_refits_have_their_own_codes_and_change_nothing(
    daemon: LiveDaemon, session: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    # A unit calibrated before sessions archived their inputs: a record, no archive.
    with _registry(daemon) as registry:
        bench = daemon.app.state.icocal.settings.bench_id
        legacy = registry.create_session(bench, {})
        registry.ensure_unit("LEGACY-1")
        device = registry.ensure_device(bench, "legacy-slot", "legacy-fp")
        registry.store_calibration(_legacy_record(legacy.session_id, device.device_id, bench))
    stored = _stored(daemon)
    with _admin(daemon) as admin:
        _problem(admin.post("/v1/units/LEGACY-1/refit"), 409, "no-raw-archive")
        _problem(admin.post("/v1/units/NO-SUCH-UNIT/refit"), 404, "unit-not-found")
        _problem(admin.post("/v1/units/-bad-serial/refit"), 422, "invalid-serial")
        unknown = {"session_id": "no-such-session"}
        _problem(admin.post("/v1/units/REFIT-0/refit", json=unknown), 404, "session-not-found")
        other = {"session_id": legacy.session_id}
        _problem(admin.post("/v1/units/REFIT-0/refit", json=other), 404, "no-calibration")
        typo = {"sesion_id": session["id"]}
        _problem(admin.post("/v1/units/REFIT-0/refit", json=typo), 422, "validation-failed")
    with daemon.client(TOKENS["reader"]) as reader:
        _problem(reader.post("/v1/units/REFIT-0/refit"), 403, "forbidden")
    url = daemon.app.state.icocal.settings.store.url
    assert icocal_main(["refit", "--db", url, "--serial", "LEGACY-1"]) == 1
    assert "no-raw-archive" in capsys.readouterr().out
    assert icocal_main(["refit", "--db", url, "--session", "no-such-session"]) == 2
    assert "no-such-session" in capsys.readouterr().err
    assert _stored(daemon) == stored


def _legacy_record(session_id: str, device_id: int, bench: str) -> CalibrationRecord:
    return CalibrationRecord(
        idempotency_key=f"{session_id}/legacy/gyro",
        serial="LEGACY-1",
        sensor="gyro",
        model="bias",
        K=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
        b=(0.01, -0.02, 0.003),
        accepted=False,
        reasons=("residual_too_high",),
        quality=FitFailure(error="stored before archives"),
        provenance=Provenance(
            software_version="0.0.1",
            bench_id=bench,
            fixture_id="default",
            device_fingerprint="legacy-fp",
            input_digest="0" * 64,
        ),
        calibrated_at=datetime.now(UTC),
        session_id=session_id,
        device_id=device_id,
    )


def test_an_old_session_is_refitted_only_as_a_dry_run(
    daemon: LiveDaemon, session: dict[str, Any]
) -> None:
    """After a newer session of REFIT-0, storing a refit of the old one would make it
    current over the newer one: refused; a dry run computes it and stores nothing."""
    with _admin(daemon) as admin:
        first = device_ids(admin)[0]
        newer = _run(admin, {first: "REFIT-0"}, sensors=["accel", "gyro"], faces_required=5)
        assert newer["state"] in ("completed", "failed"), newer
        stored = _stored(daemon)
        old = {"session_id": session["id"]}
        body = _problem(admin.post("/v1/units/REFIT-0/refit", json=old), 409, "refit-not-current")
        assert (body["session_id"], body["current_session_id"]) == (session["id"], newer["id"])
        answer = admin.post("/v1/units/REFIT-0/refit", json={**old, "dry_run": True})
        assert answer.status_code == 200, answer.text
        dry = answer.json()
        assert (dry["stored"], dry["current"]) == (False, False)
        originals = _originals(session, "REFIT-0")
        for result in dry["results"]:
            assert result["calibration_id"] is None
            _assert_reproduced(originals[result["sensor"]], result["K"], result["b"])
        assert _stored(daemon) == stored
        # The newer session's own refit is stored, and current.
        answer = admin.post("/v1/units/REFIT-0/refit")
        assert answer.status_code == 200, answer.text
        assert answer.json()["session_id"] == newer["id"]
        # Five faces leave the accelerometer undetermined: the line's fetch refuses it
        # (409) or serves it, but either way names the newer session, not the old one.
        fetched = admin.get("/v1/units/REFIT-0/calibration")
        assert fetched.status_code in (200, 409), fetched.text
        assert fetched.json()["session_id"] == newer["id"]
