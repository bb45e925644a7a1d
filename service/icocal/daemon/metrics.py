"""Prometheus metrics, one registry per app so that several apps (tests) never collide."""

from __future__ import annotations

from collections.abc import Mapping

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

SESSION_STATES = ("created", "collecting", "fitting", "completed", "failed", "cancelled")
# An IWLMA fit of one device takes well under a second; a slow Pi or a
# big session should still land inside the top buckets.
FIT_BUCKETS_S = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0)


class Metrics:
    """The counters the runtime updates; `render()` is the /metrics body."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.samples = Counter(
            "icocal_samples", "Samples read from device FIFOs", ["device"], registry=r
        )
        self.fifo_overflows = Counter(
            "icocal_fifo_overflows", "FIFO overflows (samples lost)", ["device"], registry=r
        )
        self.fifo_near_full = Counter(
            "icocal_fifo_near_full",
            "Drains that found the FIFO at least 3/4 full (late polls, no samples lost)",
            ["device"],
            registry=r,
        )
        self.i2c_errors = Counter("icocal_i2c_errors", "Failed I2C transfers", ["bus"], registry=r)
        self.fit_duration = Histogram(
            "icocal_fit_duration_seconds",
            "Wall time of one calibration fit in a worker",
            ["sensor"],
            buckets=FIT_BUCKETS_S,
            registry=r,
        )
        self.sessions = Gauge(
            "icocal_sessions", "Calibration sessions by state", ["state"], registry=r
        )
        self.worker_restarts = Counter(
            "icocal_worker_restarts", "Worker processes replaced after dying", ["pool"], registry=r
        )
        for state in SESSION_STATES:
            self.sessions.labels(state=state).set(0)

    def record_samples(self, device: str, count: int) -> None:
        self.samples.labels(device=device).inc(count)

    def record_fifo_overflow(self, device: str, count: int = 1) -> None:
        self.fifo_overflows.labels(device=device).inc(count)

    def record_fifo_near_full(self, device: str, count: int = 1) -> None:
        self.fifo_near_full.labels(device=device).inc(count)

    def record_i2c_error(self, bus: str, count: int = 1) -> None:
        self.i2c_errors.labels(bus=bus).inc(count)

    def observe_fit(self, sensor: str, seconds: float) -> None:
        self.fit_duration.labels(sensor=sensor).observe(seconds)

    def set_sessions(self, counts: Mapping[str, int]) -> None:
        """Publish how many sessions are in each state (missing states read 0)."""
        for state in {*SESSION_STATES, *counts}:
            self.sessions.labels(state=state).set(counts.get(state, 0))

    def record_worker_restart(self, pool: str) -> None:
        self.worker_restarts.labels(pool=pool).inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)
