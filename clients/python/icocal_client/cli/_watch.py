"""Live operator guidance for a running session.

The display plays the part of the fixture's LEDs and beeper in the paper's
setup: per device a grid of the 20 faces (captured, being captured, to place
next), the hold progress while the fixture must stay still, the magnetometer
coverage, and a bell on every captured face. It follows the SSE stream and
falls back to polling GET /v1/sessions/{id} when the stream is unavailable.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.panel import Panel
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from icocal_client._client import Client
from icocal_client._events import (
    CoveragePayload,
    DeclaredPayload,
    DevicePayload,
    Event,
    FacePayload,
    PosePayload,
    RefusedPayload,
    ResultPayload,
    StatePayload,
)
from icocal_client._exceptions import (
    ApiError,
    AuthError,
    NotFoundError,
    ResponseError,
    TransportError,
)
from icocal_client._models import TERMINAL_STATES, Session, SessionDevice

# The fixture's faces: icocal.vocabulary.FACE_COUNT, which the client cannot import
# (it installs without the service).
FACES = 20
GRID_COLUMNS = 5
POLL_INTERVAL_S = 0.5
REFRESH_PER_S = 8


@dataclass
class DeviceView:
    device_id: str
    serial: str
    state: str
    reason: str | None
    pose: str
    face: int | None
    fraction: float
    next_face: int | None
    faces: set[int]
    coverage: float

    @classmethod
    def of(cls, d: SessionDevice) -> DeviceView:
        return cls(
            d.device_id,
            d.serial,
            d.state,
            d.reason,
            d.pose.state,
            d.pose.face,
            d.pose.fraction,
            d.next_face,
            set(d.faces_captured),
            d.mag_coverage,
        )


@dataclass
class SessionView:
    """What the display shows; updated from events or from polled snapshots."""

    session_id: str
    state: str
    mode: str
    hold_s: float
    faces_required: int
    wants_mag: bool
    devices: dict[str, DeviceView]
    mag_coverage_required: float | None = None
    last_message: str = ""
    source: str = "events"
    # Faces that some device has captured: the bell rings once per placement of the
    # fixture, not once per device on it.
    rung: set[int] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)

    @classmethod
    def of(cls, s: Session, mag_coverage_required: float | None = None) -> SessionView:
        return cls(
            s.id,
            s.state,
            s.mode,
            s.hold_s,
            s.faces_required,
            "mag" in s.sensors,
            {d.device_id: DeviceView.of(d) for d in s.devices},
            mag_coverage_required if mag_coverage_required is not None else s.mag_coverage_required,
        )

    @property
    def terminal(self) -> bool:
        return self.state in TERMINAL_STATES

    def _first_capture(self, face: int) -> bool:
        new = face not in self.rung
        self.rung.add(face)
        return new

    def apply(self, event: Event) -> bool:
        """Update from one event; True if it is the first capture of a face (ring)."""
        try:
            payload = event.payload()
        except ResponseError as exc:  # one garbled event must not end a live display
            self.last_message = str(exc)
            return False
        if isinstance(payload, StatePayload):
            self.state = payload.state
            if payload.reason:
                self.last_message = f"session {self.state}: {payload.reason}"
            return False
        if payload is None or isinstance(payload, DeclaredPayload):
            return False  # a type this client does not know; a declaration's answer is shown
        dev = self.devices.get(payload.device_id)
        if dev is None:
            return False
        if isinstance(payload, PosePayload):
            dev.pose, dev.face, dev.fraction = payload.state, payload.face, payload.fraction
            dev.next_face = payload.next_face
        elif isinstance(payload, FacePayload):
            dev.faces.add(payload.face)
            # A replay sends null: capture order is not stored; keep the last suggestion.
            dev.next_face = payload.next_face if payload.next_face is not None else dev.next_face
            dev.pose, dev.fraction = "captured", 1.0
            self.last_message = f"{dev.serial}: captured face {payload.face}"
            return self._first_capture(payload.face)
        elif isinstance(payload, CoveragePayload):
            dev.coverage = payload.fraction
        elif isinstance(payload, DevicePayload):
            dev.state, dev.reason = payload.state, payload.reason
        elif isinstance(payload, RefusedPayload):
            self.last_message = f"{dev.serial}: face {payload.face} refused: {payload.reason}"
        elif isinstance(payload, ResultPayload):
            dev.state = "done"
            ok = all(v.accepted for v in payload.sensors.values())
            self.last_message = f"{dev.serial}: fitted, {'accepted' if ok else 'REJECTED'}"
        return False

    def replace(self, session: Session) -> bool:
        """Take a polled snapshot; True if it shows a face no device had before (ring)."""
        self.state = session.state
        ring = False
        for d in session.devices:
            view = DeviceView.of(d)
            for face in view.faces:
                ring = self._first_capture(face) or ring
            self.devices[d.device_id] = view
        return ring


def _face_cell(dev: DeviceView, face: int) -> Text:
    label = f" {face:2d} "
    if face in dev.faces:
        return Text(label, style="bold white on green")
    if dev.pose == "capturing" and dev.face == face:
        return Text(label, style="bold black on yellow")
    if dev.next_face == face:
        return Text(label, style="bold black on cyan")
    return Text(label, style="dim")


def _instruction(view: SessionView, dev: DeviceView) -> Text:
    if dev.state == "failed":
        return Text(f"failed: {dev.reason or 'no reason given'}", style="bold red")
    if dev.state != "collecting":
        return Text(dev.state, style="green" if dev.state == "done" else "yellow")
    if len(dev.faces) >= view.faces_required:
        return Text("faces done; rotate freely for the magnetometer", style="cyan")
    if dev.pose == "capturing":
        return Text(f"HOLD STILL: capturing face {dev.face}", style="bold yellow")
    if dev.pose in ("settling", "still") and dev.face not in dev.faces and dev.face is not None:
        return Text(f"face {dev.face} down, settling", style="yellow")
    nxt = f"place face {dev.next_face} down" if dev.next_face else "turn to an uncaptured face"
    return Text(nxt, style="bold cyan")


def _device_panel(view: SessionView, dev: DeviceView) -> Panel:
    grid = Table.grid(padding=(0, 0))
    for _ in range(GRID_COLUMNS):
        grid.add_column()
    for start in range(1, FACES + 1, GRID_COLUMNS):
        grid.add_row(*(_face_cell(dev, f) for f in range(start, start + GRID_COLUMNS)))
    bars = Table.grid(padding=(0, 1))
    bars.add_column(width=9)
    bars.add_column(width=24)
    bars.add_column()
    holding = dev.pose == "capturing"
    bars.add_row(
        "hold",
        ProgressBar(total=1.0, completed=dev.fraction if holding else 0.0, width=24),
        f"{dev.fraction:4.0%}" if holding else "",
    )
    if view.wants_mag:
        need = view.mag_coverage_required
        bars.add_row(
            "mag cover",
            ProgressBar(total=1.0, completed=min(dev.coverage, 1.0), width=24),
            f"{dev.coverage:4.0%}" + (f" / {need:.0%}" if need is not None else ""),
        )
    body = Group(
        grid,
        Text(f"faces {len(dev.faces)}/{view.faces_required}"),
        bars,
        _instruction(view, dev),
    )
    return Panel(body, title=f"{dev.serial} [dim]{dev.device_id}[/]", width=50)


def render_view(view: SessionView) -> RenderableType:
    with view.lock:
        header = Text.assemble(
            ("Session ", "bold"),
            (view.session_id[:8], "bold"),
            f"  {view.state}  ·  {view.mode} mode  ·  hold {view.hold_s:g} s",
            (f"  ·  {view.source}", "dim"),
        )
        panels = [_device_panel(view, d) for d in view.devices.values()]
        message = Text(view.last_message, style="dim")
    layout = Table.grid(padding=(0, 1))
    layout.add_column()
    layout.add_column()
    for i in range(0, len(panels), 2):
        layout.add_row(*panels[i : i + 2])
    return Group(header, layout, message)


def _follow(
    client: Client,
    view: SessionView,
    on_capture: Callable[[], None],
    on_event: Callable[[Event], None],
) -> None:
    """Apply events until the session ends; poll instead if the stream fails."""
    last_id: int | None = None
    try:
        for event in client.events(view.session_id, max_reconnects=2):
            last_id = event.id
            with view.lock:
                ring = view.apply(event)
            on_event(event)
            if ring:
                on_capture()
        if view.terminal:
            return
    except (NotFoundError, AuthError):
        raise
    except (TransportError, ApiError) as exc:
        with view.lock:
            view.source = f"polling (events unavailable after id {last_id}: {exc})"
    with view.lock:
        view.source = view.source if view.source != "events" else "polling"
    while True:
        session = client.session(view.session_id)
        with view.lock:
            ring = view.replace(session)
        if ring:
            on_capture()
        if session.terminal:
            return
        time.sleep(POLL_INTERVAL_S)


def watch_live(
    client: Client,
    session: Session,
    console: Console,
    *,
    bell: bool = True,
    mag_coverage_required: float | None = None,
) -> Session:
    """Show the live display until the session ends; returns the final session."""
    view = SessionView.of(session, mag_coverage_required)
    ring = bell and console.is_terminal

    def on_capture() -> None:
        if ring:
            console.bell()

    with Live(
        get_renderable=lambda: render_view(view),
        console=console,
        refresh_per_second=REFRESH_PER_S,
        transient=False,
    ):
        if not session.terminal:
            _follow(client, view, on_capture, lambda _e: None)
    if not console.is_terminal:
        console.line()  # Live leaves a non-terminal's last line open
    return client.session(session.id)


def watch_json(client: Client, session: Session, console: Console) -> Session:
    """Events as JSON lines on stdout (one object per line), for scripts."""
    view = SessionView.of(session)

    def on_event(event: Event) -> None:
        line = {"id": event.id, "type": event.type, "data": event.data}
        console.file.write(json.dumps(line, separators=(",", ":")) + "\n")
        console.file.flush()

    if not session.terminal:
        _follow(client, view, lambda: None, on_event)
    final = client.session(session.id)
    # The last line is the session itself, so a script reads one JSON object per line.
    last_line = {"id": None, "type": "session", "data": final.model_dump(mode="json")}
    console.file.write(json.dumps(last_line, separators=(",", ":")) + "\n")
    console.file.flush()
    return final
