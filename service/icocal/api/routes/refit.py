"""`POST /v1/units/{serial}/refit`: an administrator re-fits a unit's archived session inputs
with the code running now (daemon/refit.py decides what is stored and what becomes current)."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Body
from pydantic import BaseModel, ConfigDict, Field

from icocal.api.auth import AdminDep
from icocal.api.deps import AppStateDep, RegistryDep, UnitCacheDep, WorkersDep
from icocal.api.problems import problem_responses
from icocal.api.routes.units import SerialPath, checked_serial
from icocal.api.schemas import SensorResultOut
from icocal.api.views import sensor_result_out
from icocal.daemon.fitjob import run_fit_job
from icocal.daemon.publish import Publisher
from icocal.daemon.refit import UnitRefit, plan_refit, store_refit

router = APIRouter(tags=["units"])


class RefitRequest(BaseModel):
    # As every request body: unknown members and loose types are refused (422).
    model_config = ConfigDict(extra="forbid", strict=True)

    session_id: str | None = Field(
        default=None,
        min_length=1,
        max_length=200,
        description="The session whose archived inputs to fit again; default the unit's "
        "current one. Only the current session's refit is stored (and becomes current).",
    )
    dry_run: bool = Field(
        default=False,
        description="Fit and answer, store nothing (any session of the unit, old ones too)",
    )


class RefitOut(BaseModel):
    serial: str
    session_id: str = Field(description="The session whose archived inputs were fitted")
    stored: bool = Field(description="False for a dry run")
    current: bool = Field(description="The refit is now the unit's current calibration")
    software_version: str = Field(description="The code that fitted them (in provenance)")
    results: list[SensorResultOut] = Field(
        description="Per sensor; calibration_id is the new calibration (null: not stored)"
    )
    source_calibration_ids: dict[str, int] = Field(
        description="Per sensor, the session's calibration the refit re-did"
    )
    largest_change: dict[str, float] = Field(
        description="Per sensor fitted both times, the largest absolute difference of any "
        "entry of K or b from the session's calibration (0: reproduced exactly)"
    )


def _refit_out(refit: UnitRefit) -> RefitOut:
    return RefitOut(
        serial=refit.serial,
        session_id=refit.session_id,
        stored=refit.stored,
        current=refit.current,
        software_version=refit.software_version,
        results=[sensor_result_out(r) for r in refit.results],
        source_calibration_ids={str(s): i for s, i in refit.source_calibration_ids.items()},
        largest_change={str(s): d for s, d in refit.largest_change.items()},
    )


@router.post(
    "/units/{serial}/refit",
    responses=problem_responses(401, 403, 404, 409, 503),
)
async def refit_unit(
    *,
    serial: SerialPath,
    body: Annotated[RefitRequest | None, Body()] = None,
    _: AdminDep,
    state: AppStateDep,
    registry: RegistryDep,
    workers: WorkersDep,
    cache: UnitCacheDep,
) -> RefitOut:
    """Fit a unit's archived session inputs again with this daemon's code (admin).

    Stored with provenance naming this software version and the source session; a
    refit of the current session becomes current, one of an older session is refused
    (409 refit-not-current) unless it is a dry run. A session that archived no inputs:
    409 no-raw-archive. A refused request stores nothing.
    """
    checked_serial(serial)
    request = body or RefitRequest()
    dry_run = request.dry_run
    plan = await asyncio.to_thread(
        plan_refit, registry, serial, request.session_id, dry_run=dry_run
    )
    outcomes = await workers.run(run_fit_job, plan.job)  # off the event loop, as sessions fit
    refit = await asyncio.to_thread(store_refit, registry, plan, outcomes, dry_run=dry_run)
    if refit.stored:
        cache.invalidate(serial)
        publisher = state.resources.get("mqtt")
        if isinstance(publisher, Publisher):
            publisher.unit_stored(serial)  # the plant's retained document follows
    return _refit_out(refit)
