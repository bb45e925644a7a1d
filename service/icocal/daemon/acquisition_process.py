"""The buses, their drivers and their bus threads in a process of their own.

In the daemon's interpreter the bus threads had to win the interpreter lock from the
event loop after every transfer. With 16 devices on 8 realtime buses, a session
collecting and 200 GET/s, the daemon read 99.0 % of the samples with 188 FIFO
overflows in 60 s, while `Acquisition` alone in a process with no API, draining the
same bench, read 100.0 % with none (benchmarks/realtime_benchmark.py
--acquisition-only, 2026-12-18 03:59 UTC, AMD EPYC, 2 CPUs). So on a real or realtime
bench this child opens the buses, probes them, sets up the drivers and runs
`Acquisition`; the daemon keeps a `RemoteDevice` per device and a `BlockQueue` per
subscriber, as it would in process. (A paced simulated bench keeps `Acquisition` in
the daemon: its clock steps when every bus thread meets at a barrier.)

Two pipes:

* control, the daemon's requests in order. ``start``, ``stop`` and ``close`` are
  answered; ``subscribe`` and ``unsubscribe`` are not, and take effect from the next
  poll, as they do in process, so a session's start never waits on this child.
* data, from the child: every `SEND_INTERVAL_S` the blocks of the subscribed devices,
  and every `STATE_INTERVAL_S` each device's `DeviceState` (health and counters).

The bus owner rule holds: only this child touches the buses.
"""

from __future__ import annotations

import collections
import gc
import logging
import pickle
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.context import BaseContext
from multiprocessing.process import BaseProcess
from typing import Any

from icocal.daemon.acquisition import DEFAULT_POLL_INTERVAL_S, Acquisition, BlockQueue, BlockSource
from icocal.daemon.probing import release, scan_and_initialise
from icocal.hardware import (
    BusOpener,
    DeviceInfo,
    DeviceState,
    DriverConfig,
    HardwareError,
    I2CBus,
    Mpu9255,
)
from icocal.hardware.bus import Timebase
from icocal.process_setup import set_process_name, take_priority
from icocal.samples import SampleBlock

log = logging.getLogger(__name__)
PROCESS_NAME = "icocal-acq"  # /proc/PID/comm, for benchmarks and ps
PICKLE_PROTOCOL = 5
# Blocks are sent at the bus threads' own poll rate: a session sees them at most one
# interval later than in process.
SEND_INTERVAL_S = DEFAULT_POLL_INTERVAL_S
# Health and counters for /v1/devices and /metrics: often enough that a device that
# went faulty fails its session's device within a poll or two of the session's loop.
STATE_INTERVAL_S = 0.2
# Probing and setting up 16 devices takes a few seconds (each AK8963 set-up waits on
# its fuse ROM and mode changes); a child that says nothing for this long is stuck.
READY_TIMEOUT_S = 60.0
# Beyond the bus threads' own stop timeout, for the answer to cross the pipe.
REPLY_MARGIN_S = 5.0
CLOSE_TIMEOUT_S = 10.0
SWITCH_INTERVAL_S = 0.001


@dataclass(frozen=True)
class AcquisitionSpec:
    """What the child needs: how to open each bus, its clock and the drivers' set-up.

    `timebase` must be picklable and tell the same time in both processes
    (CLOCK_MONOTONIC does: `SystemTimebase`, or the realtime simulator's clock)."""

    buses: tuple[BusOpener, ...]
    timebase: Timebase
    config: DriverConfig
    mux_addresses: tuple[int, ...]
    poll_interval_s: float = DEFAULT_POLL_INTERVAL_S
    niceness: int = 0  # hardware.acquisition_nice
    realtime_priority: int = 0  # hardware.acquisition_realtime_priority


class RemoteDevice:
    """A device whose driver runs in the acquisition process: a `DeviceHandle` that
    reads the newest `DeviceState` the child sent."""

    def __init__(self, state: DeviceState) -> None:
        self._state = state

    def update(self, state: DeviceState) -> None:
        self._state = state  # one reference assignment: readers see old or new, whole

    @property
    def state(self) -> DeviceState:
        return self._state

    @property
    def device_id(self) -> str:
        return self._state.device_id

    @property
    def bus_name(self) -> str:
        return self._state.bus_name

    @property
    def status(self) -> str:
        return self._state.status

    @property
    def fault_reason(self) -> str | None:
        return self._state.fault_reason

    @property
    def who_am_i(self) -> int | None:
        return self._state.who_am_i

    @property
    def chip(self) -> str | None:
        return self._state.chip

    @property
    def fingerprint(self) -> str | None:
        return self._state.fingerprint

    @property
    def has_magnetometer(self) -> bool:
        return self._state.has_magnetometer

    @property
    def config(self) -> DriverConfig:
        return self._state.config

    @property
    def counters(self) -> dict[str, int]:
        return dict(self._state.counters)


