"""Simulation clocks. Both satisfy `icocal.hardware.bus.Timebase`."""

from __future__ import annotations

import time


class SteppedClock:
    """Time moves only when a test advances it; the driver's sleeps advance it too."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)

    def now(self) -> float:
        return self._now

    def advance(self, seconds: float) -> float:
        if seconds < 0:
            raise ValueError(f"a clock cannot go backwards ({seconds} s)")
        self._now += seconds
        return self._now

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._now += seconds


class RealTimeClock:
    """Simulation time = wall-clock time since creation (or `origin`) times `speed`.

    `origin` is a `time.monotonic()` reading: CLOCK_MONOTONIC is one clock for every
    process on the machine, so two processes given the same origin tell the same time
    (the bench process and the daemon, `icocal.hardware.sim.process`).
    """

    def __init__(self, speed: float = 1.0, start: float = 0.0, origin: float | None = None) -> None:
        if speed <= 0:
            raise ValueError(f"speed factor must be > 0, got {speed}")
        self.speed = float(speed)
        self._start = float(start)
        self._origin = time.monotonic() if origin is None else float(origin)

    @property
    def origin(self) -> float:
        return self._origin

    def now(self) -> float:
        return self._start + (time.monotonic() - self._origin) * self.speed

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.speed)

    def advance(self, seconds: float) -> float:
        """Block until `seconds` of simulation time have passed."""
        self.sleep(seconds)
        return self.now()


SimClock = SteppedClock | RealTimeClock
