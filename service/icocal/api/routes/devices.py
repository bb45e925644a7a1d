"""GET /v1/devices: what the bench found and how each device is doing."""

from __future__ import annotations

from fastapi import APIRouter

from icocal.api.auth import ReaderDep
from icocal.api.deps import BenchDep, SessionsDep
from icocal.api.problems import problem_responses
from icocal.api.schemas import DeviceOut
from icocal.api.views import device_out

router = APIRouter(tags=["devices"])


@router.get("/devices", responses=problem_responses(401, 403, 503))
async def list_devices(_: ReaderDep, bench: BenchDep, sessions: SessionsDep) -> list[DeviceOut]:
    busy = sessions.busy_devices()
    return [device_out(bench, info, busy.get(dev)) for dev, info in sorted(bench.found.items())]
