"""Initial registry schema: benches, devices, units, sessions, face captures, calibrations.

Revision ID: 0001
Revises:
Create Date: 2026-08-22
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | None = None
depends_on: str | None = None

ID = sa.String(200)
WHEN = sa.DateTime(timezone=True)


def upgrade() -> None:
    op.create_table(
        "benches",
        sa.Column("bench_id", ID, nullable=False),
        sa.Column("description", sa.Text, nullable=False),
        sa.Column("created_at", WHEN, nullable=False),
        sa.PrimaryKeyConstraint("bench_id", name="pk_benches"),
    )
    op.create_table(
        "units",
        sa.Column("unit_id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("serial", ID, nullable=False),
        sa.Column("created_at", WHEN, nullable=False),
        sa.PrimaryKeyConstraint("unit_id", name="pk_units"),
        sa.UniqueConstraint("serial", name="uq_units_serial"),
    )
    op.create_table(
        "devices",
        sa.Column("device_id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("bench_id", ID, nullable=False),
        sa.Column("slot", ID, nullable=False),
        sa.Column("fingerprint", ID, nullable=False),
        sa.Column("created_at", WHEN, nullable=False),
        sa.PrimaryKeyConstraint("device_id", name="pk_devices"),
        sa.ForeignKeyConstraint(
            ["bench_id"], ["benches.bench_id"], name="fk_devices_bench_id_benches"
        ),
        sa.UniqueConstraint(
            "bench_id", "slot", "fingerprint", name="uq_devices_bench_id_slot_fingerprint"
        ),
    )
    op.create_table(
        "sessions",
        sa.Column("session_id", ID, nullable=False),
        sa.Column("bench_id", ID, nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("settings", sa.JSON, nullable=False),
        sa.Column("created_at", WHEN, nullable=False),
        sa.Column("updated_at", WHEN, nullable=False),
        sa.Column("started_at", WHEN, nullable=True),
        sa.Column("finished_at", WHEN, nullable=True),
        sa.Column("state_reason", sa.Text, nullable=True),
        sa.PrimaryKeyConstraint("session_id", name="pk_sessions"),
        sa.ForeignKeyConstraint(
            ["bench_id"], ["benches.bench_id"], name="fk_sessions_bench_id_benches"
        ),
    )
    op.create_index("ix_sessions_bench_id_state", "sessions", ["bench_id", "state"])
    op.create_table(
        "face_captures",
        sa.Column("capture_id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("session_id", ID, nullable=False),
        sa.Column("device_id", sa.Integer, nullable=False),
        sa.Column("face", sa.Integer, nullable=False),
        sa.Column("attempt", sa.Integer, nullable=False),
        sa.Column("stats", sa.JSON, nullable=False),
        sa.Column("captured_at", WHEN, nullable=False),
        sa.PrimaryKeyConstraint("capture_id", name="pk_face_captures"),
        sa.ForeignKeyConstraint(
            ["session_id"], ["sessions.session_id"], name="fk_face_captures_session_id_sessions"
        ),
        sa.ForeignKeyConstraint(
            ["device_id"], ["devices.device_id"], name="fk_face_captures_device_id_devices"
        ),
        sa.UniqueConstraint(
            "session_id",
            "device_id",
            "face",
            "attempt",
            name="uq_face_captures_session_id_device_id_face_attempt",
        ),
    )
    op.create_table(
        "calibrations",
        sa.Column("calibration_id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("idempotency_key", ID, nullable=False),
        sa.Column("content_digest", sa.String(64), nullable=False),
        sa.Column("unit_id", sa.Integer, nullable=False),
        sa.Column("sensor", sa.String(8), nullable=False),
        sa.Column("model", sa.String(64), nullable=False),
        sa.Column("k_matrix", sa.JSON, nullable=False),
        sa.Column("b_vector", sa.JSON, nullable=False),
        sa.Column("gyro_bias", sa.JSON, nullable=True),
        sa.Column("accepted", sa.Boolean, nullable=False),
        sa.Column("reasons", sa.JSON, nullable=False),
        sa.Column("quality", sa.JSON, nullable=False),
        sa.Column("session_id", ID, nullable=True),
        sa.Column("device_id", sa.Integer, nullable=True),
        sa.Column("software_version", ID, nullable=False),
        sa.Column("bench_id", ID, nullable=False),
        sa.Column("fixture_id", ID, nullable=False),
        sa.Column("device_fingerprint", ID, nullable=False),
        sa.Column("input_digest", sa.String(128), nullable=False),
        sa.Column("temp_min_c", sa.Double, nullable=True),
        sa.Column("temp_max_c", sa.Double, nullable=True),
        sa.Column("reference_magnitude", sa.Double, nullable=True),
        sa.Column("calibrated_at", WHEN, nullable=False),
        sa.Column("stored_at", WHEN, nullable=False),
        sa.PrimaryKeyConstraint("calibration_id", name="pk_calibrations"),
        sa.UniqueConstraint("idempotency_key", name="uq_calibrations_idempotency_key"),
        sa.ForeignKeyConstraint(
            ["unit_id"], ["units.unit_id"], name="fk_calibrations_unit_id_units"
        ),
        sa.ForeignKeyConstraint(
            ["session_id"], ["sessions.session_id"], name="fk_calibrations_session_id_sessions"
        ),
        sa.ForeignKeyConstraint(
            ["device_id"], ["devices.device_id"], name="fk_calibrations_device_id_devices"
        ),
        sa.ForeignKeyConstraint(
            ["bench_id"], ["benches.bench_id"], name="fk_calibrations_bench_id_benches"
        ),
    )
    op.create_index("ix_calibrations_session_id", "calibrations", ["session_id"])


def downgrade() -> None:
    op.drop_index("ix_calibrations_session_id", table_name="calibrations")
    op.drop_table("calibrations")
    op.drop_table("face_captures")
    op.drop_index("ix_sessions_bench_id_state", table_name="sessions")
    op.drop_table("sessions")
    op.drop_table("devices")
    op.drop_table("units")
    op.drop_table("benches")
