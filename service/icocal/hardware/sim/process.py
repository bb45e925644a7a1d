"""The simulated bench in a process of its own, reached over pipes as the daemon reaches
hardware: the realtime bench (`icocal serve --simulate N --realtime`).

On a real bench the chips compute their samples outside the daemon and a bus thread
waits in the kernel's I2C ioctl without the interpreter lock. Run in the daemon's own
interpreter, the simulated chips' work competed with the bus threads, the event loop
and the fan-out for that one lock (docs/hardware.md, "The real clock"). Here the chips,
the fixture, the virtual operator and the 400 kHz wire time live in a child process:

* one pipe per bus. `RemoteBus` satisfies `icocal.hardware.bus.I2CBus`; each transfer
  sends one request and blocks in the pipe's read, which releases the interpreter
  lock exactly as an smbus2 ioctl does, while the child runs the transfer on its
  `SimulatedBus` and answers with the bytes or the errno and the transfer's time on a
  400 kHz wire, which the transfer then lasts (`RemoteBus`). One thread answers all
  the buses (`_serve_buses`). The daemon's driver code path is the one that runs on
  a Pi.
* one control pipe for the rest: the ground truth and the fixture for
  /v1/simulation/*, and the virtual operator behind the daemon's `FixtureOperator`
  hook (`RemoteOperator`).

Both processes read the same CLOCK_MONOTONIC from one origin, so the daemon's
timebase and the chips' sample clocks agree without messages.
"""

from __future__ import annotations

import ctypes
import errno
import functools
import gc
import itertools
import logging
import pickle
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.context import BaseContext
from multiprocessing.process import BaseProcess
from typing import Any, Literal, cast

import numpy as np
from numpy.typing import NDArray
from smbus2 import i2c_msg

from icocal.hardware.sim.bench import SimBench
from icocal.hardware.sim.bus import FAST_MODE_HZ, I2C_M_RD, SimulatedBus
from icocal.hardware.sim.clock import RealTimeClock
from icocal.hardware.sim.faults import Faults
from icocal.hardware.sim.truth import GroundTruth, TruthSpread
from icocal.hardware.sim.virtual_operator import SessionScript, VirtualOperator
from icocal.process_setup import set_process_name, take_priority

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
# How long close() waits for the child to leave on its own before terminating it.
CLOSE_TIMEOUT_S = 5.0
PICKLE_PROTOCOL = 5
# The control pipe's requests run beside the bus thread: a session's script takes the
# interpreter for about 9 ms, and with the default 5 ms switch interval the bus
# thread's next transfer waited that long behind it (every bus at once).
SWITCH_INTERVAL_S = 0.001
PROCESS_NAME = "icocal-sim"  # /proc/PID/comm of the child, for benchmarks and ps


@dataclass(frozen=True)
class BenchSpec:
    """Everything the child needs to build the same bench `open_simulated` would."""

    devices: int
    seed: int
    spread: TruthSpread
    gravity_ms2: float
    field_ut: tuple[float, float, float]
    clock_origin: float  # time.monotonic() at which simulation time is 0
    face_order: Literal["sequential", "random"]
    transition_s: float
    perturbations: bool
    bus_hz: float = FAST_MODE_HZ
    # The chips never wait for a CPU; their stand-in takes the acquisition process's
    # priority (hardware.acquisition_nice and acquisition_realtime_priority), best effort.
    niceness: int = 0
    realtime_priority: int = 0


@dataclass(frozen=True)
class _Hello:
    """The child's first message: the bench's layout and world."""

    buses: tuple[str, ...]
    device_ids: tuple[str, ...]
    field_world_ut: tuple[float, float, float]
    gravity_ms2: float


# --- the daemon's side ---------------------------------------------------------


def _raise_remote(reply: tuple[Any, ...]) -> Any:
    kind = reply[0]
    if kind == "ok":
        return reply[1]
    if kind == "os":
        raise OSError(reply[1], reply[2])
    if kind == "value":
        raise ValueError(reply[1])
    if kind == "key":
        raise KeyError(reply[1])
    raise RuntimeError(f"simulated bench: {reply[1]}")


class _Channel:
    """One request at a time over a pipe; a dead child reads as a bus I/O error."""

    def __init__(self, conn: Connection) -> None:
        self._conn = conn
        self._lock = threading.Lock()

    def call(self, *request: Any) -> Any:
        with self._lock:
            try:
                self._conn.send_bytes(pickle.dumps(request, PICKLE_PROTOCOL))
                # Blocks in read(2) without the interpreter lock, as the ioctl would.
                reply = pickle.loads(self._conn.recv_bytes())
            except (EOFError, OSError) as exc:
                raise OSError(errno.EIO, f"simulated bench process gone ({exc})") from exc
        return _raise_remote(reply)

    def close(self) -> None:
        with self._lock:
            self._conn.close()


