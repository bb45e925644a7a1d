"""A simulation clock that the acquisition loop advances in lockstep with its drains.

With a free-running clock at speed x, the simulated 512-byte FIFO fills x times
faster than a poll loop sized for real time can drain it, so a fast-forwarded
bench would overflow for reasons no real bench has. The paced clock instead moves
by at most `max_step_s` per acquisition cycle and waits for wall time to catch up
with `speed`: simulated time runs at `speed` when the machine keeps up, and slower
(never overflowing) when it does not.
"""

from __future__ import annotations

import threading
import time


class PacedClock:
    """Satisfies `icocal.hardware.bus.Timebase`; `tick()` is called once per poll cycle."""

    def __init__(self, speed: float = 1.0, *, max_step_s: float = 0.02, start: float = 0.0) -> None:
        if speed <= 0:
            raise ValueError(f"speed factor must be > 0, got {speed}")
        if max_step_s <= 0:
            raise ValueError(f"max_step_s must be > 0, got {max_step_s}")
        self.speed = float(speed)
        self.max_step_s = float(max_step_s)
        self._now = float(start)
        self._lock = threading.Lock()
        self._wall_origin = time.monotonic()
        self._sim_origin = self._now

    def now(self) -> float:
        return self._now

    def sleep(self, seconds: float) -> None:
        # Only the driver's own waits (reset, start-up) call this: move time on, as a
        # chip would have done meanwhile, and re-anchor so pacing does not rush to catch up.
        if seconds > 0:
            with self._lock:
                self._now += seconds
                self._rebase()

    def tick(self) -> float:
        """Advance by one step, sleeping first if simulated time is ahead of wall time."""
        step = self.max_step_s
        due_wall = self._wall_origin + (self._now + step - self._sim_origin) / self.speed
        wait = due_wall - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        with self._lock:
            self._now += step
            if -wait * self.speed > 1.0:
                # More than a simulated second behind: the machine cannot keep up with
                # `speed`; run as fast as it can from here instead of bursting later.
                self._rebase()
            return self._now

    def _rebase(self) -> None:
        self._wall_origin = time.monotonic()
        self._sim_origin = self._now
