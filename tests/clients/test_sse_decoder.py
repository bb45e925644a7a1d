"""The client's server-sent-events decoder against the stream format's rules."""

import pytest

from icocal_client import CoveragePayload, DevicePayload, ResponseError, StatePayload
from icocal_client._events import SSEDecoder


def _events(text: str) -> list[tuple[int, str, dict[str, object]]]:
    decoder = SSEDecoder()
    out = []
    for line in text.split("\n"):
        event = decoder.feed(line)
        if event is not None:
            out.append((event.id, event.type, event.data))
    return out


def test_ids_types_data_comments_and_retry() -> None:
    decoder = SSEDecoder()
    stream = 'retry: 2000\n\n: keep-alive\n\nid: 3\nevent: face\ndata: {"face": 7}\n\n'
    events = [e for line in stream.split("\n") if (e := decoder.feed(line)) is not None]
    assert [(e.id, e.type, e.data) for e in events] == [(3, "face", {"face": 7})]
    assert decoder.retry_ms == 2000


def test_the_last_event_id_carries_over_to_events_without_one() -> None:
    # An event with no id field keeps the last id seen, so a client resuming with it
    # does not start over from 0 (WHATWG HTML, "last event ID buffer").
    stream = 'id: 5\nevent: state\ndata: {"a": 1}\n\nevent: pose\ndata: {"b": 2}\n\n'
    assert _events(stream) == [(5, "state", {"a": 1}), (5, "pose", {"b": 2})]


def test_type_resets_between_events_and_multiline_data_joins() -> None:
    stream = 'event: face\ndata: {"x":\ndata: 1}\n\ndata: [1, 2]\n\ndata: not json\n\n'
    assert _events(stream) == [
        (0, "face", {"x": 1}),
        (0, "message", {"value": [1, 2]}),
        (0, "message", {"text": "not json"}),
    ]


def test_known_types_decode_into_their_models_and_a_mismatch_is_a_response_error() -> None:
    stream = (
        'id: 1\nevent: coverage\ndata: {"device_id":"d","fraction":0.5,"later":1}\n\n'
        'id: 2\nevent: sparkle\ndata: {"x":1}\n\n'
        'id: 3\nevent: coverage\ndata: {"device_id":"d"}\n\n'
    )
    decoder = SSEDecoder()
    events = [e for line in stream.split("\n") if (e := decoder.feed(line)) is not None]
    # A field added within /v1 is ignored; a type this client does not know is None.
    assert events[0].payload() == CoveragePayload(device_id="d", fraction=0.5)
    assert events[1].payload() is None
    with pytest.raises(ResponseError, match="coverage event 3"):
        events[2].payload()


def test_events_of_a_daemon_that_left_null_fields_out_still_decode() -> None:
    # Daemons before the typed events sent a first state event without `reason` and a
    # collected device without it; a newer client reads both as reason None.
    stream = (
        'id: 1\nevent: state\ndata: {"state":"pending"}\n\n'
        'id: 2\nevent: device\ndata: {"device_id":"d","state":"collected"}\n\n'
    )
    decoder = SSEDecoder()
    events = [e for line in stream.split("\n") if (e := decoder.feed(line)) is not None]
    assert events[0].payload() == StatePayload(state="pending", reason=None)
    assert events[1].payload() == DevicePayload(device_id="d", state="collected", reason=None)
