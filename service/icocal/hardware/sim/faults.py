"""Faults a simulated device can be told to show."""

from __future__ import annotations

from dataclasses import dataclass, field

Interval = tuple[float, float]


def _inside(t: float, spans: list[Interval]) -> bool:
    return any(a <= t < b for a, b in spans)


@dataclass
class Faults:
    """Per-transaction error rates and time windows (simulation seconds).

    absent: the device NACKs everything, and comes back power-cycled (registers
    at their reset values) when the window ends.
    mag_overflow: the AK8963 reports HOFL on every measurement.
    stuck_fifo: no frames enter the FIFO, the count stays where it is.
    """

    nack_rate: float = 0.0
    timeout_rate: float = 0.0
    eio_rate: float = 0.0
    absent: list[Interval] = field(default_factory=list)
    mag_overflow: list[Interval] = field(default_factory=list)
    stuck_fifo: list[Interval] = field(default_factory=list)

    def __post_init__(self) -> None:
        total = self.nack_rate + self.timeout_rate + self.eio_rate
        if min(self.nack_rate, self.timeout_rate, self.eio_rate) < 0 or total > 1:
            raise ValueError("fault rates must be >= 0 and sum to at most 1")
        for spans in (self.absent, self.mag_overflow, self.stuck_fifo):
            for a, b in spans:
                if b <= a:
                    raise ValueError(f"fault window ({a}, {b}) must end after it starts")

    def is_absent(self, t: float) -> bool:
        return _inside(t, self.absent)

    def absence_ended_between(self, t_prev: float, t_now: float) -> bool:
        return any(t_prev < b <= t_now for _, b in self.absent)
