"""The fitting phase of one session: a fit job per collected device, then its stored results.

The fits run in the worker pool, one job per device at once; each device's results
are stored as calibration records in the registry and reported as a result event.
"""

from __future__ import annotations

import asyncio
import collections
import logging
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np

from icocal import __version__
from icocal.daemon.fitjob import FitJob, SensorOutcome
from icocal.daemon.sessions.events import DeviceEvent, result_event
from icocal.daemon.sessions.model import (
    CalibrationSession,
    DeviceRun,
    DeviceState,
    SensorResult,
)
from icocal.daemon.sessions.tracker import FitInputs
from icocal.daemon.workers import WorkerError, WorkerPool
from icocal.settings import Settings
from icocal.store import CalibrationRecord, Provenance, Registry, as_matrix3, as_vector3

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class References:
    """Magnitudes the fits aim for: local gravity (m/s^2) and the Earth field (uT)."""

    gravity_ms2: float
    field_ut: float | None


class SessionFits:
    """Fits one session's collected devices in the worker pool and stores the results."""

    def __init__(
        self,
        session: CalibrationSession,
        *,
        settings: Settings,
        registry: Registry,
        workers: WorkerPool,
        references: References,
        fit: Callable[[FitJob], list[SensorOutcome]],
        fit_seconds: collections.deque[tuple[str, float]],
        on_stored: Callable[[str], None] | None,
    ) -> None:
        self.session = session
        self.settings = settings
        self.registry = registry
        self.workers = workers
        self.references = references
        self.fit = fit  # run in a worker process: importable and picklable
        self.fit_seconds = fit_seconds  # (sensor, seconds) of each finished fit is appended
        self.on_stored = on_stored

    def _fit_job(self, dev: str, inputs: FitInputs) -> FitJob:
        spec = self.session.spec
        calibration = self.settings.calibration
        caps = inputs.captures
        accel_ref = self.references.gravity_ms2
        mag_ref = self.references.field_ut
        return FitJob(
            device_id=dev,
            sensors=spec.sensors,
            face_numbers=np.array([c.face for c in caps], dtype=np.float64),
            face_accel=np.array([c.accel.mean for c in caps]).reshape(-1, 3),
            face_counts=np.array([c.accel.n for c in caps], dtype=np.float64),
            face_gyro=np.array([c.gyro.mean for c in caps]).reshape(-1, 3),
            mag_samples=inputs.mag_samples,
            accel_reference=accel_ref,
            mag_reference=mag_ref,
            mag_coverage=inputs.mag_coverage,
            faces_required=spec.faces_required,
            mag_coverage_required=spec.mag_coverage_required,
            accel_model=calibration.accel_model,
            mag_model=calibration.mag_model,
            method=calibration.method,
            kappa=calibration.kappa,
        )

    async def run(self, inputs: dict[str, FitInputs]) -> None:
        """Fit and store every device in `inputs`; a device that fails is marked failed."""
        session = self.session
        jobs = {dev: self._fit_job(dev, inp) for dev, inp in inputs.items()}
        for dev in jobs:
            session.devices[dev].state = DeviceState.FITTING
        outcomes = await asyncio.gather(
            *(self.workers.run(self.fit, job) for job in jobs.values()),
            return_exceptions=True,
        )
        for (dev, job), outcome in zip(jobs.items(), outcomes, strict=True):
            run = session.devices[dev]
            if isinstance(outcome, asyncio.CancelledError):
                raise outcome
            try:
                if isinstance(outcome, BaseException):
                    raise outcome
                # Shielded: a cancel arriving now must not leave half a device stored.
                await asyncio.shield(self._store_results(run, job, inputs[dev], outcome))
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # one device's failure never fails its neighbours
                if not isinstance(exc, WorkerError):
                    log.exception("fit or store of %s in %s failed", dev, session.session_id)
                run.state = DeviceState.FAILED
                run.reason = f"fit_failed: {type(exc).__name__}: {exc}"
                session.events.append(
                    DeviceEvent(device_id=dev, state=run.state, reason=run.reason)
                )

    async def _store_results(
        self,
        run: DeviceRun,
        job: FitJob,
        inputs: FitInputs,
        outcomes: list[SensorOutcome],
    ) -> None:
        session = self.session
        digest = job.digest()
        gyro = next((o for o in outcomes if o.sensor == "gyro" and o.b is not None), None)
        # Stored with every sensor's record: the bias a still gyro reads (calibrated = raw + b).
        gyro_bias = as_vector3(-gyro.b) if gyro is not None and gyro.b is not None else None
        for outcome in outcomes:
            self.fit_seconds.append((outcome.sensor, outcome.seconds))
            reference = None
            if outcome.sensor == "accel":
                reference = job.accel_reference
            elif outcome.sensor == "mag":
                reference = job.mag_reference
            fitted = outcome.K is not None and outcome.b is not None
            K = outcome.K if outcome.K is not None else np.eye(3)
            b = outcome.b if outcome.b is not None else np.zeros(3)
            quality = outcome.quality
            record = CalibrationRecord(
                idempotency_key=f"{session.session_id}/{run.device_id}/{outcome.sensor}",
                serial=run.serial,
                sensor=outcome.sensor,
                model=outcome.model,
                K=as_matrix3(K),
                b=as_vector3(b),
                accepted=outcome.accepted,
                reasons=outcome.reasons,
                quality=quality,
                provenance=Provenance(
                    software_version=__version__,
                    bench_id=self.settings.bench_id,
                    fixture_id=self.settings.fixture_id or "default",
                    device_fingerprint=run.fingerprint,
                    input_digest=digest,
                    temp_min_c=inputs.temp_min_c,
                    temp_max_c=inputs.temp_max_c,
                    reference_magnitude=reference,
                    acquisition=run.acquisition,
                ),
                calibrated_at=datetime.now(UTC),
                session_id=session.session_id,
                device_id=run.registry_id,
                gyro_bias=gyro_bias,
            )
            calibration_id = await asyncio.to_thread(self.registry.store_calibration, record)
            if self.on_stored is not None:
                self.on_stored(run.serial)
            run.results.append(
                SensorResult(
                    outcome.sensor,
                    outcome.model,
                    [list(map(float, row)) for row in K] if fitted else None,
                    [float(v) for v in b] if fitted else None,
                    outcome.accepted,
                    outcome.reasons,
                    quality,
                    outcome.error,
                    calibration_id,
                )
            )
        run.state = DeviceState.DONE
        session.events.append(result_event(run))
