"""Refits: a unit's archived fit inputs of one session, fitted again with the code running now.

The one path for `POST /v1/units/{serial}/refit` and `icocal refit`, in three steps so the
API can run the fit in its worker pool and the command line in its own process:
`plan_refit` (registry reads), the fit (`run_fit_job`, as a session runs it), and
`store_refit` (one write). `refit_unit` chains them in the calling thread.

Which refits are stored. The line flashes the unit's current calibration, the
latest session with a verdict for it. A refit of that session is stored as the session's
newest result and so becomes current (the improvement the refit is for). A refit of an
older session is refused with `RefitNotCurrentError` rather than stored: storing it
would make an old session current over a newer one (the current calibration is the
newest one stored), silently. It can still be computed without storing (`dry_run`),
which is how an old session is audited against today's code.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import UTC, datetime

import numpy as np

from icocal import __version__
from icocal.daemon.errors import NoRawArchiveError, RefitNotCurrentError
from icocal.daemon.fit_archive import LABEL, fit_job_from_archive, mag_reference_mode
from icocal.daemon.fit_records import DeviceRecordFacts, calibration_records
from icocal.daemon.fitjob import FitJob, SensorOutcome, run_fit_job
from icocal.daemon.sessions.model import SensorResult
from icocal.quality import FitFailure
from icocal.store import CalibrationSet, CurrentChangedError, NoCalibrationError, Registry
from icocal.vocabulary import Sensor


@dataclass(frozen=True)
class RefitPlan:
    """One unit's refit, ready to fit: the archived job and what its records carry."""

    serial: str
    session_id: str
    job: FitJob
    facts: DeviceRecordFacts
    source: CalibrationSet  # what the session stored for the unit (in force)
    current_session_id: str | None


@dataclass(frozen=True)
class UnitRefit:
    """A refit's outcome: its results (with calibration ids when stored) and the originals."""

    serial: str
    session_id: str
    stored: bool
    current: bool  # the unit's current calibration is now this refit
    software_version: str
    results: tuple[SensorResult, ...]
    source_calibration_ids: dict[Sensor, int]
    # Per sensor fitted both times: the largest absolute difference of any entry of K
    # or b between the refit and the session's calibration (0.0: reproduced exactly).
    largest_change: dict[Sensor, float]


def _current_session(registry: Registry, serial: str) -> str | None:
    try:
        return registry.current_calibration(serial).session_id
    except NoCalibrationError:
        return None


def plan_refit(
    registry: Registry, serial: str, session_id: str | None = None, *, dry_run: bool = False
) -> RefitPlan:
    """Blocking (registry reads). session_id None: the unit's current session.

    UnknownUnitError, UnknownSessionError, NoCalibrationError (the session did not
    calibrate the unit), NoRawArchiveError, RefitNotCurrentError (unless dry_run).
    """
    if session_id is None:
        source = registry.current_calibration(serial)
        if source.session_id is None:
            raise NoRawArchiveError(serial, None, "its current calibration was stored alone")
    else:
        source = registry.session_calibration(serial, session_id)
    assert source.session_id is not None
    chosen = source.session_id
    current = _current_session(registry, serial)
    if not dry_run and current not in (None, chosen):
        raise RefitNotCurrentError(serial, chosen, current)
    first = next(iter(source.calibrations.values())).record
    if first.device_id is None:
        raise NoRawArchiveError(serial, chosen, f"session {chosen} names no device for it")
    info = registry.find_raw_archive(chosen, first.device_id, LABEL)
    if info is None:
        raise NoRawArchiveError(serial, chosen, f"session {chosen} archived no fit inputs")
    settings = info.settings or {}
    job = fit_job_from_archive(registry.load_raw(info.archive_id), settings)
    p = first.provenance
    facts = DeviceRecordFacts(
        session_id=chosen,
        serial=serial,
        device_id=first.device_id,
        fingerprint=p.device_fingerprint,
        bench_id=p.bench_id,
        fixture_id=p.fixture_id,
        temp_min_c=p.temp_min_c,
        temp_max_c=p.temp_max_c,
        mounting=p.mounting,
        acquisition=p.acquisition,
        mag_estimated=mag_reference_mode(settings) == "estimated",
        source_session_id=chosen,
        refit_id=uuid.uuid4().hex[:16],
    )
    return RefitPlan(serial, chosen, job, facts, source, current)


def store_refit(
    registry: Registry, plan: RefitPlan, outcomes: list[SensorOutcome], *, dry_run: bool = False
) -> UnitRefit:
    """Blocking (one write transaction, none for a dry run)."""
    made = calibration_records(plan.job, outcomes, plan.facts, datetime.now(UTC))
    # Only the sensors in force are refitted into force: a calibration an administrator
    # retired stays withdrawn (its sensor is fitted, neither stored nor reported).
    in_force = set(plan.source.calibrations)
    made = [(record, result) for record, result in made if result.sensor in in_force]
    results = tuple(result for _, result in made)
    if not dry_run:
        # Checked again inside the write: a session that stored for the unit since the
        # plan is newer, and the refit must not land over it.
        try:
            ids = registry.store_calibrations(
                [record for record, _ in made], while_current=(plan.serial, plan.session_id)
            )
        except CurrentChangedError as exc:
            raise RefitNotCurrentError(plan.serial, plan.session_id, exc.current) from exc
        results = tuple(
            replace(result, calibration_id=i) for result, i in zip(results, ids, strict=True)
        )
    return UnitRefit(
        serial=plan.serial,
        session_id=plan.session_id,
        stored=not dry_run,
        current=not dry_run,
        software_version=__version__,
        results=results,
        source_calibration_ids={s: c.calibration_id for s, c in plan.source.calibrations.items()},
        largest_change=_largest_change(plan.source, results),
    )


def _largest_change(
    source: CalibrationSet, results: tuple[SensorResult, ...]
) -> dict[Sensor, float]:
    changes: dict[Sensor, float] = {}
    for result in results:
        before = source.calibrations.get(result.sensor)
        if before is None or result.K is None or result.b is None:
            continue
        if isinstance(before.record.quality, FitFailure):  # K, b of a failed fit mean nothing
            continue
        dk = np.abs(np.array(result.K) - before.record.k_matrix()).max()
        db = np.abs(np.array(result.b) - before.record.b_vector()).max()
        changes[result.sensor] = float(max(dk, db))
    return changes


def refit_unit(
    registry: Registry,
    serial: str,
    session_id: str | None = None,
    *,
    dry_run: bool = False,
    fit: Callable[[FitJob], list[SensorOutcome]] = run_fit_job,
) -> UnitRefit:
    """Plan, fit in this thread, store: the whole refit of one unit (blocking)."""
    plan = plan_refit(registry, serial, session_id, dry_run=dry_run)
    return store_refit(registry, plan, fit(plan.job), dry_run=dry_run)


def serials_of_session(registry: Registry, session_id: str) -> list[str]:
    """The units a session stored calibrations for, in the order it stored them."""
    return list(dict.fromkeys(c.serial for c in registry.by_session(session_id)))
