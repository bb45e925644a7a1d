"""From one device's fit outcomes to the calibration records the registry stores.

One place for both the fits a session makes while it runs (sessions/fits.py) and the
refits of its archived inputs (refit.py), so a refit stores exactly what the session
would have stored with the same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

import numpy as np

from icocal import __version__
from icocal.calibration.unreferenced import (
    PLACEHOLDER_FIELD_UT,
    SCALE_UNREFERENCED,
    unreferenced_scale,
)
from icocal.daemon.fitjob import FitJob, SensorOutcome
from icocal.daemon.sessions.model import SensorResult
from icocal.store import (
    AcquisitionSetup,
    CalibrationRecord,
    Provenance,
    as_matrix3,
    as_vector3,
)

Rows = tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class DeviceRecordFacts:
    """What one device's records carry beside the fit: who, where and how it was measured."""

    session_id: str
    serial: str
    device_id: int  # the registry's device id
    fingerprint: str
    bench_id: str
    fixture_id: str
    temp_min_c: float | None
    temp_max_c: float | None
    mounting: Rows | None
    acquisition: AcquisitionSetup | None
    mag_estimated: bool  # the session asked for "mag_reference": "estimated"
    # Set for a refit: the session whose archive was fitted again, and the refit's id,
    # which keeps its records' idempotency keys apart from the session's own.
    source_session_id: str | None = None
    refit_id: str | None = None


def calibration_records(
    job: FitJob, outcomes: list[SensorOutcome], facts: DeviceRecordFacts, calibrated_at: datetime
) -> list[tuple[CalibrationRecord, SensorResult]]:
    """One record per outcome (failed fits included, with their reasons), and its result."""
    digest = job.digest()
    gyro = next((o for o in outcomes if o.sensor == "gyro" and o.b is not None), None)
    # Stored with every sensor's record: the bias a still gyro reads (calibrated = raw + b).
    gyro_bias = as_vector3(-gyro.b) if gyro is not None and gyro.b is not None else None
    key = f"{facts.session_id}/{job.device_id}"
    if facts.refit_id is not None:
        key = f"{key}/refit-{facts.refit_id}"
    out: list[tuple[CalibrationRecord, SensorResult]] = []
    for outcome in outcomes:
        reference = None
        if outcome.sensor == "accel":
            reference = job.accel_reference
        elif outcome.sensor == "mag":
            reference = job.mag_reference
        fitted = outcome.K is not None and outcome.b is not None
        K = outcome.K if outcome.K is not None else np.eye(3)
        b = outcome.b if outcome.b is not None else np.zeros(3)
        reasons = outcome.reasons
        if outcome.sensor == "mag" and facts.mag_estimated:
            reasons = (*reasons, SCALE_UNREFERENCED)
            if fitted:
                K, reference = unreferenced_scale(K, PLACEHOLDER_FIELD_UT)
            else:
                reference = None
        record = CalibrationRecord(
            idempotency_key=f"{key}/{outcome.sensor}",
            serial=facts.serial,
            sensor=outcome.sensor,
            model=outcome.model,
            K=as_matrix3(K),
            b=as_vector3(b),
            accepted=outcome.accepted,
            reasons=reasons,
            quality=outcome.quality,
            provenance=Provenance(
                software_version=__version__,
                bench_id=facts.bench_id,
                fixture_id=facts.fixture_id,
                device_fingerprint=facts.fingerprint,
                input_digest=digest,
                temp_min_c=facts.temp_min_c,
                temp_max_c=facts.temp_max_c,
                reference_magnitude=reference,
                mounting=facts.mounting,
                acquisition=facts.acquisition,
                source_session_id=facts.source_session_id,
            ),
            calibrated_at=calibrated_at,
            session_id=facts.session_id,
            device_id=facts.device_id,
            gyro_bias=gyro_bias,
        )
        result = SensorResult(
            outcome.sensor,
            outcome.model,
            [list(map(float, row)) for row in K] if fitted else None,
            [float(v) for v in b] if fitted else None,
            outcome.accepted,
            reasons,
            outcome.quality,
            outcome.error,
            None,
        )
        out.append((record, result))
    return out
