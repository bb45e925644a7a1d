"""What each sensor physically experiences, and what its imperfect self reports."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.hardware.sim.motion import Motion
from icocal.hardware.sim.perturbations import PerturbationTrack
from icocal.hardware.sim.truth import GroundTruth

FloatArray = NDArray[np.float64]


@dataclass
class Environment:
    """Shared by all devices: the fixture's motion, gravity and the Earth's field."""

    motion: Motion
    track: PerturbationTrack
    gravity_ms2: float
    field_world_ut: FloatArray  # world frame, z up

    def version(self) -> tuple[int, int, int, int]:
        """Changes whenever the scene gains a motion segment or a perturbation.

        Scripts and perturbations are only ever appended, so their counts identify
        the scene; chips use this to know when frames computed ahead are stale.
        """
        t = self.track
        return (len(self.motion.segments), len(t.bumps), len(t.vibrations), len(t.fields))

    def changed_from(self, version: tuple[int, int, int, int]) -> float:
        """The earliest time at which the scene differs from the scene at `version`
        (inf if it does not): an operator's script is planned ahead, so frames computed
        ahead up to that time still hold."""
        segments, bumps, vibrations, fields = version
        return min(
            self.motion.first_start_from(segments),
            self.track.first_effect_from(bumps, vibrations, fields),
        )


@dataclass(frozen=True, slots=True)
class TrueReadings:
    """Physical truth in the device's accelerometer frame (before its errors)."""

    accel: FloatArray  # (N, 3) specific force m/s^2
    gyro: FloatArray  # (N, 3) rad/s
    mag: FloatArray  # (N, 3) uT


def true_readings(
    env: Environment, truth: GroundTruth, t: FloatArray, *, with_accel: bool = True
) -> TrueReadings:
    """with_accel=False skips the rigid-body acceleration (the magnetometer path needs none)."""
    state = env.motion.evaluate(t)
    extra_accel, extra_field = env.track.evaluate(t)
    to_world = state.rotation @ truth.mounting_at(t)  # sensor -> world
    force = extra_accel
    if with_accel:
        force = force + state.point_acceleration(truth.offset_m)
    force[:, 2] += env.gravity_ms2  # still: +g up
    field = extra_field + env.field_world_ut
    # v_sensor = to_world^T v_world, per row
    accel = np.einsum("nji,nj->ni", to_world, force)
    gyro = np.einsum("nji,nj->ni", to_world, state.omega)
    mag = np.einsum("nji,nj->ni", to_world, field)
    return TrueReadings(accel, gyro, mag)


def apply_errors(
    truth: GroundTruth,
    true: TrueReadings,
    temp_c: FloatArray,
    noise: NDArray[np.float64] | None,
    k_inverse: tuple[FloatArray, FloatArray, FloatArray],
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """raw = K^-1 true - b (+ drift + noise), all in the accelerometer frame.

    k_inverse holds the inverses of accel_K, gyro_K and mag_K (computed once per device).
    """
    b_accel = truth.accel_b + np.outer(temp_c - truth.temp_start_c, truth.accel_b_per_c)
    accel = true.accel @ k_inverse[0].T - b_accel
    gyro = true.gyro @ k_inverse[1].T - truth.gyro_b
    mag = true.mag @ k_inverse[2].T - truth.mag_b
    if noise is not None:
        accel += truth.accel_noise * noise[:, 0:3]
        gyro += truth.gyro_noise * noise[:, 3:6]
        mag += truth.mag_noise * noise[:, 6:9]
    return accel, gyro, mag
