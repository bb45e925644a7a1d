"""Compressed raw-sample archives: exact round trip, cap refusal, no pickles."""

from __future__ import annotations

import numpy as np
import pytest

from icocal.store import (
    InvalidRecordError,
    RawArchiveRequest,
    RawArchiveTooLargeError,
    Registry,
    UnknownRawArchiveError,
    UnknownSessionError,
    UnknownUnitError,
)
from tests.store.factories import BENCH, FINGERPRINT, calibration, seed


def test_arrays_round_trip_exactly_and_compress(registry: Registry) -> None:
    seed(registry)
    device = registry.ensure_device(BENCH, "slot-0", "fp")
    session = registry.create_session(BENCH, {})
    rng = np.random.default_rng(5)
    # Raw counts from a 16-bit ADC: a realistic, compressible payload.
    arrays: dict[str, np.ndarray] = {
        "accel_counts": rng.integers(-200, 200, size=(4000, 3)).astype(np.int16) + 16384,
        "t": np.arange(4000) / 400.0,
        "temp": np.full(4000, 25.25),
    }
    info = registry.archive_raw(session.session_id, arrays, device_id=device.device_id)
    assert info.array_names == ("accel_counts", "t", "temp")
    assert info.raw_bytes == sum(a.nbytes for a in arrays.values())
    assert info.stored_bytes < info.raw_bytes
    loaded = registry.load_raw(info.archive_id)
    assert sorted(loaded) == sorted(arrays)
    for name, array in arrays.items():
        assert loaded[name].dtype == array.dtype and np.array_equal(loaded[name], array)
    assert registry.raw_archives(session.session_id) == [info]


def test_archive_over_the_cap_is_refused_whole(db_url: str) -> None:
    with Registry.open(db_url, raw_archive_cap_bytes=10_000) as registry:
        seed(registry)
        session = registry.create_session(BENCH, {})
        noise = np.random.default_rng(1).normal(size=(5000, 3))  # incompressible
        with pytest.raises(RawArchiveTooLargeError, match="over the cap of 10000 bytes") as info:
            registry.archive_raw(session.session_id, {"accel": noise})
        assert info.value.compressed_bytes > 10_000
        assert registry.raw_archives(session.session_id) == []


def test_bad_archives_are_refused(registry: Registry) -> None:
    seed(registry)
    session = registry.create_session(BENCH, {})
    with pytest.raises(InvalidRecordError, match="non-empty mapping"):
        registry.archive_raw(session.session_id, {})
    with pytest.raises(InvalidRecordError, match="dtype object"):
        registry.archive_raw(session.session_id, {"x": np.array([{"a": 1}], dtype=object)})
    with pytest.raises(InvalidRecordError, match="identifier"):
        registry.archive_raw(session.session_id, {"not a name": np.zeros(3)})
    with pytest.raises(UnknownRawArchiveError, match="12345"):
        registry.load_raw(12345)


def _fit_inputs(session_id: str, device_id: int) -> RawArchiveRequest:
    arrays = {"face_accel": np.arange(60.0).reshape(20, 3) / 7.0, "face_counts": np.full(20, 900.0)}
    settings = {"format": "test/1", "fit_job": {"sensors": ["accel"], "kappa": 2.0}}
    return RawArchiveRequest(session_id, device_id, "fit-inputs", arrays, settings)


def test_calibrations_and_their_fit_inputs_are_stored_together(registry: Registry) -> None:
    seed(registry)
    device = registry.ensure_device(BENCH, "slot-0", FINGERPRINT)
    session = registry.create_session(BENCH, {})
    sid = session.session_id
    record = calibration(f"{sid}/a", session_id=sid, device_id=device.device_id)
    archive = _fit_inputs(sid, device.device_id)
    [cid] = registry.store_calibrations([record], archive=archive)
    assert registry.get_calibration(cid).record == record
    found = registry.find_raw_archive(sid, device.device_id, "fit-inputs")
    assert found is not None and found.settings == archive.settings
    assert registry.raw_archives(sid) == [found]
    loaded = registry.load_raw(found.archive_id)
    for name, array in archive.arrays.items():
        assert loaded[name].dtype == array.dtype and np.array_equal(loaded[name], array)
    assert registry.find_raw_archive(sid, device.device_id, "other-label") is None
    with pytest.raises(UnknownSessionError, match="no-such-session"):
        registry.find_raw_archive("no-such-session", device.device_id, "fit-inputs")


def test_a_refused_write_stores_neither_calibrations_nor_archive(db_url: str) -> None:
    with Registry.open(db_url, raw_archive_cap_bytes=2_000) as registry:
        seed(registry)
        device = registry.ensure_device(BENCH, "slot-0", FINGERPRINT)
        sid = registry.create_session(BENCH, {}).session_id
        record = calibration(f"{sid}/a", session_id=sid, device_id=device.device_id)
        noise = np.random.default_rng(2).normal(size=(2000, 3))  # incompressible: over the cap
        big = RawArchiveRequest(sid, device.device_id, "fit-inputs", {"mag_samples": noise})
        with pytest.raises(RawArchiveTooLargeError):
            registry.store_calibrations([record], archive=big)
        assert registry.by_session(sid) == [] and registry.raw_archives(sid) == []
        # A calibration the registry refuses (unknown unit) takes its archive with it.
        stray = calibration(f"{sid}/b", serial="SN-UNKNOWN", session_id=sid)
        with pytest.raises(UnknownUnitError):
            registry.store_calibrations([record, stray], archive=_fit_inputs(sid, device.device_id))
        assert registry.by_session(sid) == [] and registry.raw_archives(sid) == []
