"""Fixture physics: rolls end on the neighbour, the gyro agrees with the rotation."""

from __future__ import annotations

import math
import sys
import threading

import numpy as np
import pytest

from icocal.geometry import ADJACENT_FACE_ANGLE_DEG, Icosahedron
from icocal.hardware.sim import Perturbations, SimBench
from icocal.hardware.sim.motion import Motion, Turn, rotations_about


def test_roll_to_each_neighbour_lands_on_that_face() -> None:
    geo = Icosahedron()
    for target in geo.neighbours(1):
        bench = SimBench.stepped(1)
        script = bench.operator.run([target], hold_s=1.0, transition_s=1.5)
        hold = script.holds[0]
        rot = bench.operator.rotation(hold.t0 + 0.5)
        np.testing.assert_allclose(rot @ geo.normal(target), [0, 0, -1], atol=1e-9)
        assert bench.operator.face(hold.t0 + 0.5) == target
        assert bench.operator.face(hold.t0 - 0.7) is None  # moving
        # the integrated angular velocity is the edge angle
        t = np.linspace(script.t_start, hold.t0, 2001)
        omega = bench.env.motion.evaluate(t).omega
        turned = np.trapezoid(np.linalg.norm(omega, axis=1), t)
        assert turned == pytest.approx(math.radians(ADJACENT_FACE_ANGLE_DEG), rel=1e-5)


def test_gyro_matches_the_numerical_derivative_of_the_rotation() -> None:
    bench = SimBench.stepped(1, seed=4)
    bench.operator.run([2, 9], hold_s=0.5, transition_s=1.5, dance_s=3.0)
    motion = bench.env.motion
    t = np.linspace(0.1, motion.end_time - 0.1, 400)
    dt = 1e-6
    r0 = motion.evaluate(t).rotation
    r1 = motion.evaluate(t + dt).rotation
    skew = (r1 - r0) @ np.transpose(r0, (0, 2, 1)) / dt
    numeric = np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], axis=1)
    np.testing.assert_allclose(motion.evaluate(t).omega, numeric, atol=1e-4, rtol=1e-4)


def test_rolling_keeps_the_pivot_edge_on_the_table() -> None:
    bench = SimBench.stepped(1)
    bench.operator.run([2], hold_s=0.5, transition_s=1.5)
    before = bench.env.motion.evaluate(np.array([-1.0])).centre[0]
    state = bench.env.motion.evaluate(np.array([0.3, 0.75, 1.2, 1.6]))
    np.testing.assert_allclose(state.centre[-1, 2], before[2], atol=1e-12)  # rests again
    assert state.pivot[:3, 2] == pytest.approx(0.0, abs=1e-12)  # edge on the table
    assert state.centre[1, 2] > before[2]  # the centre rises over the edge


def test_perturbations_add_bumps_and_field_episodes() -> None:
    bench = SimBench.stepped(1, seed=6)
    spec = Perturbations(bumps_per_hold=3, mag_disturbances_per_hold=1, vibration_ms2=0.2)
    bench.operator.run([1, 2], hold_s=4.0, transition_s=1.5, perturbations=spec)
    track = bench.env.track
    assert track.bumps and track.fields and len(track.vibrations) == 2
    t = np.linspace(0, bench.operator.end_time, 20000)
    accel, field = track.evaluate(t)
    assert np.abs(accel).max() > 1.0
    assert np.linalg.norm(field, axis=1).max() == pytest.approx(30.0, rel=1e-3)


def test_bad_face_numbers_are_refused() -> None:
    bench = SimBench.stepped(1)
    with pytest.raises(ValueError, match=r"1\.\.20"):
        bench.operator.run([21])
    with pytest.raises(ValueError, match="random"):
        bench.operator.run("sideways")


def test_a_motion_read_while_another_thread_appends_never_sees_a_later_segment() -> None:
    # A triggered session's operator appends segments from the event loop while the
    # bus threads evaluate the motion. Segment j turns by STEP about z over [j, j + 0.5]
    # and the fixture then rests until j + 1, so at j + 0.75 it must show exactly j + 1
    # steps whatever is appended meanwhile. A reader that saw the new segments with the
    # old start times would take the new last segment's end pose for that rest.
    step, count = 0.1, 3000
    z, centre = np.array([0.0, 0.0, 1.0]), np.zeros(3)
    motion = Motion(np.eye(3), centre, None)
    done = threading.Event()
    wrong: list[tuple[int, int]] = []

    def append() -> None:
        rotation = np.eye(3)
        for j in range(count):
            motion.append(Turn(j, j + 0.5, rotation, centre, z, step, centre, None, None))
            rotation = rotations_about(z, np.array([step]))[0] @ rotation
        done.set()

    def read() -> None:
        while not done.is_set():
            end = motion.end_time
            if end == -math.inf:
                continue
            j = round(end - 0.5)  # the segment that ends at `end`
            t = np.array([end + 0.25])
            seen = motion.evaluate(t).rotation[0]
            turned = round(math.atan2(seen[1, 0], seen[0, 0]) / step)
            expected = round(math.atan2(math.sin((j + 1) * step), math.cos((j + 1) * step)) / step)
            if turned != expected:
                wrong.append((j, turned))

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible
    try:
        threads = [threading.Thread(target=append), threading.Thread(target=read)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(60)
    finally:
        sys.setswitchinterval(interval)
    assert done.is_set() and len(motion.segments) == count
    assert wrong == []


def test_before_a_script_planned_ahead_the_fixture_rests_on_its_face() -> None:
    # The operator plans its first move 0.5 s ahead; until then the fixture lies where
    # it was, for the face as for the motion, not on the face the script ends on.
    bench = SimBench.stepped(1)
    bench.operator.run([2], hold_s=1.0, transition_s=1.0)
    bench.clock.advance(5.0)
    script = bench.operator.run([7, 12], hold_s=1.0, transition_s=1.0, start_delay_s=0.5)
    wait = script.t_start - 0.25
    assert bench.operator.face(wait) == 2
    motion = bench.env.motion
    np.testing.assert_allclose(
        motion.evaluate(np.array([wait])).rotation[0], motion.evaluate(np.array([4.0])).rotation[0]
    )
    assert bench.operator.face(script.holds[-1].t0 + 0.5) == 12
