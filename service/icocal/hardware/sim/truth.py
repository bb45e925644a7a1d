"""Per-device ground truth, in the fit's convention: calibrated = K (raw + b).

`raw` is the reading in physical units as the driver decodes it (m/s^2, rad/s,
uT in the accelerometer frame), so the simulator produces
raw = K^-1 true - b (+ noise, + temperature drift of b), and a perfect fit
recovers exactly these K and b.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from icocal.geometry import rotation_about

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class GroundTruth:
    device_id: str
    accel_K: FloatArray  # noqa: N815 (paper notation), (3, 3)
    accel_b: FloatArray  # (3,) m/s^2
    gyro_K: FloatArray  # noqa: N815 (paper notation), scale and misalignment; see gyro_K_observable
    gyro_b: FloatArray  # (3,) rad/s; the gyro bias is -gyro_b (raw = true + bias at K = I)
    mag_K: FloatArray  # noqa: N815 (paper notation), soft iron and scale, accelerometer frame
    mag_b: FloatArray  # (3,) uT; hard iron is -mag_b
    accel_noise: float  # rms per axis, m/s^2
    gyro_noise: float  # rad/s
    mag_noise: float  # uT
    mounting: FloatArray  # (3, 3) sensor (accelerometer) frame -> fixture frame
    offset_m: FloatArray  # (3,) sensor position in the fixture frame
    rate_error_ppm: float  # true sample rate = nominal * (1 + ppm 1e-6)
    temp_start_c: float
    temp_rise_c: float  # warm-up: T = start + rise (1 - exp(-t / tau))
    temp_tau_s: float
    accel_b_per_c: FloatArray  # (3,) change of accel_b per degC above temp_start_c
    asa: tuple[int, int, int]  # fuse-ROM sensitivity adjustment bytes
    # A board that slips in its holder: from moved_at_s (simulation seconds) on, its
    # mounting is moved_mounting. None: it stays put, as it should.
    moved_at_s: float | None = None
    moved_mounting: FloatArray | None = None

    def mounting_at(self, t: FloatArray) -> FloatArray:
        """The mounting at each time t: (3, 3), or (N, 3, 3) once the board has moved."""
        if self.moved_at_s is None or self.moved_mounting is None:
            return self.mounting
        after = (np.asarray(t) >= self.moved_at_s)[:, None, None]
        out: FloatArray = np.where(after, self.moved_mounting, self.mounting)
        return out

    @property
    def gyro_bias(self) -> FloatArray:
        """Gyro offset in rad/s as a still gyro reads it (for K = I): -gyro_b."""
        out: FloatArray = -self.gyro_b
        return out

    def gyro_K_observable(self) -> FloatArray:  # noqa: N802 (paper notation)
        """The gyroscope K a calibration from this chip's own samples can recover.

        Frame: the accelerometer's *calibrated* frame, i.e. the frame of
        S_a (raw_a + b_a) with S_a = sqrt(K_a^T K_a) the symmetric K a norm-based
        accelerometer fit finds (served as accel.K). With the polar decomposition
        K_a = Q_a S_a, calibrated accel = S_a K_a^-1 true = Q_a^T true, so the
        calibrated frame is the true sensor frame turned by Q_a^T, and a gyro
        calibrated into it must read Q_a^T true_rate = Q_a^T K_g (raw_g + b_g).
        The gyroscope's misalignment to the accelerometer is thus part of this K.

        Time: a fit integrates the rates over the samples' own timestamps
        (first_index / nominal rate), and the chip's clock runs at
        nominal * (1 + rate_error_ppm 1e-6), so the angle per sample it sees
        is larger by that factor; the recoverable K is smaller by it, and is the
        one that integrates correctly against the chip's own sample clock.
        """
        values, vectors = np.linalg.eigh(self.accel_K.T @ self.accel_K)
        s_a = (vectors * np.sqrt(values)) @ vectors.T
        clock = 1.0 + self.rate_error_ppm * 1e-6
        out: FloatArray = s_a @ np.linalg.inv(self.accel_K) @ self.gyro_K / clock
        return out

    def temperature(self, t: FloatArray) -> FloatArray:
        out: FloatArray = self.temp_start_c + self.temp_rise_c * (
            1.0 - np.exp(-np.maximum(t, 0.0) / self.temp_tau_s)
        )
        return out


@dataclass(frozen=True, slots=True)
class TruthSpread:
    """How far the random truths stray from an ideal sensor (1-sigma unless noted)."""

    accel_scale: float = 0.01
    accel_cross: float = 0.005  # 0 for diagonal K
    accel_bias_ms2: float = 0.15
    gyro_bias_rads: float = 0.02
    gyro_scale: float = 0.005
    mag_soft_iron: float = 0.05
    mag_hard_iron_ut: float = 15.0
    accel_noise: float = 0.02  # 250 ug/sqrt(Hz) over ~90 Hz (MPU-9255 DS 3.2)
    gyro_noise: float = 0.002  # 0.01 dps/sqrt(Hz) over ~90 Hz (DS 3.1)
    mag_noise: float = 0.3
    mounting_deg: float = 3.0
    rate_error_ppm: float = 1000.0  # DS 4.15: +-1 % over temperature
    temp_rise_c: float = 3.0
    # 1-sigma per axis of d accel_b / d T in m/s^2 per degC; 0: the truth does not
    # depend on temperature (the default: see docs/calibration.md, "Temperature").
    accel_b_per_c: float = 0.0
    # "spread": a small tilt of mounting_deg (1-sigma) about a random axis, a board
    # glued in roughly square; "random": any orientation at all (uniform on SO(3)), as
    # boards in a real fixture's holders sit (the daemon's default simulation).
    mounting: Literal["spread", "random"] = "spread"
    # Gyroscope axis misalignment (off-diagonal K terms, 1-sigma) relative to the
    # accelerometer's axes. MPU-9255 product specification rev 1.0, 3.1: gyro
    # cross-axis sensitivity +-2 %; a few 1e-3 is the typical part.
    gyro_cross: float = 0.005
    # Warm-up: each chip's die approaches its settled temperature with this time
    # constant (s); the rise and the time constant of each chip differ from these by
    # up to +-WARMUP_VARIATION, so no two chips warm up alike.
    temp_tau_s: float = 300.0

    def __post_init__(self) -> None:
        if self.temp_tau_s <= 0:
            raise ValueError(f"TruthSpread.temp_tau_s must be > 0, got {self.temp_tau_s}")
        if self.mounting not in ("spread", "random"):
            raise ValueError(
                f'TruthSpread.mounting must be "spread" or "random", got {self.mounting!r}'
            )

    @classmethod
    def ideal(cls) -> TruthSpread:
        """No errors, no noise: raw equals true up to quantisation."""
        return cls(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, gyro_cross=0.0)


def random_truth(device_id: str, rng: np.random.Generator, spread: TruthSpread) -> GroundTruth:
    def k_matrix(scale: float, cross: float) -> FloatArray:
        off = rng.normal(0.0, cross, (3, 3)) if cross > 0 else np.zeros((3, 3))
        np.fill_diagonal(off, 0.0)
        diag = np.diag(1.0 + (rng.normal(0.0, scale, 3) if scale > 0 else np.zeros(3)))
        out: FloatArray = diag + off
        return out

    def soft_iron(size: float) -> FloatArray:
        a = rng.normal(0.0, size, (3, 3)) if size > 0 else np.zeros((3, 3))
        out: FloatArray = np.eye(3) + (a + a.T) / 2.0
        return out

    def normal(sigma: float) -> FloatArray:
        return rng.normal(0.0, sigma, 3) if sigma > 0 else np.zeros(3)

    warmup = _warmup_factors(device_id)
    if spread.mounting == "random":
        mount = uniform_rotation(rng)
    else:
        axis = rng.normal(size=3)
        mount = rotation_about(axis, math.radians(rng.normal(0.0, spread.mounting_deg)))
    truth = GroundTruth(
        device_id=device_id,
        accel_K=k_matrix(spread.accel_scale, spread.accel_cross),
        accel_b=normal(spread.accel_bias_ms2),
        gyro_K=k_matrix(spread.gyro_scale, 0.0),
        gyro_b=normal(spread.gyro_bias_rads),
        mag_K=soft_iron(spread.mag_soft_iron),
        mag_b=normal(spread.mag_hard_iron_ut),
        accel_noise=spread.accel_noise,
        gyro_noise=spread.gyro_noise,
        mag_noise=spread.mag_noise,
        mounting=mount,
        offset_m=rng.uniform(-0.02, 0.02, 3),
        rate_error_ppm=float(rng.normal(0.0, spread.rate_error_ppm))
        if spread.rate_error_ppm > 0
        else 0.0,
        temp_start_c=float(rng.uniform(24.0, 30.0)),
        temp_rise_c=spread.temp_rise_c * warmup[0],
        temp_tau_s=spread.temp_tau_s * warmup[1],
        accel_b_per_c=normal(spread.accel_b_per_c),
        asa=(int(rng.integers(150, 200)), int(rng.integers(150, 200)), int(rng.integers(140, 190))),
    )
    # Drawn last, so every other part of a seed's truth is what it was before the
    # gyroscope had a misalignment.
    if spread.gyro_cross > 0:
        cross = rng.normal(0.0, spread.gyro_cross, (3, 3))
        np.fill_diagonal(cross, 0.0)
        truth = dataclasses.replace(truth, gyro_K=truth.gyro_K + cross)
    return truth


# How far one chip's warm-up rise and time constant stray from TruthSpread's (uniform).
WARMUP_VARIATION = 0.2


def _warmup_factors(device_id: str) -> tuple[float, float]:
    """Per-chip factors on the warm-up's rise and time constant.

    Drawn from a generator of the device id, not from the bench's truth stream, so
    the other truths of every seed stay what they were before chips warmed up apart.
    """
    local = np.random.default_rng(zlib.crc32(device_id.encode()))
    rise, tau = 1.0 + local.uniform(-WARMUP_VARIATION, WARMUP_VARIATION, 2)
    return float(rise), float(tau)


def uniform_rotation(rng: np.random.Generator) -> FloatArray:
    """A rotation drawn uniformly (Haar measure) from SO(3).

    A unit quaternion from four independent normals is uniform on the 3-sphere,
    and the double cover maps that to the uniform distribution on rotations
    (Shoemake, Graphics Gems III, 1992).
    """
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    out: FloatArray = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return out
