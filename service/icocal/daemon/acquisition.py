"""One owner per I2C bus: a thread that drains every FIFO on its bus on schedule.

Drained blocks go to whoever subscribed to a device (a calibration session);
nothing here blocks the event loop, and nothing here knows about HTTP. With a
simulated bench on a `PacedClock`, all bus threads meet at a barrier once per
cycle and the barrier's action advances simulated time, so every FIFO is drained
at least once per clock step whatever the speed factor.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Iterable, Sequence

from icocal.daemon.pacing import PacedClock
from icocal.hardware import Mpu9255
from icocal.samples import SampleBlock

log = logging.getLogger(__name__)

# The FIFO holds 23 frames of 22 bytes = 46 ms at 500 Hz, and the driver resets it
# above 21 (42 ms; docs/hardware.md). Draining every 20 ms leaves a poll that runs 22 ms
# late inside that window, with half the transfers of a 10 ms schedule. On the realtime
# bench (16 devices, 2-core VM, 2026-12-18, benchmarks/realtime_benchmark.py) 10 ms
# kept the acquisition and bench processes at 64-70 % and 48-51 % of a core, and the
# API's p99 at 215-588 ms; 20 ms at 31-36 % and 29-33 %, with p99 15-16 ms and 0 FIFO
# overflows in 60 s.
DEFAULT_POLL_INTERVAL_S = 0.020
# The least a bus thread waits between two rounds of drains, however late it is.
MIN_WAIT_S = 0.001
# A subscriber that stops reading keeps at most this many blocks (about 40 s at 20 ms);
# older blocks are dropped and the next one is flagged as a discontinuity.
MAX_QUEUED_BLOCKS = 2000
# On a paced clock every bus thread meets the others once per cycle; one that has
# not arrived after this long is stuck, and waiting on would freeze simulated time.
BARRIER_TIMEOUT_S = 10.0
# On a paced clock simulated time also waits for its readers: while a reader that is
# still draining has more than this many blocks of one device queued (10 s of bench
# time at 20 ms per cycle), the next cycle waits, instead of the queue growing to
# MAX_QUEUED_BLOCKS and losing samples. A session reads every 0.1 s of wall time (2 s
# at the e2e tests' 20x), so only a machine that cannot keep up meets the limit: a
# loaded 2-core VM running the e2e tests was seen 45 s of bench time behind, and the
# holds whose samples were lost had to be done again.
PACED_BACKLOG_BLOCKS = 500
# A reader that has drained nothing for this long (wall time) holds time back no more:
# one that stopped reading must not freeze simulated time. Also the longest one cycle
# waits, well inside BARRIER_TIMEOUT_S.
PACED_READER_IDLE_S = 2.0
PACED_BACKLOG_POLL_S = 0.002


class BlockQueue:
    """Thread-safe hand-over of one device's blocks from a bus thread to a consumer."""

    def __init__(self, device_id: str, maxlen: int = MAX_QUEUED_BLOCKS) -> None:
        self.device_id = device_id
        self._blocks: collections.deque[SampleBlock] = collections.deque()
        self._maxlen = maxlen
        self._lock = threading.Lock()
        self._lost_since_drain = False
        self.last_drain = time.monotonic()  # when the reader last drained (or subscribed)

    def __len__(self) -> int:
        return len(self._blocks)

    def put(self, block: SampleBlock) -> None:
        with self._lock:
            if len(self._blocks) >= self._maxlen:
                self._blocks.popleft()
                self._lost_since_drain = True
            self._blocks.append(block)

    def drain(self) -> list[SampleBlock]:
        with self._lock:
            blocks = list(self._blocks)
            self._blocks.clear()
            lost, self._lost_since_drain = self._lost_since_drain, False
            self.last_drain = time.monotonic()
        if lost and blocks:
            first = blocks[0]
            blocks[0] = SampleBlock(
                first.device_id,
                first.t,
                first.accel,
                first.gyro,
                first.temp,
                first.mag_t,
                first.mag,
                first.first_index,
                first.rate_hz,
                discontinuity=True,
            )
        return blocks


