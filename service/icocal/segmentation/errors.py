"""The segmentation's one error (its place in the tree: `icocal.errors`)."""

from __future__ import annotations

from icocal.errors import IcocalError


class SegmentationError(IcocalError, ValueError):
    """A segmenter set up or fed with values it cannot use: a configuration out of range,
    a mounting that is not a rotation, a block with non-finite samples or a changed rate,
    a face declared outside triggered mode.

    Also a ValueError: it is always a value the caller passed in.
    """
