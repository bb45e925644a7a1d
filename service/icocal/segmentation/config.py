"""Settings of the face segmenter, with defaults derived from the sensor's noise.

The stillness limits are expressed as a multiple of the white noise the
MPU-9255 itself produces with its digital low-pass filter, so that a fixture
at rest passes comfortably and a hand on the fixture does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from icocal.segmentation.errors import SegmentationError
from icocal.units import STANDARD_GRAVITY
from icocal.vocabulary import FACE_COUNT

# MPU-9255 product specification rev 1.0, accelerometer table: noise power
# spectral density 300 ug/sqrt(Hz). (Our driver notes quote 250 ug/sqrt(Hz);
# the larger figure is used so the default limit errs on the permissive side.)
ACCEL_NOISE_DENSITY_UG = 300.0
# MPU-9255 product specification rev 1.0, gyroscope table: rate noise spectral
# density 0.01 dps/sqrt(Hz).
GYRO_NOISE_DENSITY_DPS = 0.01
# MPU-9255 register map, CONFIG / ACCEL_CONFIG2: DLPF_CFG = 1 gives 184 Hz, the
# widest filter below the 250 Hz Nyquist limit at 500 Hz. The default errs on the
# noisy (permissive) side; the daemon passes the bandwidth its driver actually set
# (DLPF_CFG = 2, 92 Hz, by default).
DEFAULT_DLPF_BANDWIDTH_HZ = 184.0
# MPU-9255 product specification rev 1.0, gyroscope table: initial zero-rate
# output tolerance +-5 dps per axis; before any face has measured the bias the
# rate test must let that through (|b| <= 5 * sqrt(3) = 8.7 dps).
GYRO_ZRO_TOLERANCE_DPS = 5.0
# Peng et al. 2022, Section III-B: a pose change is an included angle of more
# than 38 degrees between gravity directions (adjacent faces: 41.81 degrees).
PAPER_POSE_CHANGE_DEG = 38.0
# Peng et al. 2022, Section V: each face is held for 10 s.
PAPER_HOLD_S = 10.0


class SegmenterMode(Enum):
    """AUTO captures every new face it sees; TRIGGERED only faces the caller declares."""

    AUTO = "auto"
    TRIGGERED = "triggered"


@dataclass(frozen=True)
class SegmenterConfig:
    """All tunables of `FaceSegmenter`; see docs/segmentation.md for the reasoning."""

    mode: SegmenterMode = SegmenterMode.AUTO
    hold_s: float = PAPER_HOLD_S
    settle_s: float = 0.5
    window_s: float = 0.2
    accel_noise_density_ug: float = ACCEL_NOISE_DENSITY_UG
    gyro_noise_density_dps: float = GYRO_NOISE_DENSITY_DPS
    dlpf_bandwidth_hz: float = DEFAULT_DLPF_BANDWIDTH_HZ
    # Allowed windowed standard deviation, as a multiple of the datasheet noise.
    still_noise_factor: float = 3.0
    gyro_rate_limit_unknown_bias_dps: float = 2.0 * GYRO_ZRO_TOLERANCE_DPS
    gyro_rate_limit_dps: float = 2.0
    pose_change_deg: float = PAPER_POSE_CHANGE_DEG
    face_match_max_deg: float = 15.0
    bump_max_s: float = 1.0
    bump_max_tilt_deg: float = 2.0
    required_faces: int = FACE_COUNT
    mag_nside: int = 4
    mag_keep_per_cell: int = 32
    mag_cell_min_samples: int = 3
    mag_coverage_required: float = 0.8
    mag_center_ut: tuple[float, float, float] = (0.0, 0.0, 0.0)
    face_numbering: tuple[int, ...] | None = None
    progress_interval_s: float = 0.5
    # Longest span between two captures whose gyroscope samples are kept for the
    # gyroscope's K (segmentation/transitions.py states the memory this bounds).
    transition_max_s: float = 20.0
    seed: int = 0

    def __post_init__(self) -> None:
        positive = {
            "hold_s": self.hold_s,
            "settle_s": self.settle_s,
            "window_s": self.window_s,
            "accel_noise_density_ug": self.accel_noise_density_ug,
            "gyro_noise_density_dps": self.gyro_noise_density_dps,
            "dlpf_bandwidth_hz": self.dlpf_bandwidth_hz,
            "still_noise_factor": self.still_noise_factor,
            "gyro_rate_limit_unknown_bias_dps": self.gyro_rate_limit_unknown_bias_dps,
            "gyro_rate_limit_dps": self.gyro_rate_limit_dps,
            "bump_max_s": self.bump_max_s,
            "bump_max_tilt_deg": self.bump_max_tilt_deg,
            "progress_interval_s": self.progress_interval_s,
            "transition_max_s": self.transition_max_s,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise SegmentationError(
                    f"SegmenterConfig.{name} must be a positive number, got {value}"
                )
        if not 0 < self.pose_change_deg < 180:
            raise SegmentationError(
                f"pose_change_deg must be in (0, 180), got {self.pose_change_deg}"
            )
        if not 0 < self.face_match_max_deg <= 90:
            raise SegmentationError(
                f"face_match_max_deg must be in (0, 90], got {self.face_match_max_deg}"
            )
        if not 0 <= self.required_faces <= FACE_COUNT:
            raise SegmentationError(
                f"required_faces must be 0..{FACE_COUNT}, got {self.required_faces}"
            )
        if not 1 <= self.mag_nside <= 64:
            raise SegmentationError(f"mag_nside must be 1..64, got {self.mag_nside}")
        if 12 * self.mag_nside**2 < 80 and self.mag_coverage_required > 0:
            raise SegmentationError(
                f"mag_nside={self.mag_nside} gives {12 * self.mag_nside**2} cells; "
                "use at least 3 (108 cells) for a meaningful coverage figure"
            )
        if self.mag_keep_per_cell < 1:
            raise SegmentationError(f"mag_keep_per_cell must be >= 1, got {self.mag_keep_per_cell}")
        if self.mag_cell_min_samples < 1:
            raise SegmentationError(
                f"mag_cell_min_samples must be >= 1, got {self.mag_cell_min_samples}"
            )
        if not 0 <= self.mag_coverage_required <= 1:
            raise SegmentationError(
                f"mag_coverage_required must be in [0, 1], got {self.mag_coverage_required}"
            )
        if len(self.mag_center_ut) != 3 or not all(math.isfinite(c) for c in self.mag_center_ut):
            raise SegmentationError(
                f"mag_center_ut must be three finite numbers, got {self.mag_center_ut}"
            )

    @property
    def accel_noise_std(self) -> float:
        """White-noise standard deviation per accelerometer axis in m/s^2."""
        density = self.accel_noise_density_ug * 1e-6 * STANDARD_GRAVITY
        return density * math.sqrt(self.dlpf_bandwidth_hz)

    @property
    def gyro_noise_std(self) -> float:
        """White-noise standard deviation per gyroscope axis in rad/s."""
        return math.radians(self.gyro_noise_density_dps * math.sqrt(self.dlpf_bandwidth_hz))

    @property
    def accel_var_limit(self) -> float:
        """Largest sum of the three windowed accelerometer variances that counts as still."""
        return 3.0 * (self.still_noise_factor * self.accel_noise_std) ** 2

    @property
    def gyro_var_limit(self) -> float:
        """Largest sum of the three windowed gyroscope variances that counts as still."""
        return 3.0 * (self.still_noise_factor * self.gyro_noise_std) ** 2
