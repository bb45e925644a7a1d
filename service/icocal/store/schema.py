"""The registry's tables as SQLAlchemy Core metadata (the shape at the newest migration).

The migration scripts under migrations/versions/ spell their tables out on their own, as
migrations must not change when this module does; a test compares the migrated database with
this metadata so the two cannot drift apart.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import sqlalchemy as sa
from sqlalchemy.engine import Dialect

NAMING = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}
ID_LEN = 200


class UtcDateTime(sa.types.TypeDecorator[datetime]):
    """Aware UTC datetimes on both backends (SQLite keeps no zone, so store UTC and re-attach)."""

    impl = sa.DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> Any:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime reached the registry; records must be UTC-aware")
        utc = value.astimezone(UTC)
        return utc.replace(tzinfo=None) if dialect.name == "sqlite" else utc

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=UTC)
        return value.astimezone(UTC)


metadata = sa.MetaData(naming_convention=NAMING)

benches = sa.Table(
    "benches",
    metadata,
    sa.Column("bench_id", sa.String(ID_LEN), primary_key=True),
    sa.Column("description", sa.Text, nullable=False),
    sa.Column("created_at", UtcDateTime, nullable=False),
)

devices = sa.Table(
    "devices",
    metadata,
    sa.Column("device_id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("bench_id", sa.String(ID_LEN), sa.ForeignKey("benches.bench_id"), nullable=False),
    sa.Column("slot", sa.String(ID_LEN), nullable=False),
    sa.Column("fingerprint", sa.String(ID_LEN), nullable=False),
    sa.Column("created_at", UtcDateTime, nullable=False),
    sa.UniqueConstraint("bench_id", "slot", "fingerprint"),
)

units = sa.Table(
    "units",
    metadata,
    sa.Column("unit_id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("serial", sa.String(ID_LEN), nullable=False, unique=True),
    sa.Column("created_at", UtcDateTime, nullable=False),
)

sessions = sa.Table(
    "sessions",
    metadata,
    sa.Column("session_id", sa.String(ID_LEN), primary_key=True),
    sa.Column("bench_id", sa.String(ID_LEN), sa.ForeignKey("benches.bench_id"), nullable=False),
    sa.Column("state", sa.String(16), nullable=False),
    sa.Column("settings", sa.JSON, nullable=False),
    sa.Column("created_at", UtcDateTime, nullable=False),
    sa.Column("updated_at", UtcDateTime, nullable=False),
    sa.Column("started_at", UtcDateTime, nullable=True),
    sa.Column("finished_at", UtcDateTime, nullable=True),
    sa.Column("state_reason", sa.Text, nullable=True),
    sa.Index(None, "bench_id", "state"),
    # Revision 0003: the session list pages through creation times.
    sa.Index(None, "created_at"),
)

face_captures = sa.Table(
    "face_captures",
    metadata,
    sa.Column("capture_id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column(
        "session_id", sa.String(ID_LEN), sa.ForeignKey("sessions.session_id"), nullable=False
    ),
    sa.Column("device_id", sa.Integer, sa.ForeignKey("devices.device_id"), nullable=False),
    sa.Column("face", sa.Integer, nullable=False),
    sa.Column("attempt", sa.Integer, nullable=False),
    sa.Column("stats", sa.JSON, nullable=False),
    sa.Column("captured_at", UtcDateTime, nullable=False),
    sa.UniqueConstraint("session_id", "device_id", "face", "attempt"),
)

calibrations = sa.Table(
    "calibrations",
    metadata,
    sa.Column("calibration_id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("idempotency_key", sa.String(ID_LEN), nullable=False, unique=True),
    sa.Column("content_digest", sa.String(64), nullable=False),
    sa.Column("unit_id", sa.Integer, sa.ForeignKey("units.unit_id"), nullable=False),
    sa.Column("sensor", sa.String(8), nullable=False),
    sa.Column("model", sa.String(64), nullable=False),
    sa.Column("k_matrix", sa.JSON, nullable=False),
    sa.Column("b_vector", sa.JSON, nullable=False),
    sa.Column("gyro_bias", sa.JSON, nullable=True),
    sa.Column("accepted", sa.Boolean, nullable=False),
    sa.Column("reasons", sa.JSON, nullable=False),
    sa.Column("quality", sa.JSON, nullable=False),
    sa.Column("session_id", sa.String(ID_LEN), sa.ForeignKey("sessions.session_id")),
    sa.Column("device_id", sa.Integer, sa.ForeignKey("devices.device_id")),
    sa.Column("software_version", sa.String(ID_LEN), nullable=False),
    sa.Column("bench_id", sa.String(ID_LEN), sa.ForeignKey("benches.bench_id"), nullable=False),
    sa.Column("fixture_id", sa.String(ID_LEN), nullable=False),
    sa.Column("device_fingerprint", sa.String(ID_LEN), nullable=False),
    sa.Column("input_digest", sa.String(128), nullable=False),
    sa.Column("temp_min_c", sa.Double, nullable=True),
    sa.Column("temp_max_c", sa.Double, nullable=True),
    sa.Column("reference_magnitude", sa.Double, nullable=True),
    # Revision 0003: the sensor's mounting in the fixture (3x3, sensor -> fixture frame).
    sa.Column("mounting", sa.JSON, nullable=True),
    # Revision 0005: how the samples were taken (records.AcquisitionSetup); null before.
    sa.Column("acquisition", sa.JSON, nullable=True),
    # Revision 0006: set when re-fitted from the archived inputs of that session.
    sa.Column("source_session_id", sa.String(ID_LEN), nullable=True),
    sa.Column("calibrated_at", UtcDateTime, nullable=False),
    sa.Column("stored_at", UtcDateTime, nullable=False),
    # Revision 0003: an administrator's withdrawal; a retired row is kept but never current.
    sa.Column("retired_at", UtcDateTime, nullable=True),
    sa.Column("retired_reason", sa.Text, nullable=True),
    sa.Column("retired_by", sa.String(ID_LEN), nullable=True),
    sa.Index(None, "session_id"),
    # Revision 0002: every unit query walks (unit, sensor) newest first.
    sa.Index(None, "unit_id", "sensor", "calibrated_at"),
)

# Revision 0002: compressed raw samples kept for re-fitting later.
raw_archives = sa.Table(
    "raw_archives",
    metadata,
    sa.Column("archive_id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column(
        "session_id", sa.String(ID_LEN), sa.ForeignKey("sessions.session_id"), nullable=False
    ),
    sa.Column("device_id", sa.Integer, sa.ForeignKey("devices.device_id"), nullable=True),
    sa.Column("label", sa.String(ID_LEN), nullable=False),
    sa.Column("array_names", sa.JSON, nullable=False),
    sa.Column("codec", sa.String(32), nullable=False),
    sa.Column("raw_bytes", sa.BigInteger, nullable=False),
    sa.Column("stored_bytes", sa.BigInteger, nullable=False),
    sa.Column("sha256", sa.String(64), nullable=False),
    sa.Column("data", sa.LargeBinary, nullable=False),
    sa.Column("created_at", UtcDateTime, nullable=False),
    # Revision 0006: how the arrays were fitted (the settings a refit re-uses), or null.
    sa.Column("settings", sa.JSON, nullable=True),
    sa.Index(None, "session_id"),
)

# Revision 0003: the units a session calibrates, and on which chip (filter by serial).
session_units = sa.Table(
    "session_units",
    metadata,
    sa.Column(
        "session_id",
        sa.String(ID_LEN),
        sa.ForeignKey("sessions.session_id"),
        primary_key=True,
    ),
    sa.Column("unit_id", sa.Integer, sa.ForeignKey("units.unit_id"), primary_key=True),
    sa.Column("slot", sa.String(ID_LEN), nullable=False),
    sa.Column("who_am_i", sa.Integer, nullable=True),
    sa.Column("fingerprint", sa.String(ID_LEN), nullable=True),
    sa.Index(None, "unit_id"),
)

# Revision 0003: every binding of a serial to a chip; the newest is the one in force.
unit_bindings = sa.Table(
    "unit_bindings",
    metadata,
    sa.Column("binding_id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("unit_id", sa.Integer, sa.ForeignKey("units.unit_id"), nullable=False),
    sa.Column("kind", sa.String(16), nullable=False),  # "bound" or "rebound"
    sa.Column("who_am_i", sa.Integer, nullable=True),
    sa.Column("fingerprint", sa.String(ID_LEN), nullable=True),
    sa.Column("session_id", sa.String(ID_LEN), sa.ForeignKey("sessions.session_id")),
    sa.Column("bench_id", sa.String(ID_LEN), nullable=False),
    sa.Column("slot", sa.String(ID_LEN), nullable=False),
    sa.Column("bound_by", sa.String(ID_LEN), nullable=True),
    sa.Column("bound_at", UtcDateTime, nullable=False),
    sa.Index(None, "unit_id"),
)

# Revision 0005: messages for the plant's MQTT broker, kept until the broker has
# acknowledged them (daemon/publish/). Each bench drains only its own rows, oldest first.
mqtt_outbox = sa.Table(
    "mqtt_outbox",
    metadata,
    sa.Column("message_id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("bench_id", sa.String(ID_LEN), nullable=False),
    sa.Column("topic", sa.Text, nullable=False),
    sa.Column("payload", sa.LargeBinary, nullable=False),
    sa.Column("qos", sa.SmallInteger, nullable=False),
    sa.Column("retain", sa.Boolean, nullable=False),
    sa.Column("created_at", UtcDateTime, nullable=False),
    sa.Index(None, "bench_id", "message_id"),
)

# Revision 0007: each unit's current fetch as the bytes the API serves (store/
# _current_document.py), rewritten in every transaction that changes which calibrations
# are current. `renderer` names the code that rendered it: a row of another renderer (an
# older software version) is rendered again on its next fetch. No row: not rendered yet
# (a unit of a registry from before 0007) or no calibration at all.
current_documents = sa.Table(
    "current_documents",
    metadata,
    sa.Column(
        "unit_id", sa.Integer, sa.ForeignKey("units.unit_id"), primary_key=True, autoincrement=False
    ),
    sa.Column("serial", sa.String(ID_LEN), nullable=False, unique=True),
    sa.Column("renderer", sa.String(ID_LEN), nullable=False),
    sa.Column("status", sa.SmallInteger, nullable=False),  # 200 a document, 409 refused
    sa.Column("body", sa.Text, nullable=False),
    sa.Column("rendered_at", UtcDateTime, nullable=False),
)
