"""The gyroscope's K from turns between holds, on turns made with a known K."""

from __future__ import annotations

import math

import numpy as np

from icocal.calibration.gyro_rotation import Turn, fit_gyro, integrate

RATE_HZ = 500.0
FULL_SCALE = math.radians(250.0)  # rad/s, the driver's +-250 dps range


def _true_k(rng: np.random.Generator) -> np.ndarray:
    return np.eye(3) + rng.normal(0.0, 0.005, (3, 3))


def _turn(
    rng: np.random.Generator,
    k: np.ndarray,
    b: np.ndarray,
    axis: np.ndarray,
    angle: float,
    *,
    field_frame: np.ndarray,
    seconds: float = 1.5,
) -> Turn:
    """A minimum-jerk turn about a body axis; raw rates such that K (raw + b) is true."""
    n = int(seconds * RATE_HZ)
    s = (np.arange(n) + 0.5) / n
    rate = angle * 30.0 * s**2 * (1.0 - s) ** 2 / seconds  # d/dt of the min-jerk angle
    # A wobbling axis, so the steps do not commute and the integration order matters.
    wobble = 0.2 * np.sin(2 * np.pi * s)[:, None] * np.cross(axis, [0.3, 0.5, 0.8])
    omega = (axis[None] + wobble) * rate[:, None]
    raw = omega @ np.linalg.inv(k).T - b
    d = integrate(omega, 1.0 / RATE_HZ)
    g1 = rng.normal(size=3)
    m1 = rng.normal(size=3)
    return Turn(
        rates=raw,
        dt=1.0 / RATE_HZ,
        gravity_before=9.8 * g1 / np.linalg.norm(g1),
        gravity_after=9.8 * d.T @ g1 / np.linalg.norm(g1),
        gravity_se=1e-4,
        field_before=field_frame.T @ m1,
        field_after=field_frame.T @ (d.T @ m1),
        field_se=1e-3,
    )


def _axes(rng: np.random.Generator, n: int) -> np.ndarray:
    a = rng.normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=1)[:, None]


def _tilt(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_k_and_the_magnetometer_alignment_come_back_from_noise_free_turns() -> None:
    rng = np.random.default_rng(3)
    k, b = _true_k(rng), rng.normal(0.0, 0.02, 3)
    align = _tilt(0.4)  # magnetometer frame turned 0.4 deg from the accelerometer's
    turns = [_turn(rng, k, b, a, math.radians(42.0), field_frame=align) for a in _axes(rng, 14)]
    result = fit_gyro(turns, b, FULL_SCALE)
    assert result.accepted, result.reasons
    np.testing.assert_allclose(result.K, k, atol=2e-5)
    assert abs(result.mag_alignment_deg[2] - 0.4) < 0.01
    assert result.turns_used == 14 and result.turns_saturated == 0
    np.testing.assert_allclose(result.turn_angles_deg, 42.0, atol=0.5)


def test_gravity_alone_pins_k_when_the_axes_vary() -> None:
    rng = np.random.default_rng(4)
    k, b = _true_k(rng), np.zeros(3)
    turns = [
        Turn(t.rates, t.dt, t.gravity_before, t.gravity_after, t.gravity_se)
        for t in (
            _turn(rng, k, b, a, math.radians(60.0), field_frame=np.eye(3)) for a in _axes(rng, 20)
        )
    ]
    result = fit_gyro(turns, b, FULL_SCALE)
    assert result.accepted, result.reasons
    assert result.field_misfit_rms_rad is None
    np.testing.assert_allclose(result.K, k, atol=1e-4)


def test_too_few_turns_small_turns_one_axis_and_saturation_are_refused_by_code() -> None:
    rng = np.random.default_rng(5)
    k, b = _true_k(rng), np.zeros(3)

    def turns(n: int, deg: float, axes: np.ndarray, seconds: float = 1.5) -> list[Turn]:
        return [
            _turn(rng, k, b, a, math.radians(deg), field_frame=np.eye(3), seconds=seconds)
            for a in axes[:n]
        ]

    assert fit_gyro(turns(6, 42, _axes(rng, 6)), b, FULL_SCALE).reasons == ("too_few_rotations",)
    small = fit_gyro(turns(14, 14, _axes(rng, 14)), b, FULL_SCALE)
    assert small.reasons == ("rotations_too_small",)
    one_axis = np.tile(_axes(rng, 1), (14, 1))
    # (K is then not pinned either, so it may also stray out of bounds.)
    assert fit_gyro(turns(14, 42, one_axis), b, FULL_SCALE).reasons[0] == "rotation_axes_degenerate"
    # 180 deg in 0.3 s peaks near 1.9 * 600 deg/s: beyond +-250 dps in every turn.
    fast = fit_gyro(turns(14, 180, _axes(rng, 14), seconds=0.3), b, FULL_SCALE)
    assert fast.turns_saturated == 14
    assert "transitions_saturated" in fast.reasons and "too_few_rotations" in fast.reasons
