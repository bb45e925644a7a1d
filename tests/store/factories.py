"""Records for registry tests (also imported by the spawned worker processes)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from icocal.quality import FieldFitQuality, GyroBiasQuality, Quality
from icocal.store import CalibrationRecord, Provenance, Registry
from icocal.vocabulary import Sensor

T0 = datetime(2026, 3, 1, 8, 0, tzinfo=UTC)
BENCH = "bench-1"
FINGERPRINT = "mpu9255-0x68-whoami73"


def at(hours: float) -> datetime:
    return T0 + timedelta(hours=hours)


def provenance(bench_id: str = BENCH, fingerprint: str = FINGERPRINT) -> Provenance:
    return Provenance(
        software_version="0.1.0",
        bench_id=bench_id,
        fixture_id="ico-A",
        device_fingerprint=fingerprint,
        input_digest="ab" * 32,
        temp_min_c=24.5,
        temp_max_c=26.0,
        reference_magnitude=9.80665,
    )


def quality(sensor: Sensor = "accel") -> Quality:
    if sensor == "gyro":
        return GyroBiasQuality(
            faces=20,
            bias_rad_s=(-0.001, 0.002, -0.0005),
            face_scatter_rms_rad_s=0.0012,
            standard_errors=(0.0002, 0.0002, 0.0003),
        )
    return FieldFitQuality(
        sensor=sensor,
        model="diagonal",
        method="robust",
        reference=9.80665 if sensor == "accel" else 48.0,
        kappa=2.0,
        n_samples=20,
        residual_rms=0.0123,
        magnitude_error_rms_pct=0.13,
        magnitude_error_max_pct=0.31,
        outlier_fraction=0.0,
        effective_sample_count=19.6,
        condition_number=None,  # a number the fit could not compute
        standard_errors={
            "s_x": 1e-4,
            "s_y": 1e-4,
            "s_z": 2e-4,
            "b_x": 0.01,
            "b_y": 0.01,
            "b_z": None,
        },
        outer_iterations=3,
        lm_iterations=11,
        weights_settled=True,
    )


def calibration(
    key: str,
    serial: str = "SN-1",
    *,
    sensor: Sensor = "accel",
    hours: float = 0.0,
    accepted: bool = True,
    scale: float = 1.01,
    session_id: str | None = None,
    device_id: int | None = None,
    bench_id: str = BENCH,
) -> CalibrationRecord:
    return CalibrationRecord(
        idempotency_key=key,
        serial=serial,
        sensor=sensor,
        model="diagonal",
        K=((scale, 0.0, 0.0), (0.0, 0.998, 0.0), (0.0, 0.0, 1.003)),
        b=(0.012, -0.034, 0.101),
        gyro_bias=(0.001, -0.002, 0.0005) if sensor == "gyro" else None,
        accepted=accepted,
        reasons=() if accepted else ("residual_too_large",),
        quality=quality(sensor),
        provenance=provenance(bench_id),
        calibrated_at=at(hours),
        session_id=session_id,
        device_id=device_id,
    )


def seed(registry: Registry, serials: tuple[str, ...] = ("SN-1",)) -> None:
    registry.ensure_bench(BENCH, "test bench")
    for serial in serials:
        registry.ensure_unit(serial)