class BlockSource:
    """Where sessions get a device's blocks: `Acquisition` in this process, or
    `icocal.daemon.acquisition_process.AcquisitionProcess` in a process of its own.
    (A plain base rather than an ABC, so the runtime can look it up by type.)"""

    def subscribe(self, device_id: str) -> BlockQueue:
        """A queue that receives the device's blocks from now on (KeyError: unknown)."""
        raise NotImplementedError

    def unsubscribe(self, queue: BlockQueue) -> None:
        raise NotImplementedError

    @property
    def running(self) -> bool:
        raise NotImplementedError

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop acquiring; False if a bus is still inside a transfer after timeout_s."""
        raise NotImplementedError


class BusOwner(threading.Thread):
    """Drains the devices of one bus in a loop; the only code that touches that bus."""

    def __init__(
        self,
        bus_name: str,
        drivers: Sequence[Mpu9255],
        acquisition: Acquisition,
        *,
        poll_interval_s: float,
        barrier: threading.Barrier | None,
    ) -> None:
        super().__init__(name=f"icocal-bus-{bus_name}", daemon=True)
        self.bus_name = bus_name
        self.drivers = list(drivers)
        self._acq = acquisition
        self._interval = poll_interval_s
        self._barrier = barrier

    def run(self) -> None:
        next_due = time.monotonic()
        while not self._acq.stopping.is_set():
            for driver in self.drivers:
                self._acq.drain_one(driver)
            if self._barrier is not None:
                try:
                    self._barrier.wait(BARRIER_TIMEOUT_S)
                except threading.BrokenBarrierError:
                    if not self._acq.stopping.is_set():
                        log.error("bus %s: paced clock stalled, acquisition stops", self.bus_name)
                        self._acq.stopping.set()
                    return
                continue
            next_due += self._interval
            delay = next_due - time.monotonic()
            if delay <= 0:
                next_due = time.monotonic()  # late: do not try to catch up in a burst
            # Even late, a short wait: under SCHED_FIFO a bus thread that never slept
            # would keep every ordinary thread off its CPU (on a bus whose transfers
            # poll instead of sleeping, say).
            self._acq.stopping.wait(max(delay, MIN_WAIT_S))


class Acquisition(BlockSource):
    """Starts one `BusOwner` per bus and fans drained blocks out to subscribers."""

    def __init__(
        self,
        drivers: Iterable[Mpu9255],
        *,
        poll_interval_s: float = DEFAULT_POLL_INTERVAL_S,
        paced_clock: PacedClock | None = None,
        on_block: Callable[[Mpu9255, SampleBlock], None] | None = None,
        paced_backlog_blocks: int = PACED_BACKLOG_BLOCKS,
        paced_reader_idle_s: float = PACED_READER_IDLE_S,
    ) -> None:
        self.drivers = {d.device_id: d for d in drivers}
        self.paced_backlog_blocks = paced_backlog_blocks
        self.paced_reader_idle_s = paced_reader_idle_s
        self.poll_interval_s = poll_interval_s
        self.stopping = threading.Event()
        self._paced = paced_clock
        self._on_block = on_block
        self._subscribers: dict[str, list[BlockQueue]] = collections.defaultdict(list)
        self._lock = threading.Lock()
        self._threads: list[BusOwner] = []
        self._barrier: threading.Barrier | None = None

    @property
    def running(self) -> bool:
        return any(t.is_alive() for t in self._threads)

    @property
    def busy_buses(self) -> set[str]:
        """Buses whose thread is still alive (after a stop: stuck in a transfer)."""
        return {t.bus_name for t in self._threads if t.is_alive()}

    def start(self) -> None:
        if self.running:
            raise RuntimeError("acquisition is already running")
        if self.stopping.is_set():
            raise RuntimeError("acquisition was stopped; make a new one to start again")
        for driver in self.drivers.values():
            driver.restart_stream()
        by_bus: dict[str, list[Mpu9255]] = collections.defaultdict(list)
        for driver in self.drivers.values():
            by_bus[driver.bus_name].append(driver)
        if self._paced is not None and by_bus:
            self._barrier = threading.Barrier(len(by_bus), action=self._advance_clock)
        for bus_name, drivers in sorted(by_bus.items()):
            owner = BusOwner(
                bus_name,
                drivers,
                self,
                poll_interval_s=self.poll_interval_s,
                barrier=self._barrier,
            )
            self._threads.append(owner)
            owner.start()
        log.info("acquisition started: %d devices on %d buses", len(self.drivers), len(by_bus))

    def _advance_clock(self) -> None:
        # Runs in exactly one bus thread per cycle, after every bus was drained.
        assert self._paced is not None
        give_up = time.monotonic() + self.paced_reader_idle_s
        while self._reader_behind() and time.monotonic() < give_up:
            if self.stopping.wait(PACED_BACKLOG_POLL_S):
                break
        self._paced.tick()

    def _reader_behind(self) -> bool:
        """A reader still draining has more than paced_backlog_blocks queued."""
        idle_since = time.monotonic() - self.paced_reader_idle_s
        limit = self.paced_backlog_blocks
        with self._lock:
            queues = [q for qs in self._subscribers.values() for q in qs]
        return any(len(q) > limit and q.last_drain > idle_since for q in queues)

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Stop every bus thread; False if one is still inside a bus transfer after
        timeout_s (it stays listed, so `running` keeps saying so, and exits when the
        transfer returns: the threads are daemons and see `stopping`)."""
        self.stopping.set()
        if self._barrier is not None:
            self._barrier.abort()
        deadline = time.monotonic() + timeout_s
        for thread in self._threads:
            thread.join(max(0.0, deadline - time.monotonic()))
        stuck = [t for t in self._threads if t.is_alive()]
        if stuck:
            log.warning(
                "bus thread(s) %s did not stop within %.1f s",
                ", ".join(t.bus_name for t in stuck),
                timeout_s,
            )
        self._threads = stuck
        return not stuck

    def subscribe(self, device_id: str) -> BlockQueue:
        if device_id not in self.drivers:
            raise KeyError(device_id)
        queue = BlockQueue(device_id)
        with self._lock:
            self._subscribers[device_id].append(queue)
        return queue

    def unsubscribe(self, queue: BlockQueue) -> None:
        with self._lock:
            queues = self._subscribers.get(queue.device_id, [])
            if queue in queues:
                queues.remove(queue)

    def drain_one(self, driver: Mpu9255) -> None:
        if driver.status == "uninitialised":
            return
        try:
            block = driver.read_block()
            if self._on_block is not None:
                self._on_block(driver, block)
        except Exception:  # a bug here must not kill the bus thread for its neighbours
            log.exception("reading %s failed", driver.device_id)
            return
        if len(block) == 0:
            return
        with self._lock:
            queues = list(self._subscribers.get(driver.device_id, ()))
        for queue in queues:
            queue.put(block)
