"""Mountings found during a session: the session's tracker on the register-level simulated bench.

The boards sit in the fixture at random orientations (uniform on SO(3)) and nothing is
configured about them; the tracker must give every device all 20 faces, with one face
numbering shared by all devices, and mountings that match the simulator's truth up to
the icosahedron's symmetries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from icocal.daemon.sessions.tracker import SessionTracker
from icocal.geometry import Icosahedron, rotation_about
from icocal.geometry.mounting import rotation_angle_deg, symmetry_group
from icocal.hardware import Mpu9255
from icocal.hardware.sim import SimBench, TruthSpread
from icocal.segmentation import (
    Complete,
    FaceCaptured,
    FaceRefused,
    RefusalCode,
    SegmenterConfig,
    SegmenterMode,
)
from icocal.segmentation.mountings import MOUNTING_MOVED, RIGID_TOLERANCE_DEG

FIXTURE = Icosahedron()
GROUP = symmetry_group(FIXTURE)
RANDOM = TruthSpread(mounting="random")
# An uncalibrated accelerometer's direction is off by its bias and cross-axis terms:
# 0.15 m/s^2 against 9.8 is ~0.9 deg (1-sigma), the scale and cross-axis spread about
# as much again; 3-sigma of both gives this bound on a mounting found from raw holds.
MOUNTING_TOL_DEG = 6.0
STEP_S = 0.03  # drained well before the 512-byte FIFO fills (23 frames, 46 ms at 500 Hz)


@dataclass
class Run:
    bench: SimBench
    drivers: list[Mpu9255]
    tracker: SessionTracker
    events: dict[str, list[object]] = field(default_factory=dict)

    def until(self, t_end: float) -> None:
        while self.bench.clock.now() < t_end:
            self.bench.clock.advance(STEP_S)
            out = self.tracker.feed({d.device_id: [d.read_block()] for d in self.drivers})
            for dev, (events, _) in out.items():
                self.events.setdefault(dev, []).extend(events)

    def faces(self, dev: str) -> list[int]:
        return [e.capture.face for e in self.events[dev] if isinstance(e, FaceCaptured)]


def _run(
    n: int,
    *,
    seed: int,
    configured: dict[int, np.ndarray] | None = None,
    mode: SegmenterMode = SegmenterMode.AUTO,
    move: int | None = None,
) -> Run:
    bench = SimBench.stepped(n, seed=seed, spread=RANDOM)
    drivers = bench.make_drivers()
    for d in drivers:
        d.initialise()
    for d in drivers:
        d.read_block()
    devs = [d.device_id for d in drivers]
    if move is not None:
        # 25 deg about the fixture's x axis, a third of the way through the faces.
        bench.move_in_holder(devs[move], 30.0, rotation_about(np.array([1.0, 0, 0]), 0.44))
    cfg = SegmenterConfig(hold_s=1.0, mag_coverage_required=0.0, mode=mode)
    mountings = {d: (configured or {}).get(i) for i, d in enumerate(devs)}
    return Run(bench, drivers, SessionTracker(dict.fromkeys(devs, cfg), mountings))


def _symmetry_between(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The symmetry S of the fixture with found ~ S truth (nearest of the 60)."""
    rel = found @ truth.T
    s: np.ndarray = GROUP[int(np.argmax(np.einsum("kij,ij->k", GROUP, rel)))]
    assert rotation_angle_deg(s.T @ rel) < MOUNTING_TOL_DEG
    return s


def test_random_mountings_with_nothing_configured_give_every_device_every_face() -> None:
    run = _run(3, seed=4)
    script = run.bench.operator.run("random", hold_s=2.5, transition_s=1.5, dance_s=0.0)
    run.until(run.bench.operator.end_time + 1.0)
    symmetries = []
    for d in run.drivers:
        dev = d.device_id
        view = run.tracker.view(dev)
        assert view.faces == tuple(range(1, 21)), view.mounting_status
        assert view.complete and view.failure is None
        assert sorted(run.faces(dev)) == list(range(1, 21))  # each face reported once
        assert view.mounting is not None
        symmetries.append(_symmetry_between(np.array(view.mounting), run.bench.truth(dev).mounting))
        assert any(isinstance(e, Complete) for e in run.events[dev])
    # One numbering for the whole fixture: the same symmetry for every device.
    for s in symmetries[1:]:
        assert np.allclose(s, symmetries[0], atol=1e-9)
    # ...and each capture's face is the operator's face seen through that symmetry.
    first = run.drivers[0].device_id
    renumber = {
        f: int(np.argmax(FIXTURE.normals @ (symmetries[0] @ FIXTURE.normal(f)))) + 1
        for f in range(1, 21)
    }
    assert run.faces(first) == [renumber[f] for f in script.faces]


