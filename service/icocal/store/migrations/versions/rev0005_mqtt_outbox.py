"""MQTT outbox for the plant broker; calibrations record how their samples were taken.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | None = None
depends_on: str | None = None


def upgrade() -> None:
    # What the exports state beside the numbers (ranges, DLPF, rate, axis frame, ASA);
    # null for calibrations stored before.
    op.add_column("calibrations", sa.Column("acquisition", sa.JSON, nullable=True))
    op.create_table(
        "mqtt_outbox",
        sa.Column("message_id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("bench_id", sa.String(200), nullable=False),
        sa.Column("topic", sa.Text, nullable=False),
        sa.Column("payload", sa.LargeBinary, nullable=False),
        sa.Column("qos", sa.SmallInteger, nullable=False),
        sa.Column("retain", sa.Boolean, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("message_id", name="pk_mqtt_outbox"),
    )
    # A bench reads its own rows oldest first.
    op.create_index("ix_mqtt_outbox_bench_id_message_id", "mqtt_outbox", ["bench_id", "message_id"])


def downgrade() -> None:
    op.drop_index("ix_mqtt_outbox_bench_id_message_id", table_name="mqtt_outbox")
    op.drop_table("mqtt_outbox")
    with op.batch_alter_table("calibrations") as batch:
        batch.drop_column("acquisition")