class RemoteBus:
    """A simulated /dev/i2c-N in the bench process: satisfies `I2CBus`.

    The bench process answers at once with the bits' time at `bus_hz`; the transfer
    here lasts at least that long from its request, waiting in `time.sleep` without the
    interpreter lock as the ioctl would. A short transfer whose round trip already took
    longer than its bits is not made to wait again (two wake-ups per transfer, not
    three: on a loaded machine each one waits for a CPU)."""

    def __init__(self, name: str, conn: Connection) -> None:
        self.name = name
        self.conn = conn
        self._channel = _Channel(conn)
        self._wire = threading.Lock()  # one transfer at a time, as on one adapter
        self.wire_wait_s = 0.0

    def _transfer(self, *request: Any) -> Any:
        with self._wire:
            start = time.perf_counter()
            value, wire_s = self._channel.call(*request)
            remaining = start + wire_s - time.perf_counter()
            if remaining > 0:
                time.sleep(remaining)
                self.wire_wait_s += remaining
            return value

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int:
        return int(self._transfer("read_byte", i2c_addr))

    def write_byte(self, i2c_addr: int, value: int, force: bool | None = None) -> None:
        self._transfer("write_byte", i2c_addr, value)

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        return int(self._transfer("read_byte_data", i2c_addr, register))

    def write_byte_data(
        self, i2c_addr: int, register: int, value: int, force: bool | None = None
    ) -> None:
        self._transfer("write_byte_data", i2c_addr, register, value)

    def read_i2c_block_data(
        self, i2c_addr: int, register: int, length: int, force: bool | None = None
    ) -> list[int]:
        data: bytes = self._transfer("read_i2c_block_data", i2c_addr, register, length)
        return list(data)

    def i2c_rdwr(self, *i2c_msgs: i2c_msg) -> None:
        # Written messages carry their bytes; the read one comes back into its buffer,
        # where smbus2's ioctl would have put it.
        spec = [
            (m.addr, m.flags, m.len, None if m.flags & I2C_M_RD else bytes(m)) for m in i2c_msgs
        ]
        data: bytes | None = self._transfer("i2c_rdwr", spec)
        if data is not None:
            read = next(m for m in i2c_msgs if m.flags & I2C_M_RD)
            ctypes.memmove(read.buf, data, read.len)

    def close(self) -> None:
        self._channel.close()


@dataclass(frozen=True)
class RemoteBusOpener:
    """`icocal.hardware.bus.BusOpener` for one of the bench process's buses: pickled
    into the daemon's acquisition process (the pipe end goes with it), which then
    owns the bus as it would own /dev/i2c-N."""

    name: str
    conn: Connection

    def open(self) -> RemoteBus:
        return RemoteBus(self.name, self.conn)


class RemoteSession:
    """`icocal.daemon.bench.OperatorSession` for a session script in the bench process."""

    def __init__(self, control: _Channel, token: int) -> None:
        self._control = control
        self._token = token

    @property
    def finished(self) -> bool:
        return bool(self._control.call("finished", self._token))

    def faces_captured(self, captures: Mapping[int, float], seen_until: float) -> None:
        self._control.call("faces_captured", self._token, dict(captures), seen_until)


class RemoteOperator:
    """`icocal.daemon.bench.FixtureOperator`, and the fixture queries of the routes."""

    def __init__(self, control: _Channel) -> None:
        self._control = control

    def session_started(
        self, *, hold_s: float, triggered: bool, magnetometer: bool
    ) -> RemoteSession:
        token = self._control.call("session_started", hold_s, triggered, magnetometer)
        return RemoteSession(self._control, int(token))

    def face(self) -> int | None:
        face: int | None = self._control.call("face")
        return face

    @property
    def done(self) -> bool:
        return bool(self._control.call("done"))