StatesListener = Callable[[Sequence[DeviceState]], None]


class AcquisitionProcess(BlockSource):
    """The daemon's side: starts the child, mirrors its devices, fans out its blocks.

    The constructor returns once the child has probed the buses and set up the drivers
    (`found`, `devices`); a bus that cannot be opened is a `HardwareError` here."""

    def __init__(
        self,
        spec: AcquisitionSpec,
        context: BaseContext,
        *,
        ready_timeout_s: float = READY_TIMEOUT_S,
    ) -> None:
        control, child_control = context.Pipe()
        data, child_data = context.Pipe(duplex=False)
        self._process: BaseProcess = context.Process(  # type: ignore[attr-defined]
            target=serve_acquisition,
            args=(spec, child_control, child_data),
            name=PROCESS_NAME,
            daemon=True,
        )
        self._process.start()
        child_control.close()
        child_data.close()
        self._control = control
        self._data = data
        self._requests = threading.Lock()  # one request (and its answer) at a time
        self._queues: dict[str, list[BlockQueue]] = collections.defaultdict(list)
        self._queues_lock = threading.Lock()
        self._receiver: threading.Thread | None = None
        self._on_states: StatesListener | None = None
        self._running = False
        self._closing = False
        self.busy_buses: frozenset[str] = frozenset()
        # Set once the child's data pipe has ended (closed, or the child died).
        self.ended = threading.Event()
        try:
            found, states, refused = self._answer("set up the buses", ready_timeout_s)
        except BaseException:
            self._end()
            raise
        for refusal in refused:
            log.warning(
                "the acquisition process could not take its priority, %s; its bus threads "
                "may queue for a CPU behind the API and let FIFOs overflow",
                refusal,
            )
        self.found: dict[str, DeviceInfo] = found
        self.devices: dict[str, RemoteDevice] = {s.device_id: RemoteDevice(s) for s in states}

    @property
    def pid(self) -> int | None:
        return self._process.pid

    @property
    def alive(self) -> bool:
        return self._process.is_alive()

    @property
    def exitcode(self) -> int | None:
        return self._process.exitcode

    @property
    def running(self) -> bool:
        return self._running

    def start(self, on_states: StatesListener | None = None) -> None:
        """Start the bus threads; `on_states` gets each batch of `DeviceState`s (from
        the receiving thread, so it must not block)."""
        if self._running:
            raise RuntimeError("acquisition is already running")
        if self._receiver is not None:
            raise RuntimeError("acquisition was stopped; make a new one to start again")
        self._on_states = on_states
        self._receiver = threading.Thread(
            target=self._receive, name="icocal-acq-receive", daemon=True
        )
        self._receiver.start()
        self._request(("start",), "start acquisition", REPLY_MARGIN_S)
        self._running = True

    def stop(self, timeout_s: float = 5.0) -> bool:
        if not self._running:
            return not self.busy_buses
        busy: list[str] = self._request(("stop", timeout_s), "stop", timeout_s + REPLY_MARGIN_S)
        self.busy_buses = frozenset(busy)
        self._running = bool(busy)
        return not busy

    def subscribe(self, device_id: str) -> BlockQueue:
        if device_id not in self.devices:
            raise KeyError(device_id)
        queue = BlockQueue(device_id)
        with self._queues_lock:
            first = not self._queues[device_id]
            self._queues[device_id].append(queue)
        if first:
            self._send(("subscribe", device_id))
        return queue

    def unsubscribe(self, queue: BlockQueue) -> None:
        with self._queues_lock:
            queues = self._queues.get(queue.device_id, [])
            if queue not in queues:
                return
            queues.remove(queue)
            last = not queues
        if last:
            self._send(("unsubscribe", queue.device_id))

    def close(self) -> None:
        """Put the devices to sleep, close the buses (the child skips any a bus thread is
        still inside) and end the child."""
        if self._closing:
            return
        self._closing = True
        if self._process.is_alive():
            try:
                self._request(("close",), "close the buses", CLOSE_TIMEOUT_S)
            except HardwareError as exc:
                log.warning("%s", exc)
        self._end()

    # --- the daemon's side of the pipes ---------------------------------------------

    def _end(self) -> None:
        self._closing = True
        self._control.close()
        self._process.join(CLOSE_TIMEOUT_S)
        if self._process.is_alive():
            log.warning("acquisition process did not stop; terminating it")
            self._process.terminate()
            self._process.join(CLOSE_TIMEOUT_S)
        self._data.close()
        if self._receiver is not None:
            self._receiver.join(CLOSE_TIMEOUT_S)

    def _send(self, request: tuple[Any, ...]) -> None:
        with self._requests:
            try:
                self._control.send_bytes(pickle.dumps(request, PICKLE_PROTOCOL))
            except OSError as exc:
                raise HardwareError(f"acquisition process gone ({exc})") from exc

    def _request(self, request: tuple[Any, ...], what: str, timeout_s: float) -> Any:
        with self._requests:
            try:
                self._control.send_bytes(pickle.dumps(request, PICKLE_PROTOCOL))
            except OSError as exc:
                raise HardwareError(f"acquisition process gone ({exc})") from exc
            return self._answer(what, timeout_s)

    def _answer(self, what: str, timeout_s: float) -> Any:
        """The child's answer, waiting at most timeout_s and never on a dead child."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if self._control.poll(min(0.2, max(0.0, deadline - time.monotonic()))):
                    status, value = pickle.loads(self._control.recv_bytes())
                    break
            except (EOFError, OSError):
                status, value = "gone", None
                break
            if not self._process.is_alive():
                status, value = "gone", None
                break
            if time.monotonic() >= deadline:
                raise HardwareError(f"acquisition process did not {what} within {timeout_s:.0f} s")
        if status == "gone":
            code = self._process.exitcode
            raise HardwareError(
                f"acquisition process ended before it could {what}"
                + (f" (exit code {code})" if code is not None else "")
            )
        if status == "error":
            raise HardwareError(str(value))
        return value

    def _receive(self) -> None:
        while True:
            try:
                blocks, states = pickle.loads(self._data.recv_bytes())
            except (EOFError, OSError):
                break
            if states:
                for state in states:
                    device = self.devices.get(state.device_id)
                    if device is not None:
                        device.update(state)
                if self._on_states is not None:
                    self._on_states(states)
            if blocks:
                self._deliver(blocks)
        if not self._closing:
            log.error("acquisition process ended: every device is marked faulty")
            for device in self.devices.values():
                device.update(_gone(device.state))
            self._running = False
        self.ended.set()

    def _deliver(self, blocks: list[SampleBlock]) -> None:
        with self._queues_lock:
            queues = {dev: list(qs) for dev, qs in self._queues.items() if qs}
        for block in blocks:
            for queue in queues.get(block.device_id, ()):
                queue.put(block)


def _gone(state: DeviceState) -> DeviceState:
    return DeviceState(
        device_id=state.device_id,
        bus_name=state.bus_name,
        status="faulty",
        fault_reason="the acquisition process ended",
        who_am_i=state.who_am_i,
        chip=state.chip,
        fingerprint=state.fingerprint,
        has_magnetometer=state.has_magnetometer,
        config=state.config,
        counters=state.counters,
    )


# --- the child's side ------------------------------------------------------------


class _Streamer:
    """In the child: the acquisition, the subscriptions and the thread that sends."""

    def __init__(
        self,
        spec: AcquisitionSpec,
        drivers: dict[str, Mpu9255],
        buses: dict[str, I2CBus],
        data: Connection,
    ) -> None:
        self.drivers = drivers
        self.buses = buses
        self.acquisition = Acquisition(drivers.values(), poll_interval_s=spec.poll_interval_s)
        self._data = data
        self._queues: dict[str, BlockQueue] = {}
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._sender: threading.Thread | None = None

    def start(self) -> None:
        self.acquisition.start()
        self._sender = threading.Thread(target=self._send_loop, name="acq-send", daemon=True)
        self._sender.start()

    def subscribe(self, device_id: str) -> None:
        with self._lock:
            if device_id in self.drivers and device_id not in self._queues:
                self._queues[device_id] = self.acquisition.subscribe(device_id)

    def unsubscribe(self, device_id: str) -> None:
        with self._lock:
            queue = self._queues.pop(device_id, None)
        if queue is not None:
            self.acquisition.unsubscribe(queue)

    def stop(self, timeout_s: float) -> list[str]:
        self.acquisition.stop(timeout_s)
        return sorted(self.acquisition.busy_buses)

    def close(self) -> None:
        if self.acquisition.running:
            self.acquisition.stop()
        self._stopping.set()
        if self._sender is not None:
            self._sender.join(CLOSE_TIMEOUT_S)
        release(self.drivers.values(), self.buses, self.acquisition.busy_buses)

    def _send_loop(self) -> None:
        next_state = 0.0
        while not self._stopping.wait(SEND_INTERVAL_S):
            with self._lock:
                queues = list(self._queues.values())
            blocks = [block for queue in queues for block in queue.drain()]
            states = None
            now = time.monotonic()
            if now >= next_state:
                states = [DeviceState.of(d) for d in self.drivers.values()]
                next_state = now + STATE_INTERVAL_S
            if not blocks and states is None:
                continue
            try:
                self._data.send_bytes(pickle.dumps((blocks, states), PICKLE_PROTOCOL))
            except OSError:
                return  # the daemon is gone; the control pipe's end stops the rest


def _reply(control: Connection, status: str, value: Any) -> bool:
    try:
        control.send_bytes(pickle.dumps((status, value), PICKLE_PROTOCOL))
    except OSError:
        return False
    return True


def _open_buses(spec: AcquisitionSpec) -> dict[str, I2CBus]:
    buses: dict[str, I2CBus] = {}
    for opener in spec.buses:
        try:
            buses[opener.name] = opener.open()
        except OSError as exc:
            release((), buses, ())
            raise HardwareError(f"cannot open {opener.name}: {exc.strerror or exc}") from exc
    return buses


# Requests the daemon waits an answer for; the others take effect without one.
ANSWERED = frozenset({"start", "stop", "close"})


def _handle(streamer: _Streamer, request: tuple[Any, ...]) -> Any:
    op, *args = request
    if op == "subscribe":
        streamer.subscribe(args[0])
    elif op == "unsubscribe":
        streamer.unsubscribe(args[0])
    elif op == "start":
        streamer.start()
    elif op == "stop":
        return streamer.stop(float(args[0]))
    elif op == "close":
        streamer.close()
    else:
        raise ValueError(f"unknown acquisition request {op!r}")
    return None


def serve_acquisition(spec: AcquisitionSpec, control: Connection, data: Connection) -> None:
    """The child's main: set up, say what was found, then serve requests until
    ``close`` or until the daemon's end of the control pipe goes away."""
    set_process_name(PROCESS_NAME)
    # Ctrl-C in a terminal reaches the whole process group; the daemon decides when
    # acquisition stops (its shutdown closes the buses in order).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # before any thread starts: they inherit both
    refused = take_priority(spec.niceness, spec.realtime_priority)
    try:
        buses = _open_buses(spec)
    except HardwareError as exc:
        _reply(control, "error", str(exc))
        return
    try:
        found, drivers = scan_and_initialise(buses, spec.timebase, spec.config, spec.mux_addresses)
    except (HardwareError, OSError, ValueError) as exc:
        release((), buses, ())
        _reply(control, "error", f"probing the buses failed: {exc}")
        return
    streamer = _Streamer(spec, drivers, buses, data)
    states = [DeviceState.of(d) for d in drivers.values()]
    # What exists now (modules, numpy, the drivers) lives as long as this process; out of
    # the collector's reach, a full collection no longer scans it while a FIFO fills.
    gc.collect()
    gc.freeze()
    # Eight bus threads and the sender share this interpreter: a thread back from its
    # transfer waits at most this long for the lock (5 ms by default, several times
    # per poll when they queue up; a FIFO holds 46 ms).
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    if not _reply(control, "ok", (found, states, refused)):
        streamer.close()
        return
    while True:
        try:
            request: tuple[Any, ...] = pickle.loads(control.recv_bytes())
        except (EOFError, OSError):
            break  # the daemon closed the pipe or died: the buses go with it
        try:
            status, value = "ok", _handle(streamer, request)
        except (HardwareError, OSError, RuntimeError, ValueError) as exc:
            log.warning("acquisition request %r failed: %s", request[0], exc)
            status, value = "error", str(exc)
        if request[0] in ANSWERED and not _reply(control, status, value):
            break
        if request[0] == "close":
            return
    streamer.close()
