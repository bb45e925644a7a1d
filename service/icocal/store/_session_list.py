"""The session list: newest first, filtered, in pages that a cursor continues.

Keyset pagination on (created_at, session_id), both descending: a page starts strictly
after the last row of the previous one, so sessions created while a client pages
through never shift or repeat what it sees (an offset would).
"""

from __future__ import annotations

import base64
import binascii
import json
from collections.abc import Sequence
from datetime import datetime

import sqlalchemy as sa

from icocal.store._entities import _session, get_unit, session_serials
from icocal.store.errors import InvalidCursorError, InvalidRecordError
from icocal.store.records import SESSION_STATES, SessionPage, require_utc
from icocal.store.schema import session_units, sessions

MAX_PAGE = 500


def encode_cursor(created_at: datetime, session_id: str) -> str:
    raw = json.dumps([created_at.isoformat(), session_id], separators=(",", ":"))
    return base64.urlsafe_b64encode(raw.encode()).decode().rstrip("=")


def decode_cursor(cursor: str) -> tuple[datetime, str]:
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        created, session_id = json.loads(base64.urlsafe_b64decode(padded.encode()))
        when = require_utc("cursor", datetime.fromisoformat(created))
    except (ValueError, TypeError, binascii.Error, InvalidRecordError):
        raise InvalidCursorError(
            f"cursor {cursor[:40]!r} is not one this session list handed out"
        ) from None
    if not isinstance(session_id, str):
        raise InvalidCursorError(f"cursor {cursor[:40]!r} is not one this session list handed out")
    return when, session_id


def session_page(
    c: sa.Connection,
    *,
    bench_id: str | None = None,
    states: Sequence[str] = (),
    serial: str | None = None,
    created_after: datetime | None = None,
    created_before: datetime | None = None,
    limit: int = 50,
    cursor: str | None = None,
) -> SessionPage:
    bad = [s for s in states if s not in SESSION_STATES]
    if bad:
        raise InvalidRecordError(
            f"session state must be one of {', '.join(SESSION_STATES)}: {', '.join(bad)}"
        )
    if not 1 <= limit <= MAX_PAGE:
        raise InvalidRecordError(f"limit must be 1-{MAX_PAGE}, got {limit}")
    query = sa.select(sessions)
    if bench_id is not None:
        query = query.where(sessions.c.bench_id == bench_id)
    if states:
        query = query.where(sessions.c.state.in_(sorted(set(states))))
    if serial is not None:
        unit = get_unit(c, serial)  # an unknown serial is an error, not an empty list
        calibrated = sa.select(session_units.c.session_id).where(
            session_units.c.unit_id == unit.unit_id
        )
        query = query.where(sessions.c.session_id.in_(calibrated))
    if created_after is not None:
        query = query.where(sessions.c.created_at >= require_utc("created_after", created_after))
    if created_before is not None:
        query = query.where(sessions.c.created_at < require_utc("created_before", created_before))
    if cursor is not None:
        when, last_id = decode_cursor(cursor)
        query = query.where(
            sa.or_(
                sessions.c.created_at < when,
                sa.and_(sessions.c.created_at == when, sessions.c.session_id < last_id),
            )
        )
    query = query.order_by(sessions.c.created_at.desc(), sessions.c.session_id.desc())
    rows = list(c.execute(query.limit(limit + 1)))  # one more says whether a next page exists
    page = rows[:limit]
    serials = session_serials(c, [r.session_id for r in page])
    found = [_session(r, serials.get(r.session_id, ())) for r in page]
    next_cursor = None
    if len(rows) > limit:
        last = found[-1]
        next_cursor = encode_cursor(last.created_at, last.session_id)
    return SessionPage(found, next_cursor)
