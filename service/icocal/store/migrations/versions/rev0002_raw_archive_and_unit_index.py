"""Raw-sample archive table; (unit, sensor, calibrated_at) index for the unit queries.

Revision ID: 0002
Revises: 0001
Create Date: 2026-08-22
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | None = None
depends_on: str | None = None


def upgrade() -> None:
    # Latest / history / in-force lookups all filter on unit and sensor and sort by time.
    op.create_index(
        "ix_calibrations_unit_id_sensor_calibrated_at",
        "calibrations",
        ["unit_id", "sensor", "calibrated_at"],
    )
    op.create_table(
        "raw_archives",
        sa.Column("archive_id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("session_id", sa.String(200), nullable=False),
        sa.Column("device_id", sa.Integer, nullable=True),
        sa.Column("label", sa.String(200), nullable=False),
        sa.Column("array_names", sa.JSON, nullable=False),
        sa.Column("codec", sa.String(32), nullable=False),
        sa.Column("raw_bytes", sa.BigInteger, nullable=False),
        sa.Column("stored_bytes", sa.BigInteger, nullable=False),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("data", sa.LargeBinary, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("archive_id", name="pk_raw_archives"),
        sa.ForeignKeyConstraint(
            ["session_id"], ["sessions.session_id"], name="fk_raw_archives_session_id_sessions"
        ),
        sa.ForeignKeyConstraint(
            ["device_id"], ["devices.device_id"], name="fk_raw_archives_device_id_devices"
        ),
    )
    op.create_index("ix_raw_archives_session_id", "raw_archives", ["session_id"])


def downgrade() -> None:
    op.drop_index("ix_raw_archives_session_id", table_name="raw_archives")
    op.drop_table("raw_archives")
    op.drop_index("ix_calibrations_unit_id_sensor_calibrated_at", table_name="calibrations")
