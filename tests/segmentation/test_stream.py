"""The test stream generator itself: its gyro agrees with its orientation."""

import numpy as np

from icocal.geometry import Icosahedron
from tests.segmentation.stream import StreamBuilder, random_rotation


def test_gyro_matches_the_turning_gravity_direction() -> None:
    # Noise-free: d(accel)/dt = -omega x accel in the sensor frame. The tumble
    # starts at full rate (a step), so the few samples at that joint are skipped.
    mounting = random_rotation(np.random.default_rng(3))
    b = StreamBuilder(mounting=mounting, accel_noise=0.0, gyro_noise=0.0, gyro_bias_dps=(0, 0, 0))
    b.rest(1, 0.2).roll_to(2, 1.5).tumble(2.0)
    s = b.build()
    dt = 1.0 / s.rate_hz
    derivative = (s.accel[2:] - s.accel[:-2]) / (2 * dt)
    predicted = -np.cross(s.gyro[1:-1], s.accel[1:-1])
    error = np.linalg.norm(derivative - predicted, axis=1)
    assert np.count_nonzero(error > 0.01 * np.max(np.abs(predicted))) <= 2


def test_roll_to_a_neighbour_turns_by_the_adjacent_face_angle() -> None:
    fx = Icosahedron()
    b = StreamBuilder(accel_noise=0.0, gyro_noise=0.0, gyro_bias_dps=(0, 0, 0))
    b.rest(1, 0.1).roll_to(fx.neighbours(1)[0], 1.0)
    s = b.build()
    turned = np.degrees(np.sum(np.linalg.norm(s.gyro, axis=1)) / s.rate_hz)
    assert abs(turned - 41.81) < 0.2
