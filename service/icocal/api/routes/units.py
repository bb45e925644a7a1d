"""Per-unit calibrations for the production line: latest accepted, history, exports."""

from __future__ import annotations

import asyncio
from typing import Annotated, Literal

from fastapi import APIRouter, Path, Query, Response

from icocal.api.auth import ReaderDep
from icocal.api.deps import RegistryDep, UnitCacheDep
from icocal.api.domain_errors import UnitNotFoundProblemError
from icocal.api.problems import problem_responses
from icocal.api.schemas import SERIAL_PATTERN, CalibrationOut, UnitCalibration
from icocal.api.views import calibration_out
from icocal.exports import MEDIA_TYPES, unit_document

router = APIRouter(tags=["units"])
SerialPath = Annotated[str, Path(pattern=SERIAL_PATTERN, description="Unit serial number")]


@router.get(
    "/units/{serial}/calibration",
    response_model=UnitCalibration,
    responses={
        200: {
            "content": {
                "application/yaml": {"schema": {"type": "string"}},
                "text/x-chdr": {"schema": {"type": "string"}},
            }
        },
        **problem_responses(401, 403, 404, 503),
    },
)
async def get_unit_calibration(
    serial: SerialPath,
    _: ReaderDep,
    registry: RegistryDep,
    cache: UnitCacheDep,
    format: Annotated[Literal["json", "yaml", "c"], Query(description="Export format")] = "json",
) -> Response:
    body = cache.get(serial, format)
    if body is None:
        generation = cache.generation(serial)
        latest = await asyncio.to_thread(registry.latest_accepted_all, serial)
        if not latest:
            raise UnitNotFoundProblemError(f"unit {serial!r} has no accepted calibration")
        body = cache.put(serial, unit_document(serial, latest), format, generation)
    filename = f"{serial}-calibration.{'h' if format == 'c' else format}"
    return Response(
        body,
        media_type=MEDIA_TYPES[format],
        headers={"Content-Disposition": f'inline; filename="{filename}"'},
    )


@router.get("/units/{serial}/calibrations", responses=problem_responses(401, 403, 404, 503))
async def get_unit_history(
    serial: SerialPath, _: ReaderDep, registry: RegistryDep
) -> list[CalibrationOut]:
    await asyncio.to_thread(registry.get_unit, serial)
    history = await asyncio.to_thread(registry.history, serial)
    return [calibration_out(c) for c in history]
