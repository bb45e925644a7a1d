"""The fitting phase of one session: a fit job per collected device, then its stored results.

The fits run in the worker pool, one job per device at once; each device's results
are stored as calibration records in the registry and reported as a result event.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, date, datetime

import numpy as np

from icocal.calibration.reference import earth_field_magnitude_ut
from icocal.calibration.unreferenced import PLACEHOLDER_FIELD_UT
from icocal.daemon.fit_archive import LABEL as ARCHIVE_LABEL
from icocal.daemon.fit_archive import archive_fit_inputs
from icocal.daemon.fit_records import DeviceRecordFacts, calibration_records
from icocal.daemon.fitjob import FitJob, SensorOutcome
from icocal.daemon.sessions.events import DeviceEvent, result_event
from icocal.daemon.sessions.model import (
    CalibrationSession,
    DeviceRun,
    DeviceState,
)
from icocal.daemon.sessions.tracker import FitInputs
from icocal.daemon.workers import WorkerError, WorkerPool
from icocal.hardware.config import DriverConfig
from icocal.settings import Settings
from icocal.store import RawArchiveRequest, Registry

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class References:
    """Magnitudes the fits aim for: local gravity (m/s^2) and the Earth field (uT).

    The field is the configured magnitude, else the World Magnetic Model at `location`
    (latitude deg, longitude deg, height m) for the session's date, else unknown.
    """

    gravity_ms2: float
    field_ut: float | None
    location: tuple[float, float, float] | None = None

    @property
    def has_field(self) -> bool:
        return self.field_ut is not None or self.location is not None

    def field_on(self, day: date) -> float | None:
        if self.field_ut is not None:
            return self.field_ut
        if self.location is None:
            return None
        return earth_field_magnitude_ut(*self.location, day)


def _rows(m: np.ndarray | None) -> tuple[tuple[float, float, float], ...] | None:
    if m is None:
        return None
    return tuple((float(r[0]), float(r[1]), float(r[2])) for r in m)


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
        setup = self.session.devices[dev].acquisition
        gyro_range_dps = (
            setup.gyro_range_dps if setup is not None else DriverConfig().gyro_range_dps
        )
        calibration = self.settings.calibration
        caps = inputs.captures
        accel_ref = self.references.gravity_ms2
        if spec.mag_reference == "estimated":
            mag_ref: float | None = PLACEHOLDER_FIELD_UT  # rescaled in _store_results
        else:
            mag_ref = self.references.field_on(self.session.created_at.date())
        return FitJob(
            device_id=dev,
            sensors=spec.sensors,
            face_numbers=np.array([c.face for c in caps], dtype=np.float64),
            face_accel=np.array([c.accel.mean for c in caps]).reshape(-1, 3),
            face_counts=np.array([c.accel.n for c in caps], dtype=np.float64),
            face_gyro=np.array([c.gyro.mean for c in caps]).reshape(-1, 3),
            face_temp=np.array([c.temp.mean[0] for c in caps], dtype=np.float64),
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
            gyro_model=calibration.gyro_model,
            transitions=inputs.transitions,
            transitions_not_kept=inputs.transitions_not_kept,
            gyro_full_scale_rad_s=math.radians(gyro_range_dps),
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
        for outcome in outcomes:
            self.fit_seconds.append((outcome.sensor, outcome.seconds))
        mag_mode = session.spec.mag_reference
        facts = DeviceRecordFacts(
            session_id=session.session_id,
            serial=run.serial,
            device_id=run.registry_id,
            fingerprint=run.fingerprint,
            bench_id=self.settings.bench_id,
            fixture_id=self.settings.fixture_id or "default",
            temp_min_c=inputs.temp_min_c,
            temp_max_c=inputs.temp_max_c,
            mounting=_rows(inputs.mounting),
            acquisition=run.acquisition,
            mag_estimated=mag_mode == "estimated",
        )
        made = calibration_records(job, outcomes, facts, datetime.now(UTC))
        arrays, archived = archive_fit_inputs(job, inputs, mag_reference_mode=mag_mode)
        archive = RawArchiveRequest(
            session.session_id, run.registry_id, ARCHIVE_LABEL, arrays, archived
        )
        # One transaction for the unit's sensors and the inputs they were fitted from: a
        # fetch sees all of this session's verdicts for the unit or none, never accel from
        # here and mag from before, and no calibration is stored that cannot be refitted.
        ids = await asyncio.to_thread(
            self.registry.store_calibrations, [r for r, _ in made], archive=archive
        )
        if self.on_stored is not None:
            self.on_stored(run.serial)
        run.results.extend(
            dataclasses.replace(result, calibration_id=calibration_id)
            for (_, result), calibration_id in zip(made, ids, strict=True)
        )
        run.state = DeviceState.DONE
        session.events.append(result_event(run))
