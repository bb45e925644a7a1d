"""What the segmenter accepts: the mounting rotation and sample blocks.

Bad input is refused with a ValueError that names the problem. `feed` checks a
block before it changes any state, so a refused block leaves the segmenter as
it was.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from icocal.samples import SampleBlock
from icocal.segmentation.errors import SegmentationError

FloatArray = NDArray[np.float64]


def check_mounting(mounting: FloatArray | None) -> FloatArray:
    """The sensor-to-fixture rotation (identity for None), checked to be proper."""
    if mounting is None:
        return np.eye(3)
    m = np.asarray(mounting, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise SegmentationError(
            f"mounting must be a finite 3x3 rotation matrix, got shape {m.shape}"
        )
    if not np.allclose(m.T @ m, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
        raise SegmentationError("mounting must be a proper rotation (orthonormal, determinant +1)")
    return m


def check_block(block: SampleBlock, device_id: str | None, rate_hz: float) -> None:
    """Refuse a block from another device, at another rate, or with non-finite samples.

    device_id is None before the segmenter's first block; rate_hz is then unused.
    """
    if not (math.isfinite(block.rate_hz) and block.rate_hz > 0):
        raise SegmentationError(f"block rate_hz must be positive, got {block.rate_hz}")
    if device_id is not None:
        if block.device_id != device_id:
            raise SegmentationError(
                f"this segmenter belongs to device {device_id!r}, "
                f"got a block of {block.device_id!r}"
            )
        if abs(block.rate_hz - rate_hz) > 1e-9 * rate_hz:
            raise SegmentationError(
                f"device {device_id!r}: rate changed from {rate_hz} Hz to "
                f"{block.rate_hz} Hz; start a new segmenter"
            )
    # NaN and inf propagate through sums, so one scalar test covers every array.
    total = float(block.accel.sum() + block.gyro.sum() + block.temp.sum() + block.mag.sum())
    if not math.isfinite(total):
        raise SegmentationError(f"device {block.device_id!r}: block has non-finite samples")


def merge_blocks(blocks: list[SampleBlock]) -> SampleBlock:
    """One block holding consecutive blocks' samples (the first one's gap flag)."""
    if len(blocks) == 1:
        return blocks[0]
    first = blocks[0]
    for b in blocks[1:]:
        if b.device_id != first.device_id or b.rate_hz != first.rate_hz:
            raise SegmentationError(
                f"feed_many got blocks of {first.device_id!r} at {first.rate_hz} Hz and of "
                f"{b.device_id!r} at {b.rate_hz} Hz; one segmenter serves one device"
            )
    return SampleBlock(
        first.device_id,
        np.concatenate([b.t for b in blocks]),
        np.concatenate([b.accel for b in blocks]),
        np.concatenate([b.gyro for b in blocks]),
        np.concatenate([b.temp for b in blocks]),
        np.concatenate([b.mag_t for b in blocks]),
        np.concatenate([b.mag for b in blocks]),
        first.first_index,
        first.rate_hz,
        discontinuity=first.discontinuity,
    )
