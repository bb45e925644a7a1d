"""Streaming pose segmentation and face capture (one segmenter per device)."""

from icocal.segmentation.config import SegmenterConfig, SegmenterMode
from icocal.segmentation.coverage import MagCoverage, MagReservoir, healpix_ring_index
from icocal.segmentation.errors import SegmentationError
from icocal.segmentation.events import (
    Complete,
    CoverageUpdate,
    DeclareResult,
    DeclareStatus,
    FaceCapture,
    FaceCaptured,
    FaceRefused,
    PoseState,
    PoseUpdate,
    ProgressEvent,
    RefusalCode,
)
from icocal.segmentation.segmenter import FaceSegmenter
from icocal.segmentation.stats import ChannelStats, RunningStats
from icocal.segmentation.stillness import StillnessDetector

__all__ = [
    "ChannelStats",
    "Complete",
    "CoverageUpdate",
    "DeclareResult",
    "DeclareStatus",
    "FaceCapture",
    "FaceCaptured",
    "FaceRefused",
    "FaceSegmenter",
    "MagCoverage",
    "MagReservoir",
    "PoseState",
    "PoseUpdate",
    "ProgressEvent",
    "RefusalCode",
    "RunningStats",
    "SegmentationError",
    "SegmenterConfig",
    "SegmenterMode",
    "StillnessDetector",
    "healpix_ring_index",
]
