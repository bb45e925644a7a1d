"""Deterministic sample streams of an icosahedron fixture, for the segmenter tests.

A stand-in until the register-level simulated bench exists: rigid-body
kinematics of the fixture (rests, rolls over an edge, tumbles, bumps), a sensor
mounted with a known rotation, white noise at MPU-9255 levels, a fixed Earth
field. The gyro reads the true angular velocity of the orientation used for
the accelerometer and magnetometer, so all three channels agree.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from icocal.geometry import Icosahedron, rotation_about, rotation_between
from icocal.samples import SampleBlock
from icocal.segmentation.config import SegmenterConfig

FloatArray = NDArray[np.float64]
G = 9.80665
DOWN = np.array([0.0, 0.0, -1.0])
_NOISE = SegmenterConfig()


@dataclass(frozen=True)
class RestTruth:
    """A stretch during which the fixture rests on face (indices into the stream)."""

    face: int
    start: int
    stop: int
    accel: FloatArray  # noiseless specific force, sensor frame, m/s^2


@dataclass
class Stream:
    t: FloatArray
    accel: FloatArray
    gyro: FloatArray
    temp: FloatArray
    mag_index: NDArray[np.int64]  # sample indices that carry a magnetometer reading
    mag: FloatArray
    rate_hz: float
    rests: list[RestTruth]
    lost: list[tuple[int, int]] = field(default_factory=list)

    def blocks(self, size: int, device_id: str = "imu0") -> Iterator[SampleBlock]:
        """Cut into SampleBlocks of `size` samples; lost ranges become discontinuities."""
        n = self.t.shape[0]
        start = 0
        gap = False
        while start < n:
            hit = [b for a, b in self.lost if a <= start < b]
            if hit:
                start, gap = max(hit), True
                continue
            stop = min([start + size, *(a for a, _ in self.lost if start < a)])
            sel = slice(start, stop)
            m0, m1 = np.searchsorted(self.mag_index, [start, stop])
            yield SampleBlock(
                device_id,
                self.t[sel].copy(),
                self.accel[sel].copy(),
                self.gyro[sel].copy(),
                self.temp[sel].copy(),
                self.t[self.mag_index[m0:m1]].copy(),
                self.mag[m0:m1].copy(),
                start,
                self.rate_hz,
                discontinuity=gap,
            )
            start, gap = stop, False


class StreamBuilder:
    """Script the fixture's motion, then `build()` the sensor readings."""

    def __init__(
        self,
        *,
        mounting: FloatArray | None = None,
        fixture: Icosahedron | None = None,
        rate_hz: float = 500.0,
        seed: int = 0,
        earth_field_ut: tuple[float, float, float] = (21.0, 0.0, -42.0),
        gyro_bias_dps: tuple[float, float, float] = (1.5, -2.0, 0.7),
        mag_bias_ut: tuple[float, float, float] = (6.0, -4.0, 3.0),
        accel_noise: float = _NOISE.accel_noise_std,
        gyro_noise: float = _NOISE.gyro_noise_std,
        mag_noise_ut: float = 0.4,
        mag_every: int = 5,
    ) -> None:
        self.mounting = np.eye(3) if mounting is None else np.asarray(mounting)
        self.fixture = fixture or Icosahedron()
        self.rate = rate_hz
        self.rng = np.random.default_rng(seed)
        self.earth = np.asarray(earth_field_ut, dtype=np.float64)
        self.gyro_bias = np.radians(np.asarray(gyro_bias_dps, dtype=np.float64))
        self.mag_bias = np.asarray(mag_bias_ut, dtype=np.float64)
        self.accel_noise = accel_noise
        self.gyro_noise = gyro_noise
        self.mag_noise = mag_noise_ut
        self.mag_every = mag_every
        self._rot: list[FloatArray] = []
        self._omega: list[FloatArray] = []  # fixture frame, rad/s
        self._rests: list[tuple[int, int, int]] = []
        self._bumps: list[tuple[int, int, FloatArray]] = []
        self._lost: list[tuple[int, int]] = []
        self._n = 0
        self._current: FloatArray | None = None

    def _count(self, seconds: float) -> int:
        return max(1, round(seconds * self.rate))

    def _append(self, rot: FloatArray, omega: FloatArray) -> None:
        self._rot.append(rot)
        self._omega.append(omega)
        self._n += rot.shape[0]
        self._current = rot[-1]

    def rest(self, face: int, seconds: float, yaw_rad: float = 0.0) -> StreamBuilder:
        if self._current is None:
            self._current = self.fixture.resting_rotation(face, yaw_rad)
        down, _ = self.fixture.down_face(self._current.T @ np.array([0.0, 0.0, G]))
        if down != face:
            raise ValueError(f"fixture rests on face {down}, cannot rest on {face}; roll first")
        n = self._count(seconds)
        self._rests.append((face, self._n, self._n + n))
        self._append(np.repeat(self._current[None], n, axis=0), np.zeros((n, 3)))
        return self

    def roll_to(self, face: int, seconds: float = 1.5) -> StreamBuilder:
        """Smallest rotation that puts face down (one edge roll for a neighbour)."""
        assert self._current is not None, "rest on a face before rolling"
        start = self._current
        if float((start @ self.fixture.normal(face)) @ DOWN) < -0.9:
            # Nearly upside down: the turn axis is ill-defined, go via a side.
            half = rotation_about(np.array([1.0, 0.0, 0.0]), math.pi / 2) @ start
            self._turn(half, seconds / 2)
            start, seconds = half, seconds / 2
        target = rotation_between(start @ self.fixture.normal(face), DOWN) @ start
        return self._turn(target, seconds)

    def tilt(self, degrees: float, seconds: float = 0.3) -> StreamBuilder:
        """Rock the resting fixture by a small angle about a horizontal axis."""
        assert self._current is not None
        target = rotation_about(np.array([1.0, 0.0, 0.0]), math.radians(degrees)) @ self._current
        return self._turn(target, seconds)

    def _turn(self, target: FloatArray, seconds: float) -> StreamBuilder:
        assert self._current is not None
        start = self._current
        q = target @ start.T
        angle = math.acos(max(-1.0, min(1.0, (np.trace(q) - 1.0) / 2.0)))
        n = self._count(seconds)
        if angle < 1e-12:
            return self.hold_pose(seconds)
        axis = np.array([q[2, 1] - q[1, 2], q[0, 2] - q[2, 0], q[1, 0] - q[0, 1]])
        axis /= np.linalg.norm(axis)
        s = (np.arange(n) + 1.0) / n
        # Smooth profile: angular rate rises from and falls back to zero.
        progress = s - np.sin(2 * math.pi * s) / (2 * math.pi)
        rate = angle * (1.0 - np.cos(2 * math.pi * s)) / (n / self.rate)
        rots = _rotations(axis, angle * progress) @ start
        omega_fixture = rate[:, None] * (start.T @ axis)[None, :]
        self._append(rots, omega_fixture)
        return self

    def hold_pose(self, seconds: float) -> StreamBuilder:
        assert self._current is not None
        n = self._count(seconds)
        self._append(np.repeat(self._current[None], n, axis=0), np.zeros((n, 3)))
        return self

    def tumble(
        self,
        seconds: float,
        rate_a_dps: float = 60.0,
        rate_b_dps: float = 23.0,
        rate_c_dps: float = 9.0,
    ) -> StreamBuilder:
        """Turn about world z, x and y at once, R = Rz(a t) Rx(b t) Ry(c t) R0.

        With three incommensurate rates every direction is eventually reached.
        """
        assert self._current is not None
        start = self._current
        n = self._count(seconds)
        tt = np.arange(1, n + 1) / self.rate
        wa, wb, wc = (math.radians(r) for r in (rate_a_dps, rate_b_dps, rate_c_dps))
        z, x, y = np.eye(3)[2], np.eye(3)[0], np.eye(3)[1]
        rz = _rotations(z, wa * tt)
        rzx = rz @ _rotations(x, wb * tt)
        rots = rzx @ _rotations(y, wc * tt) @ start
        # omega_world = wa z + wb Rz x + wc Rz Rx y (columns of the partial products)
        omega_world = wa * z[None, :] + wb * rz[:, :, 0] + wc * rzx[:, :, 1]
        omega = np.einsum("nji,nj->ni", rots, omega_world)
        self._append(rots, omega)
        return self

    def bump(self, at_s: float, seconds: float = 0.1, peak: float = 1.5) -> StreamBuilder:
        """A one-sided knock (half sine of horizontal acceleration) at time at_s."""
        i0 = round(at_s * self.rate)
        n = self._count(seconds)
        direction = np.array([1.0, 0.5, 0.3])
        self._bumps.append((i0, n, peak * direction / np.linalg.norm(direction)))
        return self

    def lose(self, at_s: float, seconds: float) -> StreamBuilder:
        """Samples lost in transfer (the block after them is a discontinuity)."""
        i0 = round(at_s * self.rate)
        self._lost.append((i0, i0 + self._count(seconds)))
        return self

    @property
    def duration_s(self) -> float:
        return self._n / self.rate

    def build(self) -> Stream:
        rot = np.concatenate(self._rot)
        omega = np.concatenate(self._omega)
        n = rot.shape[0]
        m_t = self.mounting.T  # fixture -> sensor
        ext = np.zeros((n, 3))
        for i0, m, acc in self._bumps:
            shape = np.sin(math.pi * (np.arange(m) + 0.5) / m)
            ext[i0 : i0 + m] += shape[:, None] * acc[None, :]
        specific_world = ext + np.array([0.0, 0.0, G])
        # sensor = M^T R^T v_world
        accel_true = np.einsum("ij,njk,nk->ni", m_t, rot.transpose(0, 2, 1), specific_world)
        gyro_true = omega @ m_t.T
        rng = self.rng
        accel = accel_true + rng.normal(0.0, self.accel_noise, (n, 3))
        gyro = gyro_true + self.gyro_bias + rng.normal(0.0, self.gyro_noise, (n, 3))
        t = np.arange(n) / self.rate
        temp = 31.0 + 0.002 * t + rng.normal(0.0, 0.02, n)
        mag_index = np.arange(0, n, self.mag_every, dtype=np.int64)
        field_sensor = np.einsum("ij,njk,k->ni", m_t, rot[mag_index].transpose(0, 2, 1), self.earth)
        mag = field_sensor + self.mag_bias + rng.normal(0.0, self.mag_noise, field_sensor.shape)
        rests = []
        for face, a, b in self._rests:
            truth = m_t @ rot[a].T @ np.array([0.0, 0.0, G])
            rests.append(RestTruth(face, a, b, truth))
        return Stream(t, accel, gyro, temp, mag_index, mag, self.rate, rests, list(self._lost))


def _rotations(axis: FloatArray, angles: FloatArray) -> FloatArray:
    """Rodrigues' formula for many angles about one unit axis: (n, 3, 3)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s = np.sin(angles)[:, None, None]
    c = (1.0 - np.cos(angles))[:, None, None]
    rots: FloatArray = np.eye(3)[None] + s * k[None] + c * (k @ k)[None]
    return rots


def random_rotation(rng: np.random.Generator) -> FloatArray:
    """A uniformly random proper rotation (QR of a Gaussian matrix)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    rot: FloatArray = q
    return rot
