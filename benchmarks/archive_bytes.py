"""Bytes the raw archive of fit inputs adds to the registry per session, measured.

Runs `icocal serve --simulate N` (N = 1 and 8) on a temporary state directory, one
20-face session with accel, gyro and mag, then reads what the registry stored: per
device the archive's raw and compressed bytes, faces and magnetometer samples kept,
against the named baseline of the same session's calibration rows (their JSON
content, what a session stored before archives), and against the bound by
construction (daemon/fit_archive.raw_bytes_bound: every face, a full magnetometer
reservoir).

    PYTHONPATH=service:. python benchmarks/archive_bytes.py [--devices 1 8] [--speed 20]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import httpx

from benchmarks.daemon_process import running_daemon
from benchmarks.machine import describe
from icocal.daemon.fit_archive import floats_per_face, raw_bytes_bound
from icocal.hardware import DriverConfig
from icocal.segmentation import SegmenterConfig
from icocal.store import Registry
from icocal.store.raw_archive import DEFAULT_CAP_BYTES


@contextlib.contextmanager
def daemon(state_dir: Path, devices: int, speed: float) -> Iterator[str]:
    with running_daemon(state_dir, ["--simulate", str(devices), "--speed", str(speed)]) as (
        url,
        _,
    ):
        yield url


def run_session(url: str) -> str:
    devices = [d["id"] for d in httpx.get(f"{url}/v1/devices", timeout=10).json()]
    body = {
        "devices": [{"device_id": d, "serial": f"BYTES-{i}"} for i, d in enumerate(devices)],
        "sensors": ["accel", "gyro", "mag"],
        "faces_required": 20,
    }
    response = httpx.post(f"{url}/v1/sessions", json=body, timeout=30)
    response.raise_for_status()
    session_id: str = response.json()["id"]
    deadline = time.monotonic() + 900
    while True:
        state = httpx.get(f"{url}/v1/sessions/{session_id}", timeout=10).json()
        if state["state"] in ("completed", "failed", "cancelled", "interrupted"):
            if state["state"] != "completed":
                raise RuntimeError(f"session ended {state['state']}: {state['reason']}")
            return session_id
        if time.monotonic() > deadline:
            raise RuntimeError("session did not finish within 900 s")
        time.sleep(0.5)


def measure(devices: int, speed: float) -> dict[str, float]:
    with tempfile.TemporaryDirectory(prefix="icocal-bytes-") as tmp:
        with daemon(Path(tmp), devices, speed) as url:
            session_id = run_session(url)
        with Registry.open(f"sqlite:///{Path(tmp) / 'registry.sqlite3'}") as registry:
            archives = registry.raw_archives(session_id)
            loaded = [registry.load_raw(a.archive_id) for a in archives]
            rows = registry.by_session(session_id)
    assert len(archives) == devices, f"{len(archives)} archives for {devices} devices"
    calibration_bytes = sum(len(json.dumps(c.record.content())) for c in rows)
    stored = sum(a.stored_bytes for a in archives)
    bound = max(
        raw_bytes_bound(SegmenterConfig(), floats_per_face(a), DriverConfig().rate_hz)
        for a in loaded
    )
    return {
        "devices": devices,
        "faces": max(len(a["face_numbers"]) for a in loaded),
        "mag": max(len(a["mag_samples"]) for a in loaded),
        "raw_per_device": max(a.raw_bytes for a in archives),
        "stored_per_device": max(a.stored_bytes for a in archives),
        "stored_session": stored,
        "calibration_rows": calibration_bytes,
        "bound_per_device": bound,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--speed", type=float, default=20.0)
    args = parser.parse_args()
    print(f"# {describe()}; load {os.getloadavg()[0]:.2f}; {datetime.now(UTC):%Y-%m-%d %H:%M} UTC")
    print(f"# registry cap per archive: {DEFAULT_CAP_BYTES} bytes compressed")
    header = (
        f"{'devices':>7} {'faces':>5} {'mag kept':>8} {'raw B/dev':>10} {'stored B/dev':>12} "
        f"{'stored B/session':>16} {'calib rows B':>12} {'x calib rows':>12} {'bound B/dev':>11}"
    )
    print(header)
    for devices in args.devices:
        m = measure(devices, args.speed)
        print(
            f"{m['devices']:>7} {m['faces']:>5} {m['mag']:>8} {m['raw_per_device']:>10} "
            f"{m['stored_per_device']:>12} {m['stored_session']:>16} "
            f"{m['calibration_rows']:>12} {m['stored_session'] / m['calibration_rows']:>12.2f} "
            f"{m['bound_per_device']:>11}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
