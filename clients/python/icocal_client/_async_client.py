"""The asyncio client: the same methods as `Client`, awaitable."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Mapping, Sequence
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


class AsyncClient:
    """Non-blocking client for one icocal daemon; see `Client` for the arguments.

    >>> async with AsyncClient() as client:
    ...     async for event in client.events(session_id):
    ...         ...
    """

    def __init__(
        self,
        url: str | None = None,
        *,
        token: str | None = None,
        timeout_s: float = _api.DEFAULT_TIMEOUT_S,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.url = _api.resolve_url(url)
        self._http = httpx.AsyncClient(
            base_url=self.url,
            headers=_api.default_headers(_api.resolve_token(token), __version__),
            timeout=timeout_s,
            transport=transport,
        )

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    async def _send(self, call: _api.Call[T]) -> T:
        try:
            response = await self._http.request(
                call.method, call.path, params=call.params or None, json=call.body
            )
        except httpx.TransportError as exc:
            raise TransportError(f"cannot reach {self.url}: {exc}", self.url) from exc
        _api.raise_for_problem(response)
        return call.parse(response)

    # ------------------------------------------------------------------ system
    async def health(self) -> m.Health:
        return await self._send(_api.health())

    async def info(self) -> m.Info:
        return await self._send(_api.info())

    async def wait_until_healthy(
        self, timeout_s: float = 30.0, interval_s: float = 0.2
    ) -> m.Health:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return await self.health()
            except (TransportError, UnavailableError):
                if time.monotonic() >= deadline:
                    raise
                await asyncio.sleep(interval_s)

    # ------------------------------------------------------------------ devices
    async def devices(self) -> list[m.Device]:
        return await self._send(_api.devices())

    # ------------------------------------------------------------------ sessions
    async def create_session(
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
        return await self._send(_api.create_session(request))

    async def session_page(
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
        return await self._send(call)

    async def sessions(
        self, *, serial: str | None = None, states: Sequence[str] = ()
    ) -> list[m.SessionSummary]:
        """Every session matching the filters, newest first (all pages)."""
        found: list[m.SessionSummary] = []
        cursor = None
        while True:
            page = await self.session_page(cursor=cursor, serial=serial, states=states, limit=500)
            found += page.sessions
            cursor = page.next_cursor
            if cursor is None:
                return found

    async def session(self, session_id: str) -> m.Session:
        return await self._send(_api.session(session_id))

    async def cancel_session(self, session_id: str) -> m.Session:
        return await self._send(_api.cancel_session(session_id))

    async def capture(
        self, session_id: str, face: int, devices: Sequence[str] | None = None
    ) -> m.CaptureResponse:
        request = m.CaptureRequest(face=face, devices=list(devices) if devices else None)
        return await self._send(_api.capture(session_id, request))

    async def events(
        self,
        session_id: str,
        *,
        last_event_id: int | None = None,
        reconnect: bool = True,
        max_reconnects: int = 5,
    ) -> AsyncIterator[Event]:
        """Follow a session's events until it ends; see `Client.events`."""
        last = last_event_id
        failures = 0
        while True:
            decoder = SSEDecoder()
            headers = {"Accept": "text/event-stream"}
            if last is not None:
                headers["Last-Event-ID"] = str(last)
            timeout = httpx.Timeout(self._http.timeout.connect, read=_api.STREAM_READ_TIMEOUT_S)
            try:
                async with self._http.stream(
                    "GET", _api.events_path(session_id), headers=headers, timeout=timeout
                ) as response:
                    if response.status_code >= 400:
                        await response.aread()
                        _api.raise_for_problem(response)
                    async for line in response.aiter_lines():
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
                await asyncio.sleep((decoder.retry_ms or 2000) / 1000)

    async def wait_session(self, session_id: str) -> m.Session:
        async for _ in self.events(session_id):
            pass
        return await self.session(session_id)

    # ------------------------------------------------------------------ units
    async def unit_calibration(
        self, serial: str, *, session: str | None = None, mix: bool = False
    ) -> m.UnitCalibration:
        return await self._send(_api.unit_calibration(serial, session=session, mix=mix))

    async def export_calibration(
        self,
        serial: str,
        fmt: m.ExportFormat = "json",
        *,
        session: str | None = None,
        mix: bool = False,
    ) -> str:
        return await self._send(_api.export_calibration(serial, fmt, session=session, mix=mix))

    async def calibration_history(self, serial: str) -> list[m.Calibration]:
        return await self._send(_api.calibration_history(serial))

    async def bindings(self, serial: str) -> list[m.Binding]:
        """Every binding of the serial to a chip, oldest first (the last is in force)."""
        return await self._send(_api.bindings(serial))

    async def retire_calibration(
        self, serial: str, calibration_id: int, reason: str
    ) -> m.Calibration:
        """Withdraw a calibration (admin scope); it stays in the history, never current."""
        return await self._send(_api.retire_calibration(serial, calibration_id, reason))

    # ------------------------------------------------------------------ simulation
    async def simulation_devices(self) -> list[m.SimulatedDevice]:
        return await self._send(_api.simulation_devices())

    async def simulation_fixture(self) -> m.Fixture:
        return await self._send(_api.simulation_fixture())
