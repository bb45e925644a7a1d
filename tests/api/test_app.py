"""The app factory and lifespan: ordered acquisition, system routes and metrics over real HTTP."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import httpx
import pytest
from fastapi import APIRouter

from icocal import __version__
from icocal.api.app import create_app
from icocal.api.deps import MetricsDep, WorkersDep
from icocal.api.versioning import API_VERSION
from icocal.daemon.runtime import Resource, Runtime
from icocal.settings import Settings, load_settings
from tests.daemon import workloads
from tests.support.live_server import live_server


def recording_runtime(events: list[str], fail_on: str | None = None) -> Any:
    def opener(name: str) -> Any:
        @asynccontextmanager
        async def open_resource(runtime: Runtime) -> AsyncIterator[str]:
            # Each resource sees the ones opened before it, as acquisition will see the buses.
            events.append(f"open {name} after {sorted(runtime.resources)}")
            if name == fail_on:
                raise OSError(f"{name} is not there")
            try:
                yield f"{name}-handle"
            finally:
                events.append(f"close {name}")

        return open_resource

    def factory(settings: Settings) -> list[Resource]:
        return [Resource(n, opener(n)) for n in ("store", "workers", "buses", "acquisition")]

    return factory


def test_lifespan_acquires_in_order_and_releases_in_reverse() -> None:
    events: list[str] = []
    app = create_app(load_settings(), runtime_factory=recording_runtime(events))
    with live_server(app) as url:
        health = httpx.get(f"{url}/v1/health").json()
        assert health["status"] == "ok"
        assert health["resources"] == ["store", "workers", "buses", "acquisition"]
        assert app.state.icocal.resources["buses"] == "buses-handle"
    assert events == [
        "open store after []",
        "open workers after ['store']",
        "open buses after ['store', 'workers']",
        "open acquisition after ['buses', 'store', 'workers']",
        "close acquisition",
        "close buses",
        "close workers",
        "close store",
    ]
    assert app.state.icocal.resources == {}


def test_a_failing_resource_releases_the_ones_before_it_and_the_server_does_not_start() -> None:
    events: list[str] = []
    app = create_app(load_settings(), runtime_factory=recording_runtime(events, fail_on="buses"))
    with pytest.raises(RuntimeError, match="startup"), live_server(app):
        pass
    assert [e.split(" after")[0] for e in events] == [
        "open store",
        "open workers",
        "open buses",
        "close workers",
        "close store",
    ]


def test_duplicate_resource_names_are_refused() -> None:
    def factory(settings: Settings) -> list[Resource]:
        return [Resource("x", lambda s: None), Resource("x", lambda s: None)]  # type: ignore[arg-type,return-value]

    with pytest.raises(ValueError, match="unique names"):
        create_app(load_settings(), runtime_factory=factory)


def test_info_reports_versions_bench_and_simulation() -> None:
    settings = load_settings(
        bench_id="bench-3", fixture_id="ico-20a", simulation={"devices": 4, "speed": 10.0}
    )
    with live_server(create_app(settings, runtime_factory=lambda s: [])) as url:
        response = httpx.get(f"{url}/v1/info")
    assert response.headers["api-version"] == API_VERSION
    assert response.json() == {
        "api_version": API_VERSION,
        "server_version": __version__,
        "bench_id": "bench-3",
        "fixture_id": "ico-20a",
        "simulation": {"enabled": True, "devices": 4, "speed": 10.0},
        "auth_enabled": False,
    }


def metric_value(text: str, name: str) -> float | None:
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    return None


def test_metrics_are_per_app_and_follow_the_runtime() -> None:
    first = create_app(load_settings(), runtime_factory=lambda s: [])
    second = create_app(load_settings(), runtime_factory=lambda s: [])
    metrics = first.state.icocal.metrics
    metrics.record_samples("imu-0", 500)
    metrics.record_samples("imu-0", 250)
    metrics.record_fifo_overflow("imu-1")
    metrics.record_fifo_near_full("imu-1", 4)
    metrics.record_i2c_error("/dev/i2c-1", 3)
    metrics.observe_fit("accel", 0.2)
    metrics.set_sessions({"collecting": 2, "completed": 5})
    with live_server(first) as url_a, live_server(second) as url_b:
        response = httpx.get(f"{url_a}/metrics")
        other = httpx.get(f"{url_b}/metrics").text
    assert response.headers["content-type"].startswith("text/plain")
    text = response.text
    assert metric_value(text, 'icocal_samples_total{device="imu-0"}') == 750
    assert metric_value(text, 'icocal_fifo_overflows_total{device="imu-1"}') == 1
    assert metric_value(text, 'icocal_fifo_near_full_total{device="imu-1"}') == 4
    assert metric_value(text, 'icocal_i2c_errors_total{bus="/dev/i2c-1"}') == 3
    assert metric_value(text, 'icocal_fit_duration_seconds_count{sensor="accel"}') == 1
    assert metric_value(text, 'icocal_fit_duration_seconds_bucket{le="0.25",sensor="accel"}') == 1
    assert metric_value(text, 'icocal_sessions{state="collecting"}') == 2
    assert metric_value(text, 'icocal_sessions{state="failed"}') == 0
    assert metric_value(other, 'icocal_samples_total{device="imu-0"}') is None


def test_default_runtime_serves_a_worker_pool_to_routes() -> None:
    app = create_app(load_settings(workers={"count": 1}))
    router = APIRouter(prefix="/v1/test", tags=["test"])

    @router.post("/square-sum")
    async def square_sum(values: list[float], workers: WorkersDep, metrics: MetricsDep) -> float:
        result = await workers.run(workloads.square_sum, values)
        metrics.observe_fit("test", 0.0)
        return result

    app.include_router(router)
    with live_server(app) as url:
        assert httpx.get(f"{url}/v1/health").json()["resources"] == ["workers"]
        assert httpx.post(f"{url}/v1/test/square-sum", json=[1, 2, 2]).json() == 9.0
        pool = app.state.icocal.resources["workers"]
        pids = pool.pids
        assert len(pids) == 1
    assert pool.pids == []  # the lifespan closed it


def test_operation_ids_are_stable_and_routes_live_under_v1() -> None:
    app = create_app(load_settings(), runtime_factory=lambda s: [])
    document = app.openapi()
    operations = {
        path: {op["operationId"] for op in item.values()}
        for path, item in document["paths"].items()
    }
    assert operations == {
        "/v1/health": {"system-get_health"},
        "/v1/info": {"system-get_info"},
        "/v1/auth/whoami": {"system-get_whoami"},
        "/metrics": {"system-get_metrics"},
        "/v1/devices": {"devices-list_devices"},
        "/v1/sessions": {"sessions-create_session", "sessions-list_sessions"},
        "/v1/sessions/{session_id}": {"sessions-get_session"},
        "/v1/sessions/{session_id}/captures": {"sessions-declare_capture"},
        "/v1/sessions/{session_id}/cancel": {"sessions-cancel_session"},
        "/v1/sessions/{session_id}/events": {"sessions-session_events"},
        "/v1/units/{serial}/calibration": {"units-get_unit_calibration"},
        "/v1/units/{serial}/calibrations": {"units-get_unit_history"},
        "/v1/units/{serial}/bindings": {"units-get_unit_bindings"},
        "/v1/units/{serial}/calibrations/{calibration_id}/retire": {"units-retire_calibration"},
        "/v1/units/{serial}/refit": {"units-refit_unit"},
        "/v1/simulation/devices": {"simulation-simulated_truth"},
        "/v1/simulation/fixture": {"simulation-simulated_fixture"},
    }
    assert document["info"]["version"] == API_VERSION
