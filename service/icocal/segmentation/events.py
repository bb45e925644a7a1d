"""Typed values the segmenter hands out: captures, progress events, refusals."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from icocal.segmentation.coverage import MagCoverage
from icocal.segmentation.stats import ChannelStats


class PoseState(Enum):
    """Where the fixture is in the collect-one-face cycle."""

    MOVING = "moving"  # not still (or no full window yet)
    SETTLING = "settling"  # still, waiting out the settle time
    CAPTURING = "capturing"  # holding a face, samples go into its means
    CAPTURED = "captured"  # at rest on a face that is already captured
    STILL = "still"  # at rest, nothing to capture (no declaration / not on a face)


class RefusalCode(Enum):
    """Why a declared face (triggered mode) was not captured."""

    WRONG_FACE = "wrong_face"  # gravity says another face is down
    NOT_ON_A_FACE = "not_on_a_face"  # gravity is far from every face normal
    ALREADY_CAPTURED = "already_captured"
    CAPTURE_IN_PROGRESS = "capture_in_progress"


class DeclareStatus(Enum):
    PENDING = "pending"  # checked against gravity once the fixture has settled
    REFUSED = "refused"


@dataclass(frozen=True, slots=True)
class DeclareResult:
    """Answer of `FaceSegmenter.declare_face`; refusals after settling come as events."""

    face: int
    status: DeclareStatus
    code: RefusalCode | None = None
    reason: str = ""


@dataclass(frozen=True, slots=True)
class FaceCapture:
    """One held face: statistics of the still samples of the hold.

    accel/gyro are (3,) in the sensor frame (gyro mean = gyro bias estimate);
    mag (3,) in uT over the magnetometer samples inside the hold; temp (1,).
    excluded: samples of the hold left out because a bump disturbed them.
    angle_deg: angle between measured down and the face's normal (fixture frame).
    """

    face: int
    n: int
    t_start: float
    t_end: float
    accel: ChannelStats
    gyro: ChannelStats
    mag: ChannelStats
    temp: ChannelStats
    excluded: int
    angle_deg: float

    @property
    def gyro_bias(self) -> ChannelStats:
        return self.gyro


@dataclass(frozen=True, slots=True)
class PoseUpdate:
    """State change, or capture progress (at most every progress_interval_s)."""

    device_id: str
    t: float
    state: PoseState
    face: int | None
    fraction: float  # of the hold, while CAPTURING; 1.0 when CAPTURED; else 0.0


@dataclass(frozen=True, slots=True)
class FaceCaptured:
    device_id: str
    t: float
    capture: FaceCapture
    faces_captured: int


@dataclass(frozen=True, slots=True)
class FaceRefused:
    device_id: str
    t: float
    face: int
    code: RefusalCode
    reason: str
    measured_face: int | None
    angle_deg: float  # between measured down and the declared face's normal


@dataclass(frozen=True, slots=True)
class CoverageUpdate:
    device_id: str
    t: float
    coverage: MagCoverage


@dataclass(frozen=True, slots=True)
class Complete:
    """Required faces captured and magnetometer coverage reached (sent once)."""

    device_id: str
    t: float
    faces: tuple[int, ...]
    coverage: MagCoverage


ProgressEvent = PoseUpdate | FaceCaptured | FaceRefused | CoverageUpdate | Complete
