"""The hand-held dance: the field sweeps the sphere, at hand speed, and ends where it began."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from icocal.geometry import Icosahedron
from icocal.hardware.sim import DEFAULT_FIELD_UT, SimBench, TruthSpread
from icocal.hardware.sim.dance import DancePlan
from icocal.hardware.sim.motion import Dance, Motion
from icocal.hardware.sim.operator import DANCE_MAX_RATE
from icocal.segmentation.coverage import healpix_ring_index

FloatArray = NDArray[np.float64]
GEOMETRY = Icosahedron()
MAG_RATE_HZ = 100.0  # AK8963 continuous mode 2, as the driver configures it
NSIDE = 4  # the segmenter's default grid: 192 cells
MIN_SAMPLES = 3  # a cell counts as filled with this many samples (SegmenterConfig default)


def _dance_bench(dance_s: float, *, seed: int = 0, start_face: int = 1) -> tuple[SimBench, Dance]:
    bench = SimBench.stepped(1, seed=seed, start_face=start_face)
    bench.operator.run([start_face], hold_s=1.0, transition_s=1.0, dance_s=dance_s)
    dance = next(s for s in bench.env.motion.segments if isinstance(s, Dance))
    return bench, dance


def _field_in_fixture(motion: Motion, t: FloatArray, field: FloatArray) -> FloatArray:
    """R(t)^T m per row: the field as the fixture sees it."""
    out: FloatArray = np.einsum("nji,j->ni", motion.evaluate(t).rotation, field)
    return out


def _coverage(directions: FloatArray, mounting: FloatArray) -> float:
    """Fraction of HEALPix cells with >= 3 samples of the field in the sensor frame."""
    sensor = directions @ mounting  # rows: M^T v
    counts = np.bincount(healpix_ring_index(sensor, NSIDE), minlength=12 * NSIDE**2)
    return float(np.mean(counts >= MIN_SAMPLES))


def _mag_times(dance: Dance) -> FloatArray:
    return np.arange(dance.t0, dance.t1, 1.0 / MAG_RATE_HZ)


def _quaternion_rotation(q: tuple[float, float, float, float]) -> FloatArray:
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


_GAUSS = st.floats(-1.0, 1.0, allow_nan=False)
# a normalised 4-vector of independent components is close enough to uniform on SO(3)
# for a property test, and it reaches every rotation
_QUATERNIONS = st.tuples(_GAUSS, _GAUSS, _GAUSS, _GAUSS).filter(
    lambda q: 0.2 < math.sqrt(sum(c * c for c in q)) <= 1.0
)


@pytest.fixture(scope="module")
def dance20() -> tuple[SimBench, Dance]:
    return _dance_bench(20.0)


@settings(max_examples=30, deadline=None)
@given(q=_QUATERNIONS, face=st.integers(1, 20))
def test_a_20_s_dance_alone_covers_nearly_the_whole_sphere_for_any_mounting(
    q: tuple[float, float, float, float], face: int
) -> None:
    bench, dance = _dance_bench(20.0, start_face=face)
    field = np.array(DEFAULT_FIELD_UT)
    seen = _field_in_fixture(bench.env.motion, _mag_times(dance), field)
    assert _coverage(seen, _quaternion_rotation(q)) >= 0.9


def test_several_random_mountings_drawn_by_the_bench() -> None:
    # The same check with the bench's own uniformly drawn mountings and its field.
    bench = SimBench.stepped(6, seed=12, spread=TruthSpread(mounting="random"))
    bench.operator.run([1], hold_s=1.0, transition_s=1.0, dance_s=20.0)
    dance = next(s for s in bench.env.motion.segments if isinstance(s, Dance))
    seen = _field_in_fixture(bench.env.motion, _mag_times(dance), bench.field_world_ut)
    fractions = [_coverage(seen, bench.truth(d).mounting) for d in bench.refs]
    assert min(fractions) >= 0.95, fractions
    # the check has teeth: a 5 s dance, under the same rate limit, covers far less
    short_bench, short = _dance_bench(5.0)
    seen = _field_in_fixture(short_bench.env.motion, _mag_times(short), bench.field_world_ut)
    assert _coverage(seen, np.eye(3)) < 0.5


def test_peak_rate_stays_at_hand_speed_and_the_long_dance_uses_it() -> None:
    for dance_s in (1.0, 2.0, 3.0, 5.0, 12.0, 20.0, 40.0):
        bench, dance = _dance_bench(dance_s)
        t = np.linspace(dance.t0, dance.t1, 40001)
        rate = np.linalg.norm(bench.env.motion.evaluate(t).omega, axis=1)
        assert rate.max() <= DANCE_MAX_RATE * (1 + 1e-9), dance_s
        assert rate.max() == pytest.approx(dance.plan.peak_rate, rel=1e-3)
    _, dance = _dance_bench(20.0)
    assert dance.plan.peak_rate > math.radians(150)  # 20 s is just enough: it must hurry


def test_the_field_never_spins_about_itself(dance20: tuple[SimBench, Dance]) -> None:
    # omega . m = 0: every bit of turning moves the field over the sphere
    bench, dance = dance20
    t = np.linspace(dance.t0, dance.t1, 5001)
    omega = bench.env.motion.evaluate(t).omega
    field = np.array(DEFAULT_FIELD_UT) / np.linalg.norm(DEFAULT_FIELD_UT)
    assert np.abs(omega @ field).max() < 1e-9


def test_rotation_and_angular_velocity_are_continuous_at_both_ends(
    dance20: tuple[SimBench, Dance],
) -> None:
    bench, dance = dance20
    motion = bench.env.motion
    eps = 1e-7
    for edge in (dance.t0, dance.t1):
        a, b = motion.evaluate(np.array([edge - eps])), motion.evaluate(np.array([edge + eps]))
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-9)
        np.testing.assert_allclose(a.omega, b.omega, atol=1e-9)
        np.testing.assert_allclose(a.omega, 0.0, atol=1e-9)  # at rest on either side
    # inside: no jumps anywhere; at 0.1 ms steps omega changes by at most alpha dt
    t = np.arange(dance.t0, dance.t1, 1e-4)
    state = motion.evaluate(t)
    step = np.linalg.norm(np.diff(state.omega, axis=0), axis=1)
    alpha = np.linalg.norm(state.alpha, axis=1)
    assert step.max() <= 1.01 * alpha.max() * 1e-4 + 1e-12
    assert alpha.max() < 40.0  # rad/s^2: brisk for a hand, far from a jolt


def test_dance_ends_at_rest_on_the_face_it_started_from_and_the_script_goes_on() -> None:
    for face in (1, 7, 20):
        bench, dance = _dance_bench(20.0, start_face=face)
        op = bench.operator
        start = op.rotation(dance.t0)
        np.testing.assert_allclose(op.rotation(dance.t1), start, atol=1e-12)
        assert op.face(dance.t1 + 0.1) == face
        assert op.face(dance.t0 + 10.0) is None  # moving in between
        # halfway the fixture is far from its start pose: it really tumbled
        mid = op.rotation(0.5 * (dance.t0 + dance.t1))
        assert np.degrees(np.arccos((np.trace(mid.T @ start) - 1) / 2)) > 90
        # the operator carries on from the same face: a roll lands on the neighbour
        target = int(GEOMETRY.neighbours(face)[0])
        hold = op.run([target], hold_s=1.0, transition_s=1.5).holds[0]
        down = op.rotation(hold.t0 + 0.5) @ GEOMETRY.normal(target)
        np.testing.assert_allclose(down, [0, 0, -1], atol=1e-9)


def test_gyro_and_angular_acceleration_match_numerical_derivatives(
    dance20: tuple[SimBench, Dance],
) -> None:
    bench, dance = dance20
    motion = bench.env.motion
    t = np.linspace(dance.t0 + 1e-3, dance.t1 - 1e-3, 997)
    dt = 1e-6
    s0, s1 = motion.evaluate(t), motion.evaluate(t + dt)
    skew = (s1.rotation - s0.rotation) @ np.transpose(s0.rotation, (0, 2, 1)) / dt
    numeric = np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)
    np.testing.assert_allclose(s0.omega, numeric, atol=1e-4)
    np.testing.assert_allclose(s0.alpha, (s1.omega - s0.omega) / dt, atol=1e-3)
    # the accelerometer's rigid-body term is the second derivative of the point's path
    offset = np.array([0.02, -0.01, 0.03])
    h = 1e-5  # alpha steps where the spiral meets the way back; keep the stencil short
    pos = [motion.evaluate(t + k * h) for k in (-1, 0, 1)]
    xyz = [p.centre + p.rotation @ offset for p in pos]
    numeric_accel = (xyz[0] - 2 * xyz[1] + xyz[2]) / h**2
    np.testing.assert_allclose(pos[1].point_acceleration(offset), numeric_accel, atol=2e-3)


def test_the_dance_is_deterministic_and_draws_nothing_from_the_bench_rng() -> None:
    a = SimBench.stepped(1, seed=5)
    b = SimBench.stepped(1, seed=5)
    sa = a.operator.run("random", hold_s=0.5, transition_s=1.0, dance_s=6.0)
    sb = b.operator.run("random", hold_s=0.5, transition_s=1.0, dance_s=6.0)
    t = np.linspace(0, sa.t_end, 3001)
    np.testing.assert_array_equal(
        a.env.motion.evaluate(t).rotation, b.env.motion.evaluate(t).rotation
    )
    # the next random walk is the same as without a dance: the stream is untouched
    c = SimBench.stepped(1, seed=5)
    c.operator.run("random", hold_s=0.5, transition_s=1.0)
    assert a.operator.run("random").faces == c.operator.run("random").faces
    assert sa.faces == sb.faces


def test_an_operator_told_another_field_sweeps_that_field() -> None:
    field = (12.0, -30.0, 45.0)  # upward and with a declination: far from the default
    bench = SimBench.stepped(1, seed=2, field_ut=field)  # the bench tells its operator
    bench.operator.run([1], hold_s=1.0, transition_s=1.0, dance_s=20.0)
    dance = next(s for s in bench.env.motion.segments if isinstance(s, Dance))
    seen = _field_in_fixture(bench.env.motion, _mag_times(dance), np.array(field))
    assert _coverage(seen, np.eye(3)) >= 0.95
    # planned around the default field instead, the same tumble leaves gaps
    default = SimBench.stepped(1, seed=2, field_ut=field)
    default.operator.field_world_ut = np.array(DEFAULT_FIELD_UT)
    default.operator.run([1], hold_s=1.0, transition_s=1.0, dance_s=20.0)
    seen = _field_in_fixture(default.env.motion, _mag_times(dance), np.array(field))
    assert _coverage(seen, np.eye(3)) < 0.9


def test_bad_dance_settings_are_refused() -> None:
    rot, centre = GEOMETRY.resting_rotation(1, 0.0), np.zeros(3)
    with pytest.raises(ValueError, match="field direction"):
        Dance.create(0.0, 5.0, rot, centre, field_world=np.zeros(3), max_rate=1.0)
    with pytest.raises(ValueError, match="duration"):
        DancePlan.create(0.0, 1.0)
    with pytest.raises(ValueError, match="max_rate"):
        DancePlan.create(5.0, 0.0)