class BenchProcess:
    """The parent's handle on the bench process: its buses, clock, truth and operator."""

    def __init__(self, spec: BenchSpec, context: BaseContext) -> None:
        control, child_control = context.Pipe()
        self.clock = RealTimeClock(origin=spec.clock_origin)
        # The layout is a pure function of the device count (SimBench.create), so the
        # pipes are made before the child says which buses it has.
        n_buses = (spec.devices + 1) // 2
        pipes = [context.Pipe() for _ in range(n_buses)]
        self._process: BaseProcess = context.Process(  # type: ignore[attr-defined]
            target=serve_bench,
            args=(spec, child_control, [child for _, child in pipes]),
            name="icocal-sim",
            daemon=True,
        )
        self._process.start()
        child_control.close()
        for _, child in pipes:
            child.close()
        self._control = _Channel(control)
        self.buses: dict[str, RemoteBus] = {}
        try:
            hello: _Hello = self._control.call("hello")
            if len(hello.buses) != n_buses:
                raise RuntimeError(f"bench process has {len(hello.buses)} buses, not {n_buses}")
        except BaseException:
            for conn, _ in pipes:
                conn.close()
            self.close()  # a child that failed to build its bench has exited already
            raise
        self.buses = {
            name: RemoteBus(name, conn) for name, (conn, _) in zip(hello.buses, pipes, strict=True)
        }
        self.device_ids = list(hello.device_ids)
        self.field_world_ut: FloatArray = np.array(hello.field_world_ut, dtype=np.float64)
        self.gravity_ms2 = hello.gravity_ms2
        self.operator = RemoteOperator(self._control)

    def bus_openers(self) -> tuple[RemoteBusOpener, ...]:
        """The buses, for the process that will own them. Their pipes stay open here
        too (close() closes them), but this process must no longer use `buses`."""
        return tuple(RemoteBusOpener(name, bus.conn) for name, bus in self.buses.items())

    @property
    def pid(self) -> int | None:
        return self._process.pid

    @property
    def alive(self) -> bool:
        return self._process.is_alive()

    def truth(self, dev_id: str) -> GroundTruth:
        truth: GroundTruth = self._control.call("truth", dev_id)
        return truth

    def inject(self, dev_id: str, faults: Faults) -> None:
        self._control.call("inject", dev_id, faults)

    def move_in_holder(self, dev_id: str, at_s: float, turn: FloatArray) -> None:
        self._control.call("move_in_holder", dev_id, at_s, np.asarray(turn, dtype=np.float64))

    def close(self) -> None:
        """End the child: closing the control pipe tells it to leave."""
        for bus in self.buses.values():
            bus.close()
        self._control.close()
        self._process.join(CLOSE_TIMEOUT_S)
        if self._process.is_alive():
            log.warning("simulated bench process did not stop; terminating it")
            self._process.terminate()
            self._process.join(CLOSE_TIMEOUT_S)


def start_bench_process(spec: BenchSpec, context: BaseContext) -> BenchProcess:
    return BenchProcess(spec, context)


# --- the child's side ------------------------------------------------------------


def _receive(conn: Connection) -> tuple[Any, ...] | None:
    """The next request, or None once the daemon closed the pipe (or died)."""
    try:
        request: tuple[Any, ...] = pickle.loads(conn.recv_bytes())
    except (EOFError, OSError):
        return None
    return request


def _answer(
    conn: Connection, handle: Callable[[tuple[Any, ...]], Any], request: tuple[Any, ...]
) -> bool:
    """Answer one request; False once the pipe is gone."""
    try:
        reply: tuple[Any, ...] = ("ok", handle(request))
    except OSError as exc:
        reply = ("os", exc.errno, exc.strerror or str(exc))
    except ValueError as exc:
        reply = ("value", str(exc))
    except KeyError as exc:  # an unknown device id
        reply = ("key", exc.args[0] if exc.args else "")
    except Exception as exc:  # reported to the caller, who raises it there
        log.exception("simulated bench request failed")
        reply = ("error", f"{type(exc).__name__}: {exc}")
    try:
        conn.send_bytes(pickle.dumps(reply, PICKLE_PROTOCOL))
    except OSError:
        return False
    return True


def _bus_request(bus: SimulatedBus, bus_hz: float, request: tuple[Any, ...]) -> Any:
    """One transfer on the (instant) simulated bus: its answer and its bits' time."""
    bits = sum(bus.bits.values())
    value = _bus_answer(bus, request)
    return value, (sum(bus.bits.values()) - bits) / bus_hz


def _bus_answer(bus: SimulatedBus, request: tuple[Any, ...]) -> Any:
    op, *args = request
    if op == "read_i2c_block_data":
        return bytes(bus.read_i2c_block_data(*args))
    if op == "i2c_rdwr":
        msgs = [
            i2c_msg.read(addr, length) if flags & I2C_M_RD else i2c_msg.write(addr, data)
            for addr, flags, length, data in args[0]
        ]
        bus.i2c_rdwr(*msgs)
        reads = [m for m in msgs if m.flags & I2C_M_RD]
        return bytes(reads[0]) if reads else None
    if op in ("read_byte", "write_byte", "read_byte_data", "write_byte_data"):
        return getattr(bus, op)(*args)
    raise ValueError(f"unknown bus request {op!r}")


