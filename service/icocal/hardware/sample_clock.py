"""Where a device's samples fall on the host's clock.

The MPU-9255's sample clock is only good to +-1 % over temperature (DS 4.15), so
counting samples at the nominal rate puts one device's timeline seconds away from
its neighbours' within an hour (1 000 ppm apart is 3.6 s), and holds are matched
across devices by time. The host's monotonic clock is shared; each drain tells how
many samples the chip had produced by the time the drain began, and a second-order
tracking loop (phase and period, the shape of a software PLL) follows that with a
few milliseconds of error. The kernel's IIO driver estimates `chip_period` from
interrupt timestamps and Klipper regresses FIFO counts on its clock for the same
reason (reference/mpu9255-driver-notes.md, "Clock accuracy").
"""

from __future__ import annotations

# The loop's gains per drain (design choice, tried on a model of 20 ms polls with
# +-2 ms jitter, a 1 % fast chip and a 15 ms late read in 100): the phase gain makes
# the time constant about 20 drains, and the period gain a quarter of its square
# damps the loop critically. Then the estimate settles within 5 ms of the truth from
# a 1 % start and stays within 1 ms.
PHASE_GAIN = 0.05
PERIOD_GAIN = PHASE_GAIN * PHASE_GAIN / 4.0
# A drain whose thread was held up between reading the clock and reading FIFO_COUNT
# sees more samples than its time says; one such reading moves the estimate by at
# most this much (s) before the gain.
LARGEST_ERROR_S = 0.002
# The estimated period stays within this fraction of the nominal one: the datasheet's
# +-1 % (DS 4.15) with room to spare, so a run of bad readings cannot run it away.
LARGEST_PERIOD_ERROR = 0.03


class SampleClock:
    """Sample index -> seconds on the host's clock (both counted by the driver).

    `anchor` says where a sample index is now (after a start or a FIFO reset, when
    the next sample is half a period away on average); `observe` corrects the
    estimate from a drain; `time_of` maps an index.
    """

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"a sample rate must be positive, got {rate_hz}")
        self.nominal_period_s = 1.0 / rate_hz
        self.period_s = self.nominal_period_s  # the estimate, refined by each drain
        self._index = 0
        self._time = 0.0

    def anchor(self, index: int, now: float) -> None:
        """Sample `index` is the next the chip will produce after time `now`."""
        self._index = index
        self._time = now + 0.5 * self.period_s

    def time_of(self, index: int) -> float:
        return self._time + (index - self._index) * self.period_s

    def observe(self, next_index: int, now: float) -> None:
        """At time `now` the chip had produced every sample before `next_index`."""
        steps = next_index - self._index
        if steps <= 0:
            return
        predicted = self.time_of(next_index)
        # The next sample is due within one period after `now`: half of one on average.
        error = min(max(now + 0.5 * self.period_s - predicted, -LARGEST_ERROR_S), LARGEST_ERROR_S)
        self._index = next_index
        self._time = predicted + PHASE_GAIN * error
        period = self.period_s + PERIOD_GAIN * error / steps
        low = self.nominal_period_s * (1.0 - LARGEST_PERIOD_ERROR)
        high = self.nominal_period_s * (1.0 + LARGEST_PERIOD_ERROR)
        self.period_s = min(max(period, low), high)
