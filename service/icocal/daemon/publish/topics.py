"""Where each message goes: ``<prefix>/<bench_id>/...``, one bench per subtree."""

from __future__ import annotations

from dataclasses import dataclass

from icocal.settings import topic_problem


def _level(name: str, value: str) -> str:
    problem = topic_problem(name, value, levels=False)
    if problem is not None or not value:
        raise ValueError(problem or f"{name} must not be empty in an MQTT topic")
    return value


@dataclass(frozen=True)
class Topics:
    prefix: str  # may hold several levels ("plant/line3/icocal"), checked by the settings
    bench_id: str

    def __post_init__(self) -> None:
        _level("bench_id", self.bench_id)

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.bench_id}"

    @property
    def status(self) -> str:
        """``online`` while the daemon is connected, ``offline`` (retained) once it is not."""
        return f"{self.base}/status"

    def unit_calibration(self, serial: str) -> str:
        """The unit's calibration document, retained: a late subscriber gets the current one."""
        return f"{self.base}/units/{_level('serial', serial)}/calibration"

    def session_events(self, session_id: str) -> str:
        return f"{self.base}/sessions/{_level('session_id', session_id)}/events"
