"""Compressed raw-sample archives: exact round trip, cap refusal, no pickles."""

from __future__ import annotations

import numpy as np
import pytest

from icocal.store import (
    InvalidRecordError,
    RawArchiveTooLargeError,
    Registry,
    UnknownRawArchiveError,
)
from tests.store.factories import BENCH, seed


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
