"""icocal-ctl's commands as subprocesses against the shared simulated daemon."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from icocal_client import Client
from tests.clients.helpers import CuttingRelay, Daemon, ctl, free_port, json_lines


def test_devices_and_info(daemon: Daemon, device_ids: list[str]) -> None:
    out = ctl(daemon.url, "devices", "--json")
    assert out.returncode == 0, out.stderr
    assert [d["id"] for d in json.loads(out.stdout)] == device_ids
    table = ctl(daemon.url, "devices")
    assert table.returncode == 0 and all(d in table.stdout for d in device_ids)
    info = ctl(None, "--url", daemon.url, "info", "--json")
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout)["info"]["simulation"]["devices"] == 4


def test_start_watch_results_fetch_history(
    daemon: Daemon, device_ids: list[str], tmp_path: Path
) -> None:
    dev_a, dev_b = device_ids[0], device_ids[1]
    start = ctl(
        daemon.url,
        "start",
        "--device", f"{dev_a}=CTL-0001", "--device", f"{dev_b}=CTL-0002",
        "--sensors", "accel,gyro", "--faces", "12", "--hold", "0.5",
    )  # fmt: skip
    assert start.returncode == 0, start.stderr
    session_id = start.stdout.strip()
    assert len(session_id) == 32

    busy = ctl(daemon.url, "start", "--device", f"{dev_a}=CTL-BUSY")
    assert busy.returncode == 7 and "device-busy" in busy.stderr

    watch = ctl(daemon.url, "watch", session_id, "--json")
    assert watch.returncode == 0, watch.stderr
    lines = json_lines(watch.stdout)
    assert lines[-1]["type"] == "session"
    final = lines[-1]["data"]
    assert isinstance(final, dict) and final["state"] == "completed"
    events = lines[:-1]
    assert [e["id"] for e in events] == list(range(1, len(events) + 1))
    assert sum(e["type"] == "face" for e in events) == 24

    results = ctl(daemon.url, "results", session_id, "--json")
    assert results.returncode == 0
    assert all(r["accepted"] for d in json.loads(results.stdout)["devices"] for r in d["results"])
    # Each accelerometer result carries the held-out error and the paper's per-face table.
    for dev in json.loads(results.stdout)["devices"]:
        (accel_q,) = [r["quality"] for r in dev["results"] if r["sensor"] == "accel"]
        assert accel_q["validation_scheme"] == "leave-one-out"
        assert 0.0 < accel_q["validation_error_rms_pct"] < 0.5
        assert len({row["face"] for row in accel_q["faces"]}) == 12
    human = ctl(daemon.url, "results", session_id)
    assert human.returncode == 0 and "All units passed." in human.stdout
    assert human.stdout.count("accepted") == 4
    assert human.stdout.count("|g| per face") == 2 and "err % after" in human.stdout
    # A short session with 12 faces shows no coefficient (too narrow a span, or too few
    # faces for its 3 extra parameters): each unit says so, with its range and the reason.
    assert human.stdout.count("accel temperature") == 2, human.stdout
    assert human.stdout.count("coefficient not observable: ") == 2, human.stdout

    # Replaying a finished session through the live display ends with its results.
    live = ctl(daemon.url, "watch", session_id, "--no-bell")
    assert live.returncode == 0 and "faces 12/12" in live.stdout and "CTL-0002" in live.stdout

    with Client(daemon.url) as client:
        accel = next(
            r for r in client.session(session_id).devices[0].results if r.sensor == "accel"
        )
    for fmt in ("json", "yaml", "c"):
        path = tmp_path / f"unit.{fmt}"
        fetched = ctl(daemon.url, "fetch", "CTL-0001", "--format", fmt, "--output", str(path))
        assert fetched.returncode == 0, fetched.stderr
        text = path.read_text()
        if fmt == "json":
            assert json.loads(text)["sensors"]["accel"]["K"] == accel.K
        elif fmt == "yaml":
            assert yaml.safe_load(text)["sensors"]["accel"]["b"] == accel.b
        else:
            assert "#ifndef ICOCAL_CTL_0001_H" in text and "icocal_CTL_0001_gyro_offset" in text
    to_stdout = ctl(daemon.url, "fetch", "CTL-0002")
    assert to_stdout.returncode == 0 and json.loads(to_stdout.stdout)["serial"] == "CTL-0002"

    history = ctl(daemon.url, "history", "CTL-0001", "--json")
    assert history.returncode == 0
    assert [c["sensor"] for c in json.loads(history.stdout)] == ["accel", "gyro"]
    assert "CTL-0001" in ctl(daemon.url, "history", "CTL-0001").stdout


def test_failed_verdict_exits_four(daemon: Daemon, device_ids: list[str]) -> None:
    # Five faces cannot determine a 9-parameter accelerometer model: a rejected verdict.
    # (About 3 s at speed 10, so the watch below joins while the session still runs.)
    start = ctl(
        daemon.url, "start", "--device", f"{device_ids[2]}=CTL-FAIL", "--sensors", "accel",
        "--faces", "5", "--hold", "3",
    )  # fmt: skip
    assert start.returncode == 0, start.stderr
    session_id = start.stdout.strip()
    # Watched through a relay that breaks every event stream: the display falls back to
    # polling and still ends with the verdicts.
    relay = CuttingRelay(int(daemon.url.rsplit(":", 1)[1]), cuts=100, cut_after=0)
    try:
        polled = ctl(relay.url, "watch", session_id, "--no-bell")
    finally:
        relay.close()
    assert relay.cut_count == 3  # the first try and two reconnects
    assert polled.returncode == 4, polled.stderr
    assert "polling" in polled.stdout and "REJECTED" in polled.stdout

    again = ctl(daemon.url, "results", session_id, "--json")
    assert again.returncode == 4
    (result,) = json.loads(again.stdout)["devices"][0]["results"]
    assert not result["accepted"] and result["reasons"]
    # The unit's latest (only) verdict is a failure: fetch says so, exits 4, writes nothing.
    fetched = ctl(daemon.url, "fetch", "CTL-FAIL")
    assert fetched.returncode == 4 and fetched.stdout == ""
    assert "latest-calibration-failed" in fetched.stderr and session_id in fetched.stderr
    # Nor is a mixed view made up of no accepted calibration at all.
    assert ctl(daemon.url, "fetch", "CTL-FAIL", "--mix").returncode == 3


def test_not_found_bad_input_cancel_and_unreachable(daemon: Daemon, device_ids: list[str]) -> None:
    missing = ctl(daemon.url, "fetch", "NO-SUCH-UNIT")
    assert missing.returncode == 3 and "NO-SUCH-UNIT" in missing.stderr
    assert ctl(daemon.url, "history", "NO-SUCH-UNIT").returncode == 3
    assert ctl(daemon.url, "results", "no-such-session").returncode == 3

    assert ctl(daemon.url, "start", "--device", "no-equals-sign").returncode == 2
    assert ctl(daemon.url, "start", "--device", "x=y", "--sensors", "baro").returncode == 2
    rejected = ctl(daemon.url, "start", "--device", f"{device_ids[3]}=S-1", "--faces", "0")
    assert rejected.returncode == 2 and "422" in rejected.stderr

    start = ctl(daemon.url, "start", "--device", f"{device_ids[3]}=CTL-CANCEL", "--hold", "2")
    assert start.returncode == 0
    session_id = start.stdout.strip()
    capture = ctl(daemon.url, "capture", session_id, "4")
    assert capture.returncode == 7  # auto mode: no declared captures
    cancel = ctl(daemon.url, "cancel", session_id, "--json")
    assert cancel.returncode == 0 and json.loads(cancel.stdout)["state"] == "cancelled"
    assert ctl(daemon.url, "cancel", session_id).returncode == 7
    assert ctl(daemon.url, "results", session_id).returncode == 4

    dead = ctl(f"http://127.0.0.1:{free_port()}", "devices")
    assert dead.returncode == 5 and "cannot reach" in dead.stderr
