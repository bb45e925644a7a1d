"""The MQTT outbox on both backends: order, per-bench rows, removal, and bad messages."""

from __future__ import annotations

import pytest

from icocal.store import InvalidRecordError, OutgoingMessage, Registry


def message(n: int, *, retain: bool = False) -> OutgoingMessage:
    return OutgoingMessage("icocal/b/sessions/s/events", f'{{"id":{n}}}'.encode(), 1, retain)


def test_messages_come_back_in_the_order_they_were_queued(registry: Registry) -> None:
    first = registry.outbox.append("bench-a", [message(n) for n in range(3)])
    second = registry.outbox.append("bench-a", [message(3, retain=True)])
    assert first + second == sorted(first + second)
    pending = registry.outbox.pending("bench-a")
    assert [p.message for p in pending] == [
        message(0),
        message(1),
        message(2),
        message(3, retain=True),
    ]
    assert [p.message_id for p in pending] == first + second
    assert [p.message.payload for p in registry.outbox.pending("bench-a", limit=2)] == [
        b'{"id":0}',
        b'{"id":1}',
    ]


def test_each_bench_sees_and_removes_only_its_own_messages(registry: Registry) -> None:
    mine = registry.outbox.append("bench-a", [message(1), message(2)])
    theirs = registry.outbox.append("bench-b", [message(9)])
    assert registry.outbox.count("bench-a") == 2 and registry.outbox.count("bench-b") == 1
    assert registry.outbox.remove("bench-a", [mine[0], *theirs]) == 1  # not bench-b's row
    assert [p.message_id for p in registry.outbox.pending("bench-a")] == [mine[1]]
    assert [p.message_id for p in registry.outbox.pending("bench-b")] == theirs
    assert registry.outbox.remove("bench-a", []) == 0


def test_the_outbox_survives_closing_the_registry(db_url: str) -> None:
    with Registry.open(db_url) as registry:
        ids = registry.outbox.append("bench-a", [message(1), message(2)])
    with Registry.open(db_url) as registry:
        assert [p.message_id for p in registry.outbox.pending("bench-a")] == ids


@pytest.mark.parametrize(
    ("build", "problem"),
    [
        (lambda: OutgoingMessage("", b"x"), "MQTT topic"),
        (lambda: OutgoingMessage("a/b", "text"), "must be bytes"),  # type: ignore[arg-type]
        (lambda: OutgoingMessage("a/b", b"x", qos=3), "QoS"),
        (lambda: OutgoingMessage("a/b", b"x" * (1024 * 1024 + 1)), "the limit is"),
    ],
)
def test_a_malformed_message_is_refused_naming_the_problem(build: object, problem: str) -> None:
    with pytest.raises(InvalidRecordError, match=problem):
        build()  # type: ignore[operator]


def test_nothing_is_queued_when_one_message_of_a_batch_is_refused(registry: Registry) -> None:
    with pytest.raises(InvalidRecordError, match="bench_id"):
        registry.outbox.append(" ", [message(1)])
    assert registry.outbox.count(" ") == 0
