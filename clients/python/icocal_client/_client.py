"""The synchronous client."""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping, Sequence
from datetime import datetime
from types import TracebackType
from typing import Literal, TypeVar

import httpx

from icocal_client import _api
from icocal_client import _models as m
from icocal_client._events import Event, SSEDecoder
from icocal_client._exceptions import TransportError, UnavailableError
from icocal_client._version import __version__

T = TypeVar("T")


class Client:
    """Blocking client for one icocal daemon.

    >>> with Client("http://127.0.0.1:8155") as client:
    ...     session = client.create_session({"i2c-1/0x68": "SN-0001"}, hold_s=2)
    ...     for event in client.events(session.id):
    ...         print(event.type, event.data)

    `url` defaults to $ICOCAL_URL, then http://127.0.0.1:8155; `token` to
    $ICOCAL_TOKEN. `transport` is passed to httpx (tests, custom TLS).
    """

    def __init__(
        self,
        url: str | None = None,
        *,
        token: str | None = None,
        timeout_s: float = _api.DEFAULT_TIMEOUT_S,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.url = _api.resolve_url(url)
        self._http = httpx.Client(
            base_url=self.url,
            headers=_api.default_headers(_api.resolve_token(token), __version__),
            timeout=timeout_s,
            transport=transport,
        )

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _send(self, call: _api.Call[T]) -> T:
        try:
            response = self._http.request(
                call.method, call.path, params=call.params or None, json=call.body
            )
        except httpx.TransportError as exc:
            raise TransportError(f"cannot reach {self.url}: {exc}", self.url) from exc
        _api.raise_for_problem(response)
        return call.parse(response)

    # ------------------------------------------------------------------ system
    def health(self) -> m.Health:
        return self._send(_api.health())

    def info(self) -> m.Info:
        return self._send(_api.info())

    def wait_until_healthy(self, timeout_s: float = 30.0, interval_s: float = 0.2) -> m.Health:
        """Poll /v1/health until the daemon is ready; re-raise the last error on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return self.health()
            except (TransportError, UnavailableError):
                if time.monotonic() >= deadline:
                    raise
                time.sleep(interval_s)

    # ------------------------------------------------------------------ devices
    def devices(self) -> list[m.Device]:
        return self._send(_api.devices())

    # ------------------------------------------------------------------ sessions
    def create_session(
        self,
        devices: Mapping[str, str] | Sequence[m.DeviceAssignment],
        *,
        sensors: Sequence[m.Sensor] | None = None,
        mode: m.Mode | None = None,
        hold_s: float | None = None,
        faces_required: int | None = None,
        mag_coverage_required: float | None = None,
        timeout_s: float | None = None,
        mag_reference: Literal["reference", "estimated"] | None = None,
    ) -> m.Session:
        """Start calibrating `devices` (device id -> serial); None takes the daemon's default."""
        request = m.SessionCreate(
            devices=_api.assignments(devices),
            sensors=list(sensors) if sensors is not None else None,
            mode=mode,
            hold_s=hold_s,
            faces_required=faces_required,
            mag_coverage_required=mag_coverage_required,
            timeout_s=timeout_s,
            mag_reference=mag_reference,
        )
        return self._send(_api.create_session(request))

    def session_page(
        self,
        *,
        limit: int | None = None,
        cursor: str | None = None,
        serial: str | None = None,
        states: Sequence[str] = (),
        created_after: datetime | None = None,
        created_before: datetime | None = None,
    ) -> m.SessionPage:
        """One page of the sessions the daemon's registry holds, newest first; pass
        `next_cursor` back as `cursor` for the next page."""
        call = _api.session_page(
            limit=limit,
            cursor=cursor,
            serial=serial,
            states=states,
            created_after=created_after,
            created_before=created_before,
        )
        return self._send(call)

    def sessions(
        self, *, serial: str | None = None, states: Sequence[str] = ()
    ) -> list[m.SessionSummary]:
        """Every session matching the filters, newest first (all pages)."""
        found: list[m.SessionSummary] = []
        cursor = None
        while True:
            page = self.session_page(cursor=cursor, serial=serial, states=states, limit=500)
            found += page.sessions
            cursor = page.next_cursor
            if cursor is None:
                return found

    def session(self, session_id: str) -> m.Session:
        return self._send(_api.session(session_id))

    def cancel_session(self, session_id: str) -> m.Session:
        return self._send(_api.cancel_session(session_id))

    def capture(
        self, session_id: str, face: int, devices: Sequence[str] | None = None
    ) -> m.CaptureResponse:
        """Declare that `face` is down (triggered mode), for `devices` or all of them."""
        request = m.CaptureRequest(face=face, devices=list(devices) if devices else None)
        return self._send(_api.capture(session_id, request))

    def events(
        self,
        session_id: str,
        *,
        last_event_id: int | None = None,
        reconnect: bool = True,
        max_reconnects: int = 5,
    ) -> Iterator[Event]:
        """Follow a session's events until it ends; resumes after `last_event_id`.

        A broken connection is retried (with Last-Event-ID, so nothing is lost or
        repeated) up to `max_reconnects` times in a row; then TransportError.
        The iteration ends when the daemon closes the stream, after the
        session's terminal state event.
        """
        last = last_event_id
        failures = 0
        while True:
            decoder = SSEDecoder()
            headers = {"Accept": "text/event-stream"}
            if last is not None:
                headers["Last-Event-ID"] = str(last)
            timeout = httpx.Timeout(self._http.timeout.connect, read=_api.STREAM_READ_TIMEOUT_S)
            try:
                with self._http.stream(
                    "GET", _api.events_path(session_id), headers=headers, timeout=timeout
                ) as response:
                    if response.status_code >= 400:
                        response.read()
                        _api.raise_for_problem(response)
                    for line in response.iter_lines():
                        event = decoder.feed(line)
                        if event is not None:
                            last, failures = event.id, 0
                            yield event
                return
            except httpx.TransportError as exc:
                failures += 1
                if not reconnect or failures > max_reconnects:
                    raise TransportError(
                        f"event stream of session {session_id} broke: {exc}", self.url
                    ) from exc
                time.sleep((decoder.retry_ms or 2000) / 1000)

    def wait_session(self, session_id: str) -> m.Session:
        """Block until the session ends (following its events), then return it."""
        for _ in self.events(session_id):
            pass
        return self.session(session_id)

    # ------------------------------------------------------------------ units
    def unit_calibration(
        self, serial: str, *, session: str | None = None, mix: bool = False
    ) -> m.UnitCalibration:
        """The unit's current calibration: all of its latest session (ConflictError with
        code latest-calibration-failed if that failed); `session` picks another session,
        `mix` the newest accepted of each sensor across sessions."""
        return self._send(_api.unit_calibration(serial, session=session, mix=mix))

    def export_calibration(
        self,
        serial: str,
        fmt: m.ExportFormat = "json",
        *,
        session: str | None = None,
        mix: bool = False,
    ) -> str:
        """The same document rendered by the daemon as JSON, YAML or a C header."""
        return self._send(_api.export_calibration(serial, fmt, session=session, mix=mix))

    def calibration_history(self, serial: str) -> list[m.Calibration]:
        """Every calibration of a unit, accepted or not, oldest first."""
        return self._send(_api.calibration_history(serial))

    def bindings(self, serial: str) -> list[m.Binding]:
        """Every binding of the serial to a chip, oldest first (the last is in force)."""
        return self._send(_api.bindings(serial))

    def retire_calibration(self, serial: str, calibration_id: int, reason: str) -> m.Calibration:
        """Withdraw a calibration (admin scope); it stays in the history, never current."""
        return self._send(_api.retire_calibration(serial, calibration_id, reason))

    # ------------------------------------------------------------------ simulation
    def simulation_devices(self) -> list[m.SimulatedDevice]:
        return self._send(_api.simulation_devices())

    def simulation_fixture(self) -> m.Fixture:
        return self._send(_api.simulation_fixture())