def _serve(conn: Connection, handle: Callable[[tuple[Any, ...]], Any]) -> None:
    while (request := _receive(conn)) is not None and _answer(conn, handle, request):
        pass


def _serve_buses(handlers: dict[Connection, Callable[[tuple[Any, ...]], Any]]) -> None:
    """Answer every bus's requests from one thread, in the order they arrive.

    A thread per bus made each transfer wait for this process's interpreter lock behind
    the other buses' frame generation; the wire time is waited on the daemon's side
    (`RemoteBus`), so nothing is gained by answering two buses at once. Measured with
    16 devices on 8 buses (docs/hardware.md, 2026-12-18): round trip p99 8-9 ms against
    12-30 ms with a thread per bus, on a 2-core VM."""
    serving = dict(handlers)
    while serving:
        for ready in wait(list(serving)):
            conn = cast(Connection, ready)
            request = _receive(conn)
            if request is None or not _answer(conn, serving[conn], request):
                del serving[conn]  # the daemon closed this bus (or died)


class _Control:
    """The child's answers on the control pipe."""

    def __init__(self, bench: SimBench, operator: VirtualOperator) -> None:
        self.bench = bench
        self.operator = operator
        self.sessions: dict[int, SessionScript] = {}
        self._tokens = itertools.count(1)

    def hello(self) -> _Hello:
        field = self.bench.field_world_ut
        return _Hello(
            tuple(self.bench.sim_buses),
            tuple(self.bench.device_ids),
            (float(field[0]), float(field[1]), float(field[2])),
            float(self.bench.gravity_ms2),
        )

    def session_started(self, hold_s: float, triggered: bool, magnetometer: bool) -> int:
        token = next(self._tokens)
        # Only the newest session's script matters to the fixture; older ones are kept
        # for their `finished` until a few newer sessions replace them.
        self.sessions[token] = self.operator.session_started(
            hold_s=hold_s, triggered=triggered, magnetometer=magnetometer
        )
        for old in [t for t in self.sessions if t < token - 8]:
            del self.sessions[old]
        return token

    def handle(self, request: tuple[Any, ...]) -> Any:
        op, *args = request
        bench = self.bench
        if op == "hello":
            return self.hello()
        if op == "session_started":
            return self.session_started(*args)
        if op == "finished":
            return self.sessions[args[0]].finished
        if op == "faces_captured":
            self.sessions[args[0]].faces_captured(args[1], args[2])
            return None
        if op == "face":
            return bench.operator.face()
        if op == "done":
            return bench.operator.done
        if op == "truth":
            return bench.truth(args[0])
        if op == "inject":
            bench.inject(args[0], args[1])
            return None
        if op == "move_in_holder":
            bench.move_in_holder(*args)
            return None
        raise ValueError(f"unknown control request {op!r}")


def serve_bench(spec: BenchSpec, control: Connection, bus_conns: list[Connection]) -> None:
    """The child's main: build the bench, serve every bus on a thread, control here."""
    set_process_name(PROCESS_NAME)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the daemon ends the bench, not Ctrl-C
    # refused: the bench runs at the daemon's priority (the acquisition process logs it)
    take_priority(spec.niceness, spec.realtime_priority)
    clock = RealTimeClock(origin=spec.clock_origin)
    bench = SimBench.create(
        spec.devices,
        seed=spec.seed,
        clock=clock,
        # Instant buses here: the wire time is waited by the caller (RemoteBus).
        spread=spec.spread,
        gravity_ms2=spec.gravity_ms2,
        field_ut=spec.field_ut,
    )
    operator = VirtualOperator(
        bench.operator,
        clock,
        face_order=spec.face_order,
        transition_s=spec.transition_s,
        perturbations=spec.perturbations,
    )
    handlers = {
        conn: functools.partial(_bus_request, bus, spec.bus_hz)
        for bus, conn in zip(bench.sim_buses.values(), bus_conns, strict=False)
    }
    # The bench lives as long as this process: keeping it out of the collector's reach
    # keeps full collections short, and each one stalls every bus at once.
    gc.collect()
    gc.freeze()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    threading.Thread(target=_serve_buses, args=(handlers,), name="sim-buses", daemon=True).start()
    # Until the daemon closes the control pipe or dies: the bench goes with it.
    _serve(control, _Control(bench, operator).handle)
