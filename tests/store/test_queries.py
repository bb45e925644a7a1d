"""The queries the API serves: latest accepted per sensor, history, by session."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sqlalchemy as sa
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from icocal.quality import (
    FieldFitQuality,
    FitFailure,
    GyroBiasQuality,
    quality_from_json,
    quality_json,
)
from icocal.store import (
    Registry,
    UnknownSessionError,
    UnknownUnitError,
    as_matrix3,
    as_vector3,
    schema,
)
from tests.store.factories import BENCH, calibration, seed


def test_latest_accepted_ignores_rejected_and_orders_by_calibration_time(
    registry: Registry,
) -> None:
    seed(registry)
    # Stored out of time order on purpose: calibrated_at decides, not insertion order.
    newer = registry.store_calibration(calibration("b", hours=2, scale=1.02))
    older = registry.store_calibration(calibration("a", hours=1, scale=1.01))
    registry.store_calibration(calibration("c", hours=3, accepted=False))
    found = registry.latest_accepted_all("SN-1")
    assert sorted(found) == ["accel"]  # no mag stored
    latest = found["accel"]
    assert latest.calibration_id == newer != older
    assert latest.record == calibration("b", hours=2, scale=1.02)
    assert np.array_equal(latest.record.k_matrix(), np.diag([1.02, 0.998, 1.003]))


def test_latest_accepted_all_gives_one_per_sensor(registry: Registry) -> None:
    seed(registry)
    registry.store_calibration(calibration("acc1", sensor="accel", hours=1))
    registry.store_calibration(calibration("acc2", sensor="accel", hours=2))
    gyro = registry.store_calibration(calibration("gyr", sensor="gyro", hours=1))
    registry.store_calibration(calibration("mag", sensor="mag", hours=1, accepted=False))
    found = registry.latest_accepted_all("SN-1")
    assert sorted(found) == ["accel", "gyro"]
    assert found["accel"].record.idempotency_key == "acc2"
    assert found["gyro"].calibration_id == gyro
    assert found["gyro"].record.gyro_bias == (0.001, -0.002, 0.0005)


def test_each_quality_shape_reads_back_as_the_record_stored(registry: Registry) -> None:
    seed(registry)
    failed = dataclasses.replace(
        calibration("failed", sensor="mag", accepted=False), quality=FitFailure(error="no fit")
    )
    records = [calibration("a", sensor="accel"), calibration("g", sensor="gyro"), failed]
    for record in records:
        registry.store_calibration(record)
    assert [c.record for c in registry.history("SN-1")] == records
    assert [type(r.quality) for r in records] == [FieldFitQuality, GyroBiasQuality, FitFailure]


def test_history_lists_everything_oldest_first_and_filters_by_sensor(registry: Registry) -> None:
    seed(registry, ("SN-1", "SN-2"))
    registry.store_calibration(calibration("m", sensor="mag", hours=5))
    registry.store_calibration(calibration("a2", hours=4, accepted=False))
    registry.store_calibration(calibration("a1", hours=1))
    registry.store_calibration(calibration("other", serial="SN-2", hours=2))
    keys = [c.record.idempotency_key for c in registry.history("SN-1")]
    assert keys == ["a1", "a2", "m"]
    assert [c.record.idempotency_key for c in registry.history("SN-1", sensor="mag")] == ["m"]
    assert [c.serial for c in registry.history("SN-2")] == ["SN-2"]


def test_by_session_returns_only_that_sessions_calibrations(registry: Registry) -> None:
    seed(registry, ("SN-1", "SN-2"))
    s1 = registry.create_session(BENCH, {"face_hold_s": 10})
    s2 = registry.create_session(BENCH, {"face_hold_s": 5})
    registry.store_calibration(calibration("x", session_id=s1.session_id))
    registry.store_calibration(calibration("y", serial="SN-2", session_id=s1.session_id))
    registry.store_calibration(calibration("z", session_id=s2.session_id, hours=1))
    assert [c.record.idempotency_key for c in registry.by_session(s1.session_id)] == ["x", "y"]
    assert [c.record.idempotency_key for c in registry.by_session(s2.session_id)] == ["z"]
    with pytest.raises(UnknownSessionError, match="no-such"):
        registry.by_session("no-such")


def test_unit_queries_on_an_unknown_serial_name_it(registry: Registry) -> None:
    seed(registry)
    for query in (
        lambda: registry.latest_accepted_all("SN-404"),
        lambda: registry.history("SN-404"),
    ):
        with pytest.raises(UnknownUnitError, match="SN-404"):
            query()


def test_get_calibration_round_trips_provenance(registry: Registry) -> None:
    seed(registry)
    device = registry.ensure_device(BENCH, "slot-0", "mpu9255-0x68-whoami73")
    record = calibration("p", device_id=device.device_id)
    stored = registry.get_calibration(registry.store_calibration(record))
    assert stored.record == record
    assert stored.record.provenance.reference_magnitude == 9.80665
    assert stored.record.provenance.temp_min_c == 24.5
    assert stored.stored_at.tzinfo is not None


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(k=st.lists(finite, min_size=9, max_size=9), b=st.lists(finite, min_size=3, max_size=3))
def test_parameters_come_back_bit_for_bit(
    registry: Registry, k: list[float], b: list[float]
) -> None:
    # The fixture's database is shared by all examples (fine: each example gets its own key).
    seed(registry)
    key = f"h{len(registry.history('SN-1'))}"
    record = dataclasses.replace(
        calibration(key), K=as_matrix3(np.reshape(k, (3, 3))), b=as_vector3(b)
    )
    stored = registry.get_calibration(registry.store_calibration(record))
    assert stored.record.K == record.K and stored.record.b == record.b


def test_a_row_with_quality_keys_from_a_newer_version_still_reads(registry: Registry) -> None:
    # Benches of several versions share one PostgreSQL registry: a key a newer icocal
    # adds to a stored quality report must not break an older bench's unit history.
    seed(registry)
    stored_id = registry.store_calibration(calibration("newer", sensor="accel", hours=1))
    row_quality = registry.get_calibration(stored_id).record.quality
    extended = {**quality_json(row_quality), "added_by_a_later_version": 1.5}
    with registry._write() as connection:
        connection.execute(
            sa.update(schema.calibrations)
            .where(schema.calibrations.c.calibration_id == stored_id)
            .values(quality=extended)
        )
    [read] = registry.history("SN-1")
    assert read.record.quality == row_quality
    # Writes stay strict: the same unknown key is refused when a record is built.
    with pytest.raises(ValueError, match="added_by_a_later_version"):
        quality_from_json(extended)