def test_a_configured_reference_fixes_the_numbering_for_every_device() -> None:
    bench_truth = SimBench.stepped(2, seed=9, spread=RANDOM).truth
    reference = bench_truth("i2c-1/0x68").mounting  # same seed, same truths
    run = _run(2, seed=9, configured={0: reference})
    script = run.bench.operator.run("random", hold_s=2.5, transition_s=1.5, dance_s=0.0)
    run.until(run.bench.operator.end_time + 1.0)
    for d in run.drivers:
        assert run.faces(d.device_id) == script.faces
        found = np.array(run.tracker.view(d.device_id).mounting)
        truth = run.bench.truth(d.device_id).mounting
        assert rotation_angle_deg(found @ truth.T) < MOUNTING_TOL_DEG
    assert run.tracker.fit_inputs("i2c-1/0x68").mounting_source == "configured"
    assert run.tracker.fit_inputs("i2c-1/0x69").mounting_source == "estimated"


def test_a_device_that_moves_in_its_holder_fails_with_its_code_and_the_others_go_on() -> None:
    run = _run(3, seed=4, move=2)
    run.bench.operator.run("random", hold_s=2.5, transition_s=1.5, dance_s=0.0)
    run.until(run.bench.operator.end_time + 1.0)
    moved = run.drivers[2].device_id
    failure = run.tracker.view(moved).failure
    assert failure is not None and failure.startswith(f"{MOUNTING_MOVED}: ")
    assert f"limit {RIGID_TOLERANCE_DEG} deg" in failure
    for d in run.drivers[:2]:
        view = run.tracker.view(d.device_id)
        assert view.failure is None and view.faces == tuple(range(1, 21))


def test_triggered_declarations_name_the_faces_and_later_wrong_ones_are_refused() -> None:
    run = _run(2, seed=5, mode=SegmenterMode.TRIGGERED)
    operator = run.bench.operator
    devs = [d.device_id for d in run.drivers]
    for i, face in enumerate([1, 2, 3]):
        script = operator.run([face], hold_s=4.0, transition_s=1.5, dance_s=0.0)
        hold = script.holds[0]
        run.until(hold.t0 + 0.1)
        declared = 20 if i == 2 else face  # the third declaration is wrong
        for dev in devs:
            run.tracker.declare(dev, declared)
        run.until(hold.t1)
    for dev in devs:
        assert run.faces(dev) == [1, 2]
        assert run.tracker.fit_inputs(dev).mounting_source == "declared"
        found = np.array(run.tracker.view(dev).mounting)
        assert rotation_angle_deg(found @ run.bench.truth(dev).mounting.T) < MOUNTING_TOL_DEG
        refused = [e for e in run.events[dev] if isinstance(e, FaceRefused)]
        assert [(e.face, e.code, e.measured_face) for e in refused] == [
            (20, RefusalCode.WRONG_FACE, 3)
        ]


@pytest.mark.parametrize("seed", [11])
def test_a_first_declaration_of_a_face_already_held_is_refused_from_gravity_alone(
    seed: int,
) -> None:
    """Before any mounting is known, the sensor's own gravity directions tell poses apart."""
    run = _run(1, seed=seed, mode=SegmenterMode.TRIGGERED)
    dev = run.drivers[0].device_id
    for declared in (7, 9):  # the fixture stays on one face: 9 is that same pose again
        script = run.bench.operator.run([1], hold_s=4.0, transition_s=1.5, dance_s=0.0)
        run.until(script.holds[0].t0 + 0.1)
        run.tracker.declare(dev, declared)
        run.until(script.holds[0].t1)
    # The declaration names the face, so the capture goes out at once, though one face
    # alone does not give the mounting yet.
    assert run.faces(dev) == [7]
    assert run.tracker.view(dev).mounting is None
    refused = [e for e in run.events[dev] if isinstance(e, FaceRefused)]
    assert [(e.face, e.code, e.measured_face) for e in refused] == [(9, RefusalCode.WRONG_FACE, 7)]
    assert math.isnan(refused[0].angle_deg)
