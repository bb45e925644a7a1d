"""The in-memory state of calibration sessions, and their event log for SSE."""

from __future__ import annotations

import asyncio
import enum
import logging
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any, Literal

from icocal.daemon.acquisition import BlockQueue
from icocal.quality import Quality
from icocal.store import AcquisitionSetup
from icocal.vocabulary import Sensor

log = logging.getLogger(__name__)

if TYPE_CHECKING:  # the events module imports this module's states at run time
    from icocal.daemon.sessions.events import PoseEvent, SessionEventData


class SessionState(enum.StrEnum):
    CREATED = "created"
    COLLECTING = "collecting"
    FITTING = "fitting"
    COMPLETED = "completed"
    FAILED = "failed"
    CANCELLED = "cancelled"
    INTERRUPTED = "interrupted"  # the daemon stopped or restarted while it ran

    @property
    def terminal(self) -> bool:
        return self in TERMINAL_STATES


TERMINAL_STATES = frozenset(
    {SessionState.COMPLETED, SessionState.FAILED, SessionState.CANCELLED, SessionState.INTERRUPTED}
)
# The registry keeps a coarser state per session (store.records.SESSION_STATES).
REGISTRY_STATE = {
    SessionState.CREATED: "pending",
    SessionState.COLLECTING: "running",
    SessionState.FITTING: "running",
    SessionState.COMPLETED: "completed",
    SessionState.FAILED: "failed",
    SessionState.CANCELLED: "cancelled",
    SessionState.INTERRUPTED: "interrupted",
}


class DeviceState(enum.StrEnum):
    COLLECTING = "collecting"
    COLLECTED = "collected"
    FITTING = "fitting"
    DONE = "done"  # fitted; see the per-sensor verdicts
    FAILED = "failed"  # no fit: the reason says why (device faulty, incomplete, ...)


@dataclass(frozen=True)
class SessionSpec:
    """A validated request to calibrate some devices."""

    serials: dict[str, str]  # device id -> unit serial
    sensors: tuple[Sensor, ...]
    mode: Literal["auto", "triggered"]
    hold_s: float
    faces_required: int
    mag_coverage_required: float
    timeout_s: float | None
    # "reference": the magnetometer is fitted to the bench's field magnitude;
    # "estimated": the fit finds the magnitude itself (scale_unreferenced).
    mag_reference: Literal["reference", "estimated"] = "reference"


@dataclass(frozen=True)
class SensorResult:
    sensor: Sensor
    model: str
    K: list[list[float]] | None
    b: list[float] | None
    accepted: bool
    reasons: tuple[str, ...]
    quality: Quality
    error: str | None
    calibration_id: int | None


@dataclass
class DeviceRun:
    device_id: str
    serial: str
    fingerprint: str
    registry_id: int
    queue: BlockQueue | None = None
    state: DeviceState = DeviceState.COLLECTING
    pose: str = "moving"
    face: int | None = None
    fraction: float = 0.0
    next_face: int | None = 1
    faces: dict[int, dict[str, Any]] = field(default_factory=dict)
    coverage: float = 0.0
    mag_cells: str = ""  # covered magnetometer cells, one "1"/"0" each (tracker.DeviceView)
    complete: bool = False
    samples: int = 0
    reason: str | None = None
    results: list[SensorResult] = field(default_factory=list)
    last_pose_event: float = 0.0
    pending_pose: PoseEvent | None = None  # newest pose not yet sent (rate limit)
    reported_coverage: float = -1.0
    # Sensor frame -> fixture frame, once known (configured, or found in the session).
    mounting: tuple[tuple[float, ...], ...] | None = None
    mounting_status: str = ""
    acquisition: AcquisitionSetup | None = None  # how the driver reads it (provenance)


@dataclass(frozen=True)
class SessionEvent:
    id: int
    data: SessionEventData
    at: float

    @property
    def type(self) -> str:
        return self.data.event


