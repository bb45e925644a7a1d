"""Refits: a calibration names the session whose archived inputs it was re-fitted from,
and a raw archive keeps the settings its arrays were fitted with.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | None = None
depends_on: str | None = None


def upgrade() -> None:
    # Null for a fit made while its session ran (every calibration stored before 0006).
    with op.batch_alter_table("calibrations") as batch:
        batch.add_column(sa.Column("source_session_id", sa.String(200), nullable=True))
    # Null for archives stored before 0006 (none of them carried fit inputs).
    with op.batch_alter_table("raw_archives") as batch:
        batch.add_column(sa.Column("settings", sa.JSON, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("raw_archives") as batch:
        batch.drop_column("settings")
    with op.batch_alter_table("calibrations") as batch:
        batch.drop_column("source_session_id")
