"""The sensor's mounting in the fixture, with each calibration's provenance.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | None = None
depends_on: str | None = None


def upgrade() -> None:
    # Nullable: calibrations stored before it have no mounting recorded.
    with op.batch_alter_table("calibrations") as batch:
        batch.add_column(sa.Column("mounting", sa.JSON, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("calibrations") as batch:
        batch.drop_column("mounting")
