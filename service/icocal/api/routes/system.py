"""Health, server information and Prometheus metrics."""

from __future__ import annotations

import time
from datetime import datetime
from typing import Literal

from fastapi import APIRouter, Response
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import BaseModel, Field

from icocal import __version__
from icocal.api.auth import AnyScopeDep
from icocal.api.deps import AppStateDep, MetricsDep, SettingsDep
from icocal.api.problems import UnavailableError, problem_responses
from icocal.api.versioning import API_VERSION
from icocal.daemon.publish import Publisher

router = APIRouter(tags=["system"])
metrics_router = APIRouter(tags=["system"])


class MqttHealth(BaseModel):
    """The plant broker connection; the daemon serves on whatever its state."""

    state: Literal["connecting", "connected", "refused", "closed"]
    broker: str = Field(description="mqtt[s]://host:port")
    error: str | None = Field(description="Why it is not connected, e.g. refused credentials")
    since: datetime = Field(description="When the state last changed")
    outbox: int = Field(ge=0, description="Messages waiting for the broker's acknowledgement")
    sent: int = Field(ge=0, description="Messages the broker acknowledged since the start")


class Health(BaseModel):
    status: Literal["ok"]
    uptime_s: float = Field(ge=0)
    resources: list[str] = Field(description="What the lifespan has acquired, in order")
    mqtt: MqttHealth | None = Field(default=None, description="null without [mqtt] settings")


class SimulationInfo(BaseModel):
    enabled: bool
    devices: int = Field(ge=0)
    speed: float = Field(gt=0)


class Info(BaseModel):
    api_version: str
    server_version: str
    bench_id: str
    fixture_id: str | None
    simulation: SimulationInfo
    auth_enabled: bool


@router.get("/health", responses=problem_responses(503))
async def get_health(state: AppStateDep) -> Health:
    if not state.ready:
        raise UnavailableError("The daemon is starting or stopping.", retry_after_s=2)
    publisher = state.resources.get("mqtt")
    mqtt = None
    if isinstance(publisher, Publisher):
        status = publisher.status()
        mqtt = MqttHealth(
            state=status.state.value,
            broker=status.broker,
            error=status.error,
            since=status.since,
            outbox=status.outbox,
            sent=status.sent,
        )
    return Health(
        status="ok",
        uptime_s=time.monotonic() - state.started_at,
        resources=list(state.resources),
        mqtt=mqtt,
    )


class Whoami(BaseModel):
    """The presented token's name and scopes (anonymous, with every scope, without auth)."""

    name: str
    scopes: list[Literal["reader", "operator", "admin"]]
    may_read: bool  # reader or admin: devices, results, exports
    may_operate: bool  # operator or admin: start, declare and cancel sessions


@router.get("/auth/whoami", responses=problem_responses(401, 403))
async def get_whoami(principal: AnyScopeDep) -> Whoami:
    """What this token may do: a client (the dashboard) asks instead of probing routes,
    whose scopes overlap (readers may read sessions, operators start them)."""
    return Whoami(
        name=principal.name,
        scopes=sorted(principal.scopes),
        may_read=principal.allows("reader"),
        may_operate=principal.allows("operator"),
    )


@router.get("/info")
async def get_info(settings: SettingsDep) -> Info:
    return Info(
        api_version=API_VERSION,
        server_version=__version__,
        bench_id=settings.bench_id,
        fixture_id=settings.fixture_id,
        simulation=SimulationInfo(
            enabled=settings.simulated,
            devices=settings.simulation.devices,
            speed=settings.simulation.speed,
        ),
        auth_enabled=settings.auth.enabled,
    )


@metrics_router.get(
    "/metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST: {"schema": {"type": "string"}}}}},
)
async def get_metrics(metrics: MetricsDep) -> Response:
    return Response(metrics.render(), media_type=CONTENT_TYPE_LATEST)
