"""Which units a session calibrates, chip bindings per unit, retired calibrations.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-17

- session_units: one row per (session, unit), with the bench slot and the chip the
  unit was on; filled in for existing sessions from their stored settings, so
  listing sessions by serial covers sessions older than this revision too.
- unit_bindings: every time a serial was bound (or rebound) to a chip.
- calibrations.retired_at / retired_reason / retired_by: an administrator's
  withdrawal of a calibration; the row itself is kept.
"""

from __future__ import annotations

import json
from typing import Any

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | None = None
depends_on: str | None = None


def upgrade() -> None:
    with op.batch_alter_table("calibrations") as batch:
        batch.add_column(sa.Column("retired_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("retired_reason", sa.Text, nullable=True))
        batch.add_column(sa.Column("retired_by", sa.String(200), nullable=True))
    op.create_table(
        "session_units",
        sa.Column("session_id", sa.String(200), nullable=False),
        sa.Column("unit_id", sa.Integer, nullable=False),
        sa.Column("slot", sa.String(200), nullable=False),
        sa.Column("who_am_i", sa.Integer, nullable=True),
        sa.Column("fingerprint", sa.String(200), nullable=True),
        sa.PrimaryKeyConstraint("session_id", "unit_id", name="pk_session_units"),
        sa.ForeignKeyConstraint(
            ["session_id"], ["sessions.session_id"], name="fk_session_units_session_id_sessions"
        ),
        sa.ForeignKeyConstraint(
            ["unit_id"], ["units.unit_id"], name="fk_session_units_unit_id_units"
        ),
    )
    op.create_index("ix_session_units_unit_id", "session_units", ["unit_id"])
    op.create_table(
        "unit_bindings",
        sa.Column("binding_id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("unit_id", sa.Integer, nullable=False),
        sa.Column("kind", sa.String(16), nullable=False),
        sa.Column("who_am_i", sa.Integer, nullable=True),
        sa.Column("fingerprint", sa.String(200), nullable=True),
        sa.Column("session_id", sa.String(200), nullable=True),
        sa.Column("bench_id", sa.String(200), nullable=False),
        sa.Column("slot", sa.String(200), nullable=False),
        sa.Column("bound_by", sa.String(200), nullable=True),
        sa.Column("bound_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("binding_id", name="pk_unit_bindings"),
        sa.ForeignKeyConstraint(
            ["unit_id"], ["units.unit_id"], name="fk_unit_bindings_unit_id_units"
        ),
        sa.ForeignKeyConstraint(
            ["session_id"], ["sessions.session_id"], name="fk_unit_bindings_session_id_sessions"
        ),
    )
    op.create_index("ix_unit_bindings_unit_id", "unit_bindings", ["unit_id"])
    op.create_index("ix_sessions_created_at", "sessions", ["created_at"])
    _backfill_session_units()


def _backfill_session_units() -> None:
    """Sessions stored before this revision name their units only in their settings."""
    connection = op.get_bind()
    meta = sa.MetaData()
    sessions = sa.Table("sessions", meta, autoload_with=connection)
    units = sa.Table("units", meta, autoload_with=connection)
    session_units = sa.Table("session_units", meta, autoload_with=connection)
    unit_ids = {row.serial: row.unit_id for row in connection.execute(sa.select(units))}
    rows: list[dict[str, Any]] = []
    for session in connection.execute(sa.select(sessions.c.session_id, sessions.c.settings)):
        settings = session.settings
        if isinstance(settings, str):  # a JSON column reflected as text
            settings = json.loads(settings)
        serials = (settings or {}).get("serials") or {}
        seen: set[int] = set()
        for slot, serial in serials.items():
            unit_id = unit_ids.get(serial)
            if unit_id is None or unit_id in seen:
                continue
            seen.add(unit_id)
            rows.append({"session_id": session.session_id, "unit_id": unit_id, "slot": slot})
    if rows:
        connection.execute(sa.insert(session_units), rows)


def downgrade() -> None:
    op.drop_index("ix_sessions_created_at", table_name="sessions")
    op.drop_index("ix_unit_bindings_unit_id", table_name="unit_bindings")
    op.drop_table("unit_bindings")
    op.drop_index("ix_session_units_unit_id", table_name="session_units")
    op.drop_table("session_units")
    with op.batch_alter_table("calibrations") as batch:
        batch.drop_column("retired_by")
        batch.drop_column("retired_reason")
        batch.drop_column("retired_at")
