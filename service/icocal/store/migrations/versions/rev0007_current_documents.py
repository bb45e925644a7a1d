"""Each unit's current calibration document, stored rendered for the line's fetch.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17

Created empty: a unit without a row is fetched the slow way once, which stores its row
(store/_current_document.py). Rendering here would freeze today's renderer into the
migration, which must not change when the renderer does.

Triggers on `calibrations` delete a unit's row whenever a calibration of it is inserted
or retired. This release's writes render the row again later in the same transaction;
a daemon of an earlier release still running on a shared registry (benches upgraded one
at a time) writes calibrations without knowing of this table, and without the triggers
the line would go on being served the document from before its write.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | None = None
depends_on: str | None = None


def upgrade() -> None:
    op.create_table(
        "current_documents",
        sa.Column("unit_id", sa.Integer, autoincrement=False, nullable=False),
        sa.Column("serial", sa.String(200), nullable=False),
        sa.Column("renderer", sa.String(200), nullable=False),
        sa.Column("status", sa.SmallInteger, nullable=False),
        sa.Column("body", sa.Text, nullable=False),
        sa.Column("rendered_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["unit_id"], ["units.unit_id"], name="fk_current_documents_unit_id_units"
        ),
        sa.PrimaryKeyConstraint("unit_id", name="pk_current_documents"),
        sa.UniqueConstraint("serial", name="uq_current_documents_serial"),
    )

    _create_triggers()


_SQLITE_TRIGGERS = (
    "CREATE TRIGGER trg_calibrations_insert_forgets_document AFTER INSERT ON calibrations "
    "BEGIN DELETE FROM current_documents WHERE unit_id = NEW.unit_id; END",
    "CREATE TRIGGER trg_calibrations_retire_forgets_document "
    "AFTER UPDATE OF retired_at ON calibrations "
    "BEGIN DELETE FROM current_documents WHERE unit_id = NEW.unit_id; END",
)
_POSTGRESQL_TRIGGERS = (
    "CREATE FUNCTION icocal_forget_current_document() RETURNS trigger LANGUAGE plpgsql AS "
    "$$ BEGIN DELETE FROM current_documents WHERE unit_id = NEW.unit_id; RETURN NULL; END $$",
    "CREATE TRIGGER trg_calibrations_forget_document "
    "AFTER INSERT OR UPDATE OF retired_at ON calibrations "
    "FOR EACH ROW EXECUTE FUNCTION icocal_forget_current_document()",
)


def _create_triggers() -> None:
    postgresql = op.get_bind().dialect.name == "postgresql"
    for statement in _POSTGRESQL_TRIGGERS if postgresql else _SQLITE_TRIGGERS:
        op.execute(statement)


def downgrade() -> None:
    # Derived data only: every row can be rendered again from the calibrations. The
    # triggers go first: they name the table.
    if op.get_bind().dialect.name == "postgresql":
        op.execute("DROP TRIGGER trg_calibrations_forget_document ON calibrations")
        op.execute("DROP FUNCTION icocal_forget_current_document()")
    else:
        op.execute("DROP TRIGGER trg_calibrations_insert_forgets_document")
        op.execute("DROP TRIGGER trg_calibrations_retire_forgets_document")
    op.drop_table("current_documents")
