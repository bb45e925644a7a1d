"""The segmenter on the register-level simulated bench, checked against its ground truth.

Everything goes through the real path: emulated chips -> simulated bus -> Mpu9255
driver (FIFO bursts, decode) -> FaceSegmenter, with the mounting rotations drawn
uniformly from SO(3) and the operator visiting faces in a random order.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from icocal.geometry import Icosahedron
from icocal.hardware.sim import Perturbations, Script, SimBench, TruthSpread
from icocal.segmentation import (
    FaceCaptured,
    FaceRefused,
    FaceSegmenter,
    PoseState,
    PoseUpdate,
    RefusalCode,
    SegmenterConfig,
    SegmenterMode,
)
from tests.integration.session import Session, true_raw_accel

RANDOM_MOUNTING = TruthSpread(mounting="random")
GEOMETRY = Icosahedron()


def _segmenter_factory(bench: SimBench, **config: object):  # type: ignore[no-untyped-def]
    def make(dev_id: str) -> FaceSegmenter:
        truth = bench.truth(dev_id)
        # The hard-iron offset is known to the simulator; a real run would pass the
        # previous calibration's estimate (docs/segmentation.md, known limits).
        centre = tuple(float(c) for c in -truth.mag_b)
        cfg = SegmenterConfig(mag_center_ut=centre, **config)  # type: ignore[arg-type]
        return FaceSegmenter(cfg, mounting=truth.mounting)

    return make


def _hold_at(script: Script, t_sim: float) -> int | None:
    for hold in script.holds:
        if hold.t0 <= t_sim <= hold.t1:
            return hold.face
    return None


def _neighbour_walk(rng: np.random.Generator, start: int, length: int) -> list[int]:
    walk = [start]
    while len(walk) < length:
        fresh = [f for f in GEOMETRY.neighbours(walk[-1]) if f not in walk]
        walk.append(int(rng.choice(fresh)))
    return walk


# --------------------------------------------------------------- all twenty faces
class FullRun:
    def __init__(self) -> None:
        self.bench = SimBench.stepped(2, seed=21, spread=RANDOM_MOUNTING, record_truth=True)
        self.session = Session(self.bench, _segmenter_factory(self.bench, hold_s=0.8), seed=5)
        # the virtual operator's dance length (icocal.hardware.sim.virtual_operator.DANCE_S)
        self.script = self.bench.operator.run("random", hold_s=2.0, transition_s=1.5, dance_s=20.0)
        self.dance_start = self.script.holds[-1].t1
        self.session.run_until(self.dance_start)
        self.coverage_before_dance = {
            d: r.segmenter.coverage.fraction for d, r in self.session.devices.items()
        }
        # (sim time, fraction) through the dance, for the growth and saturation checks
        self.coverage_curve: dict[str, list[tuple[float, float]]] = {
            d: [] for d in self.session.devices
        }
        while not self.bench.operator.done:
            self.session.run_until(self.bench.clock.now() + 1.0)
            for dev_id, run in self.session.devices.items():
                self.coverage_curve[dev_id].append(
                    (self.bench.clock.now(), run.segmenter.coverage.fraction)
                )
        self.session.run_to_end()


@pytest.fixture(scope="module")
def full_run() -> FullRun:
    return FullRun()


def test_the_two_devices_share_one_bus_and_are_mounted_at_random(full_run: FullRun) -> None:
    refs = full_run.bench.refs
    assert {r.bus_name for r in refs.values()} == {"i2c-1"}
    assert sorted(r.address for r in refs.values()) == [0x68, 0x69]
    for dev_id in refs:
        tilt = np.degrees(np.arccos((np.trace(full_run.bench.truth(dev_id).mounting) - 1) / 2))
        assert tilt > 20.0  # far from the identity: the mounting really matters
    # the order is a random walk, not 1..20
    assert sorted(full_run.script.faces) == list(range(1, 21))
    assert full_run.script.faces != list(range(1, 21))


def test_all_twenty_faces_are_identified_as_the_operator_held_them(full_run: FullRun) -> None:
    session, script = full_run.session, full_run.script
    for dev_id, run in session.devices.items():
        captures = run.segmenter.captures
        assert sorted(captures) == list(range(1, 21)), dev_id
        assert run.driver.counters["fifo_overflows"] <= 1  # only the one during init
        for face, capture in captures.items():
            mid = session.to_sim_time(dev_id, 0.5 * (capture.t_start + capture.t_end))
            assert _hold_at(script, float(mid)) == face, (dev_id, face)
        # each FaceCaptured event names a new face, in the operator's order
        assert [e.capture.face for e in run.captured_events] == script.faces


def test_face_means_match_the_true_raw_specific_force(full_run: FullRun) -> None:
    bench, session = full_run.bench, full_run.session
    worst = 0.0
    for dev_id, run in session.devices.items():
        for capture in run.segmenter.captures.values():
            mid = float(session.to_sim_time(dev_id, 0.5 * (capture.t_start + capture.t_end)))
            truth = true_raw_accel(bench, dev_id, mid)
            z = np.abs(capture.accel.mean - truth) / capture.accel.std_error
            worst = max(worst, float(z.max()))
    # 120 components; an honest standard error keeps them all within ~4 sigma
    assert worst < 4.0
    assert worst > 0.3  # the noise is real, not a perfect copy of the truth


def test_gyro_means_match_the_true_gyro_bias(full_run: FullRun) -> None:
    for dev_id, run in full_run.session.devices.items():
        bias = full_run.bench.truth(dev_id).gyro_bias
        caps = list(run.segmenter.captures.values())
        for c in caps:
            z = np.abs(c.gyro.mean - bias) / c.gyro.std_error
            assert z.max() < 4.0, (dev_id, c.face, z)
        # pooled over the 20 holds: 20 times more samples, the same 3-sigma bound
        n = np.array([c.gyro.n for c in caps], dtype=float)
        pooled = np.sum([c.gyro.mean * c.gyro.n for c in caps], axis=0) / n.sum()
        var = np.sum([c.gyro.var * (c.gyro.n - 1) for c in caps], axis=0) / (n.sum() - len(caps))
        se = np.sqrt(var / n.sum())
        assert np.all(np.abs(pooled - bias) <= 3 * se), (dev_id, pooled, bias, se)
        latest = run.segmenter.gyro_bias
        assert latest is not None
        assert np.allclose(latest, caps[-1].gyro.mean)


def test_magnetometer_coverage_grows_with_the_dance_and_saturates(full_run: FullRun) -> None:
    cfg = SegmenterConfig()
    start = full_run.dance_start
    for dev_id, run in full_run.session.devices.items():
        before = full_run.coverage_before_dance[dev_id]
        curve = full_run.coverage_curve[dev_id]
        fractions = [f for _, f in curve]
        final = run.segmenter.coverage
        # twenty still faces and the rolls between them cover about a third
        assert 0.2 < before < 0.5, (dev_id, before)
        assert all(b >= a for a, b in itertools.pairwise(fractions))
        # the tumble sweeps the sphere gradually: halfway through, about half is new
        mid = next(f for t, f in curve if t >= start + 10.0)
        assert before + 0.15 < mid < final.fraction - 0.15, (dev_id, before, curve)
        # nearly the whole sphere in 20 s, whatever the mounting: the daemon's 0.8 passes
        assert final.fraction >= 0.9, (dev_id, curve)
        # saturation: the last 2 s (the way back to the start face) add next to nothing
        late = next(f for t, f in curve if t >= start + 18.0)
        assert final.fraction - late <= 0.03, (dev_id, curve)
        # bounded memory however long the run: at most K samples per cell
        assert final.samples_kept <= final.cells * cfg.mag_keep_per_cell
        assert final.samples_seen > final.samples_kept


# --------------------------------------------------------------------- bumps
def test_bumps_do_not_move_a_face_mean_by_more_than_three_standard_errors() -> None:
    rng = np.random.default_rng(8)
    bench = SimBench.stepped(2, seed=31, spread=RANDOM_MOUNTING, record_truth=True)
    session = Session(bench, _segmenter_factory(bench, hold_s=1.5), seed=9)
    faces = _neighbour_walk(rng, 1, 6)
    bumps = Perturbations(bumps_per_hold=2.0, bump_peak_ms2=3.0)
    bench.operator.run(faces, hold_s=4.0, transition_s=1.5, perturbations=bumps)
    session.run_to_end()
    centres = np.array([b[0] for b in bench.env.track.bumps])
    bumped = 0
    for dev_id, run in session.devices.items():
        t, accel, _ = run.samples()
        assert sorted(run.segmenter.captures) == sorted(faces)
        for capture in run.segmenter.captures.values():
            s0, s1 = session.to_sim_time(dev_id, np.array([capture.t_start, capture.t_end]))
            if not ((centres > s0) & (centres < s1)).any():
                continue
            bumped += 1
            truth = true_raw_accel(bench, dev_id, float(0.5 * (s0 + s1)))
            se = capture.accel.std_error
            assert capture.excluded > 0
            assert np.all(np.abs(capture.accel.mean - truth) <= 3 * se), (dev_id, capture.face)
            # the same interval without the exclusion is pulled far off: the check has teeth
            inside = (t >= capture.t_start) & (t <= capture.t_end)
            naive = accel[inside].mean(axis=0)
            assert np.abs(naive - truth).max() > 10 * se.max()
    assert bumped >= 4  # enough bumped holds for the test to mean something


# ------------------------------------------------------------ revisited faces
def test_a_revisited_face_is_not_captured_twice() -> None:
    bench = SimBench.stepped(2, seed=41, spread=RANDOM_MOUNTING, record_truth=True)
    session = Session(bench, _segmenter_factory(bench, hold_s=0.8), seed=3)
    a = int(GEOMETRY.neighbours(1)[1])
    b = int(next(f for f in GEOMETRY.neighbours(a) if f != 1))
    script = bench.operator.run([1, a, 1, a, b], hold_s=2.0, transition_s=1.5)
    session.run_to_end()
    first_on_1 = script.holds[0]
    revisit = script.holds[2]
    for dev_id, run in session.devices.items():
        assert [e.capture.face for e in run.captured_events] == [1, a, b]
        assert sorted(run.segmenter.captures) == sorted([1, a, b])
        # face 1 keeps its first capture, from the first hold
        start = float(session.to_sim_time(dev_id, run.segmenter.captures[1].t_start))
        assert first_on_1.t0 <= start <= first_on_1.t1
        # during the revisit the segmenter says "captured already", it does not capture
        revisit_states = [
            e
            for e in run.events
            if isinstance(e, PoseUpdate)
            and revisit.t0 <= float(session.to_sim_time(dev_id, e.t)) <= revisit.t1
        ]
        assert any(e.state is PoseState.CAPTURED and e.face == 1 for e in revisit_states)
        assert not any(e.state is PoseState.CAPTURING for e in revisit_states)


# -------------------------------------------------------------- triggered mode
def test_triggered_mode_accepts_the_right_face_and_refuses_a_wrong_one() -> None:
    bench = SimBench.stepped(2, seed=51, spread=RANDOM_MOUNTING, record_truth=True)
    factory = _segmenter_factory(bench, hold_s=1.0, mode=SegmenterMode.TRIGGERED)
    session = Session(bench, factory, seed=4)
    a = int(GEOMETRY.neighbours(1)[0])
    wrong = int(next(f for f in GEOMETRY.neighbours(a) if f != 1))
    script = bench.operator.run([1, a], hold_s=3.5, transition_s=1.5)
    h1, h2 = script.holds
    devices = session.devices.values()

    session.run_until(h1.t0 + 0.1)
    for run in devices:
        assert run.segmenter.declare_face(1).status.value == "pending"
    session.run_until(h1.t1)
    for run in devices:
        assert [e.capture.face for e in run.captured_events] == [1]

    session.run_until(h2.t0 + 0.1)  # the fixture now rests on face a
    for run in devices:
        run.segmenter.declare_face(wrong)
    session.run_until(h2.t0 + 1.4)
    for run in devices:
        refusals = [e for e in run.events if isinstance(e, FaceRefused)]
        assert len(refusals) == 1
        assert refusals[0].face == wrong
        assert refusals[0].code is RefusalCode.WRONG_FACE
        assert refusals[0].measured_face == a
        assert wrong not in run.segmenter.captures
        run.segmenter.declare_face(a)  # the operator corrects the declaration
    session.run_until(h2.t1)
    for run in devices:
        assert [e.capture.face for e in run.captured_events] == [1, a]
        assert isinstance(run.captured_events[-1], FaceCaptured)