class EventLog:
    """Every event of one session, in order, for SSE readers that join at any time.

    Bounded: past `limit` events the oldest pose and coverage updates go first
    (the next one says the same thing newer); state, face, refused, declared,
    device and result events are kept, so a reader resuming from any id still
    sees every capture and outcome. A closed log (its session ended) can drop
    every pose and coverage update but each device's last one (`drop_superseded`).
    """

    TRANSIENT = frozenset({"pose", "coverage"})

    def __init__(
        self,
        limit: int = 20_000,
        first_id: int = 1,
        on_append: Callable[[SessionEvent], None] | None = None,
    ) -> None:
        self._events: list[SessionEvent] = []
        # Told every event as it is added (the MQTT publisher); never lets one fail.
        self._on_append = on_append
        self._limit = limit
        self._next_id = first_id
        self._closed = False
        self._changed = asyncio.Event()

    @property
    def closed(self) -> bool:
        return self._closed

    def append(self, data: SessionEventData) -> SessionEvent | None:
        """Add an event; once the log is closed (the session ended) nothing is added.

        The one way into a session's stream: every event is a typed model
        (events.py), so what is sent is what the OpenAPI document declares.
        """
        if self._closed:
            # The stream's last event is the session's end; a task that outlived a
            # cancel (see SessionManager.cancel) must not write after it.
            return None
        event = SessionEvent(self._next_id, data, time.time())
        self._next_id += 1
        self._events.append(event)
        if len(self._events) > self._limit:
            self._trim()
        self._wake()
        if self._on_append is not None:
            try:
                self._on_append(event)
            except Exception:  # a listener's bug must not stop the session
                log.exception("event listener failed on %s event %d", event.type, event.id)
        return event

    def _trim(self) -> None:
        # Drop the oldest half of the transient events at once, so trimming is rare.
        transient = [i for i, e in enumerate(self._events) if e.type in self.TRANSIENT]
        drop = set(transient[: max(1, len(transient) // 2)])
        self._events = [e for i, e in enumerate(self._events) if i not in drop]

    def close(self) -> None:
        self._closed = True
        self._wake()

    def drop_superseded(self) -> None:
        """Of a closed log, drop every pose or coverage event that a later one of the
        same type and device supersedes; ids and order of what is kept are unchanged.

        What a reader folds these updates into (the dashboard's view of each device)
        ends the same, and the log then holds its session's captures and outcomes,
        not one entry per quarter second of its run. A reader resuming from an id in
        the middle no longer gets the intermediate updates.
        """
        if not self._closed:
            raise RuntimeError("only a closed event log can drop superseded updates")
        newest: dict[tuple[str, str], int] = {}
        for event in self._events:
            if event.type in self.TRANSIENT:
                newest[(event.type, _device_of(event))] = event.id
        self._events = [
            e
            for e in self._events
            if e.type not in self.TRANSIENT or newest[(e.type, _device_of(e))] == e.id
        ]

    def __len__(self) -> int:
        """Events held (after trimming), not the number ever appended."""
        return len(self._events)

    def _wake(self) -> None:
        self._changed.set()
        self._changed = asyncio.Event()

    def since(self, after_id: int) -> list[SessionEvent]:
        return [e for e in self._events if e.id > after_id]

    async def follow(
        self, after_id: int = 0, keepalive_s: float = 15.0
    ) -> AsyncIterator[SessionEvent | None]:
        """Yield events after `after_id` as they come; None is a keep-alive tick."""
        last = after_id
        while True:
            pending = self.since(last)
            for event in pending:
                last = event.id
                yield event
            if self._closed and not self.since(last):
                return
            waiter = self._changed
            try:
                async with asyncio.timeout(keepalive_s):  # wait_for can drop a cancel
                    await waiter.wait()
            except TimeoutError:
                yield None


def _device_of(event: SessionEvent) -> str:
    """The device a pose or coverage event is about (both carry one)."""
    device_id: str = getattr(event.data, "device_id", "")
    return device_id


@dataclass
class CalibrationSession:
    session_id: str
    spec: SessionSpec
    devices: dict[str, DeviceRun]
    created_at: datetime = field(default_factory=lambda: datetime.now(UTC))
    state: SessionState = SessionState.CREATED
    reason: str | None = None
    started_at: datetime | None = None
    finished_at: datetime | None = None
    events: EventLog = field(default_factory=EventLog)
    task: asyncio.Task[None] | None = None
    cancel_requested: bool = False
