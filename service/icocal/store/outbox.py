"""The MQTT outbox: messages a bench has to deliver to the plant's broker, oldest first.

A message is written here before the publisher hands it to the broker and removed only
once the broker has acknowledged it (QoS 1 PUBACK), so a broker that is down, or a daemon
that stops, loses nothing: the next connection sends what is left, in `message_id` order.
Delivery is therefore at least once; a subscriber may see a message twice after a crash.
Rows belong to one bench: benches sharing a PostgreSQL registry never send each other's.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import sqlalchemy as sa

from icocal.store.errors import InvalidRecordError
from icocal.store.records import require_text
from icocal.store.schema import mqtt_outbox

# Far above any calibration document (a few kB) or event; a bug, not a plant, makes more.
MAX_PAYLOAD_BYTES = 1024 * 1024
MAX_TOPIC_CHARS = 1024  # MQTT allows 65535 bytes; ours are prefix/bench/kind/id/leaf


@dataclass(frozen=True)
class OutgoingMessage:
    """One MQTT PUBLISH to make: where, what, and how."""

    topic: str
    payload: bytes
    qos: int = 1
    retain: bool = False

    def __post_init__(self) -> None:
        require_text("MQTT topic", self.topic, max_len=MAX_TOPIC_CHARS)
        if not isinstance(self.payload, bytes):
            raise InvalidRecordError(f"MQTT payload must be bytes, got {type(self.payload)}")
        if len(self.payload) > MAX_PAYLOAD_BYTES:
            raise InvalidRecordError(
                f"MQTT payload for {self.topic} is {len(self.payload)} bytes, "
                f"the limit is {MAX_PAYLOAD_BYTES}"
            )
        if self.qos not in (0, 1, 2):
            raise InvalidRecordError(f"MQTT QoS must be 0, 1 or 2, got {self.qos!r}")


@dataclass(frozen=True)
class QueuedMessage:
    """A message in the outbox, under the id that orders it."""

    message_id: int
    message: OutgoingMessage
    created_at: datetime


Transaction = Callable[[], AbstractContextManager[sa.Connection]]


class Outbox:
    """The outbox table of one registry; each method is one transaction (blocking I/O)."""

    def __init__(
        self, read: Transaction, write: Transaction, clock: Callable[[], datetime]
    ) -> None:
        self._read = read
        self._write = write
        self._clock = clock

    def append(self, bench_id: str, messages: Sequence[OutgoingMessage]) -> list[int]:
        """Queue `messages` in order, in one transaction; returns their ids (ascending)."""
        require_text("bench_id", bench_id)
        now = self._clock()
        ids: list[int] = []
        with self._write() as c:
            for m in messages:
                # One row at a time: RETURNING of a multi-row insert does not promise
                # the rows' order on every backend, and the order is the point here.
                ids.append(
                    c.execute(
                        sa.insert(mqtt_outbox)
                        .values(
                            bench_id=bench_id,
                            topic=m.topic,
                            payload=m.payload,
                            qos=m.qos,
                            retain=m.retain,
                            created_at=now,
                        )
                        .returning(mqtt_outbox.c.message_id)
                    ).scalar_one()
                )
        return ids

    def pending(self, bench_id: str, limit: int = 100) -> list[QueuedMessage]:
        """The oldest `limit` messages of the bench, oldest first."""
        query = (
            sa.select(mqtt_outbox)
            .where(mqtt_outbox.c.bench_id == bench_id)
            .order_by(mqtt_outbox.c.message_id)
            .limit(limit)
        )
        with self._read() as c:
            return list(_queued(c.execute(query)))

    def remove(self, bench_id: str, message_ids: Sequence[int]) -> int:
        """Drop delivered messages; returns how many were still there."""
        if not message_ids:
            return 0
        statement = sa.delete(mqtt_outbox).where(
            mqtt_outbox.c.bench_id == bench_id, mqtt_outbox.c.message_id.in_(list(message_ids))
        )
        with self._write() as c:
            return int(c.execute(statement).rowcount)

    def count(self, bench_id: str) -> int:
        query = sa.select(sa.func.count()).where(mqtt_outbox.c.bench_id == bench_id)
        with self._read() as c:
            return int(c.execute(query).scalar_one())


def _queued(rows: sa.Result[Any]) -> Iterator[QueuedMessage]:
    for row in rows:
        yield QueuedMessage(
            row.message_id,
            OutgoingMessage(row.topic, bytes(row.payload), row.qos, bool(row.retain)),
            row.created_at,
        )
