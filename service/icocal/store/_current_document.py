"""Each unit's current fetch, kept rendered in the registry (table current_documents).

The production line fetches each unit once, so no cache in memory helps it: what makes
its fetch cheap is a document rendered when it changes rather than when it is read. Every
write that can change a unit's current calibration (storing calibrations, retiring one)
calls `refresh` in its own transaction, after locking the unit's row, so a reader sees the
stored document of exactly the calibrations committed with it, never one behind.

The rendering itself is `icocal.exports.current_fetch` (one implementation of the
document): it is imported when first used, because exports builds on this package's
records and importing it here at module level would be circular.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql, sqlite

from icocal.store.errors import NoCalibrationError, UnknownUnitError
from icocal.store.records import CalibrationSet
from icocal.store.schema import current_documents, units

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class CurrentDocument:
    """A unit's stored current fetch: status 200 with the JSON document as served, or 409
    with the refusal's detail and members (JSON) when its latest verdict failed."""

    serial: str
    renderer: str
    status: int
    body: str


@dataclass(frozen=True, slots=True)
class Renderer:
    """How current documents are rendered (`stamp` names the code), from a current set."""

    stamp: str
    render: Callable[[CalibrationSet], tuple[int, str]]


def default_renderer() -> Renderer:
    from icocal import exports  # noqa: PLC0415 (circular at module level, see above)

    return Renderer(exports.renderer_stamp(), exports.current_fetch)


def lock_units(c: sa.Connection, serials: Iterable[str]) -> None:
    """Inside a write, before it changes the units' calibrations: lock their rows (in one
    order, so two writers never wait for each other). On PostgreSQL two transactions storing
    for one unit would otherwise each render a document without the other's rows, and the
    later commit would keep a stale one; SQLite's writes are serial (BEGIN IMMEDIATE)."""
    if c.dialect.name != "postgresql":
        return
    for serial in sorted(set(serials)):
        # FOR NO KEY UPDATE: it still serialises two writers of one unit, but does not
        # block the FOR KEY SHARE locks that inserts referencing the unit take (a session
        # created over the same units in another order would otherwise deadlock with it).
        locked = sa.select(units.c.unit_id).where(units.c.serial == serial)
        c.execute(locked.with_for_update(key_share=True))


def refresh(
    c: sa.Connection,
    serial: str,
    renderer: Renderer,
    current: Callable[[sa.Connection, str], CalibrationSet],
    now: datetime,
) -> CurrentDocument | None:
    """Render the unit's current fetch from what this transaction sees and keep it; a
    unit without a calibration keeps no row. None then (or for an unknown serial)."""
    try:
        chosen = current(c, serial)
        status, body = renderer.render(chosen)
    except UnknownUnitError:
        return None
    except NoCalibrationError:
        c.execute(sa.delete(current_documents).where(current_documents.c.serial == serial))
        return None
    except sa.exc.SQLAlchemyError:
        raise  # the database's own failure fails the write, as any other statement would
    except Exception:
        # A document this code cannot read back or render must not cost the write that
        # changed it (a session's results): no row, so the fetch takes the route's full
        # path, which meets (and reports) the same failure per request, as before this
        # table existed.
        log.exception("rendering the current document of %s failed; not stored", serial)
        c.execute(sa.delete(current_documents).where(current_documents.c.serial == serial))
        return None
    unit_id = c.execute(sa.select(units.c.unit_id).where(units.c.serial == serial)).scalar_one()
    values: dict[str, Any] = {
        "unit_id": unit_id,
        "serial": serial,
        "renderer": renderer.stamp,
        "status": status,
        "body": body,
        "rendered_at": now,
    }
    dialect: Any = postgresql if c.dialect.name == "postgresql" else sqlite
    upsert = dialect.insert(current_documents).values(**values)
    changed = {k: upsert.excluded[k] for k in ("renderer", "status", "body", "rendered_at")}
    c.execute(upsert.on_conflict_do_update(index_elements=["unit_id"], set_=changed))
    return CurrentDocument(serial, renderer.stamp, status, body)
