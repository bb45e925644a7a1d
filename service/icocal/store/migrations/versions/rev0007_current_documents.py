"""Each unit's current calibration document, stored rendered for the line's fetch.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17

Created empty: a unit without a row is fetched the slow way once, which stores its row
(store/_current_document.py). Rendering here would freeze today's renderer into the
migration, which must not change when the renderer does.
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


def downgrade() -> None:
    # Derived data only: every row can be rendered again from the calibrations.
    op.drop_table("current_documents")
