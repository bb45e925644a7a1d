"""Shared driving code for the segmenter tests."""

from __future__ import annotations

from icocal.segmentation import FaceSegmenter, ProgressEvent
from tests.segmentation.stream import Stream


def feed_all(seg: FaceSegmenter, stream: Stream, block: int = 50) -> list[ProgressEvent]:
    events: list[ProgressEvent] = []
    for b in stream.blocks(block):
        events.extend(seg.feed(b))
    return events
