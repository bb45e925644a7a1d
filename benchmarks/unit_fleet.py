"""A registry holding many calibrated units, as a production line's daemon would leave it.

Used by benchmarks/api_benchmark.py. Each unit gets one session of 8 devices' worth of
records for accel, gyro and mag, with the quality reports a real fit job produces
(per-face table, per-direction-cell table, held-out validation), the provenance the
daemon writes (acquisition setup, mounting, temperatures) and a chip binding, so a
fetched document is the size and shape a line fetches. The fits are real: a few
synthetic devices are fitted with `run_fit_job` and their outcomes reused, because
fitting 400 magnetometers would take longer than the benchmark itself.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np

from icocal import __version__
from icocal.calibration import SensorModel
from icocal.calibration.synthetic import face_means_set, random_model, sphere_set
from icocal.daemon.acquisition_facts import (
    AK8963_RANGE_UT,
    ASA_APPLIED,
    AXIS_FRAME,
    remap_text,
)
from icocal.daemon.fitjob import FitJob, SensorOutcome, run_fit_job
from icocal.geometry import Icosahedron
from icocal.hardware.config import DLPF_BANDWIDTH_HZ
from icocal.hardware.registers import AK_RATE_HZ
from icocal.store import (
    AcquisitionSetup,
    CalibrationRecord,
    ChipIdentity,
    Provenance,
    Registry,
    UnitAssignment,
    as_matrix3,
    as_vector3,
)
from icocal.units import STANDARD_GRAVITY

BENCH_ID = "benchmark"
FIELD_UT = 47.4  # a mid-latitude geomagnetic field, as the simulator uses
TEMPLATES = 4  # distinct fitted devices whose outcomes the units share
SLOTS = 8  # units per stored session, as on an 8-device bench
# The daemon's defaults (hardware.config): +-2 g, +-250 dps, DLPF setting 3, 500 Hz.
ACQUISITION = AcquisitionSetup(
    axis_frame=AXIS_FRAME,
    mag_remap=remap_text(),
    mag_asa_applied=ASA_APPLIED,
    accel_range_g=2,
    gyro_range_dps=250,
    mag_range_ut=AK8963_RANGE_UT,
    dlpf_bandwidth_hz=DLPF_BANDWIDTH_HZ[3],
    sample_rate_hz=500.0,
    mag_rate_hz=AK_RATE_HZ,
)


def unit_serials(count: int) -> list[str]:
    return [f"BENCH-{i:04d}" for i in range(1, count + 1)]


def _fit_job(rng: np.random.Generator) -> FitJob:
    """One synthetic MPU-9255: scales within 3 %, axes within half a degree, 3000 mag samples."""
    k = np.eye(3) + np.diag(rng.uniform(-0.03, 0.03, 3))
    k[0, 1] = k[1, 0] = 0.004
    k[1, 2] = k[2, 1] = -0.006
    accel = SensorModel(k, rng.uniform(-0.3, 0.3, 3), "full")
    faces = face_means_set(accel, STANDARD_GRAVITY, Icosahedron().normals, 2e-4, rng)
    mag = sphere_set(
        random_model(rng, "full", FIELD_UT, bias_fraction=0.3), FIELD_UT, 3000, 0.3, rng
    )
    return FitJob(
        device_id="i2c-1/0x68",
        sensors=("accel", "gyro", "mag"),
        face_numbers=np.arange(1.0, 21.0),
        face_accel=faces.raw,
        face_counts=np.full(20, 1000.0),
        face_gyro=np.array([0.01, -0.02, 0.005]) + rng.normal(0.0, 1e-4, (20, 3)),
        mag_samples=mag.raw,
        accel_reference=STANDARD_GRAVITY,
        mag_reference=FIELD_UT,
        mag_coverage=0.95,
        faces_required=20,
        mag_coverage_required=0.8,
    )


def fitted_templates(count: int = TEMPLATES) -> list[tuple[str, list[SensorOutcome]]]:
    rng = np.random.default_rng(15)
    jobs = [_fit_job(rng) for _ in range(count)]
    return [(job.digest(), run_fit_job(job)) for job in jobs]


def _records(
    serial: str,
    *,
    session_id: str,
    device_id: int,
    fingerprint: str,
    template: tuple[str, list[SensorOutcome]],
    when: datetime,
) -> list[CalibrationRecord]:
    digest, outcomes = template
    gyro = next(o for o in outcomes if o.sensor == "gyro")
    assert gyro.b is not None
    return [
        CalibrationRecord(
            idempotency_key=f"{session_id}/{device_id}/{o.sensor}",
            serial=serial,
            sensor=o.sensor,
            model=o.model,
            K=as_matrix3(o.K if o.K is not None else np.eye(3)),
            b=as_vector3(o.b if o.b is not None else np.zeros(3)),
            accepted=o.accepted,
            reasons=o.reasons,
            quality=o.quality,
            provenance=Provenance(
                software_version=__version__,
                bench_id=BENCH_ID,
                fixture_id="default",
                device_fingerprint=fingerprint,
                input_digest=digest,
                temp_min_c=24.8,
                temp_max_c=26.1,
                reference_magnitude={"accel": STANDARD_GRAVITY, "mag": FIELD_UT}.get(o.sensor),
                mounting=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
                acquisition=ACQUISITION,
            ),
            calibrated_at=when,
            session_id=session_id,
            device_id=device_id,
            gyro_bias=as_vector3(-gyro.b),
        )
        for o in outcomes
    ]


def seed_registry(url: str, serials: list[str]) -> None:
    """Store every serial's calibration: sessions of `SLOTS` units, one transaction per unit."""
    templates = fitted_templates()
    with Registry.open(url) as registry:
        registry.ensure_bench(BENCH_ID)
        start = datetime.now(UTC) - timedelta(days=1)
        for first in range(0, len(serials), SLOTS):
            batch = serials[first : first + SLOTS]
            chips = {s: f"bench-chip-{s}" for s in batch}
            slots = {s: f"i2c-1/0x{0x68 + i % 2:02x}/mux{i // 2}" for i, s in enumerate(batch)}
            session = registry.create_session(
                BENCH_ID,
                {"benchmark": True},
                session_id=f"bench-session-{first // SLOTS:04d}",
                assignments=[
                    UnitAssignment(s, slots[s], ChipIdentity(0x73, chips[s])) for s in batch
                ],
            )
            for i, serial in enumerate(batch):
                device = registry.ensure_device(BENCH_ID, slots[serial], chips[serial])
                when = start + timedelta(seconds=first + i)
                records = _records(
                    serial,
                    session_id=session.session_id,
                    device_id=device.device_id,
                    fingerprint=chips[serial],
                    template=templates[(first + i) % len(templates)],
                    when=when,
                )
                registry.store_calibrations(records)
