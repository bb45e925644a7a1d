"""The person at the bench: holds the fixture on faces, rolls it, waves it about."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from icocal.geometry import Icosahedron, rotation_about
from icocal.hardware.bus import Timebase
from icocal.hardware.sim.motion import Dance, Hold, Motion, Turn
from icocal.hardware.sim.perturbations import Perturbations, PerturbationTrack
from icocal.vocabulary import FACE_COUNT

FloatArray = NDArray[np.float64]
FIXTURE_INRADIUS_M = 0.075  # centre height above the table when resting on a face
# Peak turn rate of the hand-held dance, 180 deg/s: half a turn per second, brisk but
# easy for a hand (engineering choice, no source), and far inside the +-500 dps gyro
# range the driver configures.
DANCE_MAX_RATE = math.radians(180.0)


@dataclass(frozen=True, slots=True)
class ScriptHold:
    face: int
    t0: float
    t1: float


@dataclass(frozen=True, slots=True)
class Script:
    """What one `Operator.run` call scheduled, in simulation seconds."""

    t_start: float
    t_end: float
    holds: tuple[ScriptHold, ...]

    @property
    def faces(self) -> list[int]:
        return [h.face for h in self.holds]


class Operator:
    def __init__(
        self,
        clock: Timebase,
        motion: Motion,
        track: PerturbationTrack,
        rng: np.random.Generator,
        geometry: Icosahedron,
        *,
        field_world_ut: FloatArray | None = None,
    ) -> None:
        self._clock = clock
        self.motion = motion
        self.track = track
        self._rng = rng
        self.geometry = geometry
        self.scripts: list[Script] = []
        # The dance is planned around the Earth's field, as an operator watching a
        # coverage plot would steer it; None means the bench's default field.
        self.field_world_ut = field_world_ut

    # --- queries -----------------------------------------------------------
    @property
    def done(self) -> bool:
        """True once every scheduled motion lies in the past."""
        return self._clock.now() >= self.motion.end_time

    @property
    def end_time(self) -> float:
        return self.motion.end_time

    def face(self, t: float | None = None) -> int | None:
        """The face the fixture rests on (None while moving)."""
        return self.motion.face_at(self._clock.now() if t is None else t)

    def rotation(self, t: float | None = None) -> FloatArray:
        """Fixture-to-world rotation at t (default now)."""
        at = self._clock.now() if t is None else t
        rot: FloatArray = self.motion.evaluate(np.array([at])).rotation[0]
        return rot

    # --- scripting ---------------------------------------------------------
    def run(
        self,
        faces: Sequence[int] | Literal["random", "all"] = "random",
        *,
        hold_s: float = 5.0,
        transition_s: float = 1.5,
        perturbations: Perturbations | None = None,
        dance_s: float = 0.0,
        start_delay_s: float = 0.0,
    ) -> Script:
        """Schedule holds on `faces`, starting now (or after what is already scheduled).

        Neighbouring faces are reached by rolling over the shared edge; any other face
        by picking the fixture up and putting it down with a random yaw. "random" is a
        walk over all 20 faces that rolls to an unvisited neighbour whenever it can.
        dance_s > 0 ends the script with a hand-held tumble of dance_s seconds that sweeps
        the field over the whole sphere of directions (seen from the fixture) and puts the
        fixture back on the face it started from, followed by 0.5 s at rest.
        """
        if hold_s <= 0 or transition_s <= 0 or dance_s < 0 or start_delay_s < 0:
            raise ValueError("hold_s and transition_s must be > 0, dance_s/start_delay_s >= 0")
        t = max(self._clock.now(), self.motion.end_time) + start_delay_s
        t_start = t
        rot, centre, face = self.motion.final_pose()
        order = self.plan(faces, face)
        holds = []
        for target in order:
            if target != face:
                rot, centre = self._transition(
                    t=t, duration=transition_s, rot=rot, centre=centre, face=face, target=target
                )
                t += transition_s
                face = target
            self.motion.append(Hold(t, t + hold_s, rot, centre, face))
            holds.append(ScriptHold(face, t, t + hold_s))
            if perturbations is not None:
                self.track.schedule_hold(t, t + hold_s, perturbations, self._rng)
            t += hold_s
        if dance_s > 0:
            dance = Dance.create(
                t, dance_s, rot, centre, field_world=self._field(), max_rate=DANCE_MAX_RATE
            )
            self.motion.append(dance)
            t += dance_s
            self.motion.append(Hold(t, t + 0.5, rot, centre, face))
            t += 0.5
        script = Script(t_start, t, tuple(holds))
        self.scripts.append(script)
        return script

    def _field(self) -> FloatArray:
        if self.field_world_ut is not None:
            return np.asarray(self.field_world_ut, dtype=np.float64)
        # bench.py imports this module, so its default is looked up when needed
        from icocal.hardware.sim.bench import DEFAULT_FIELD_UT  # noqa: PLC0415

        return np.array(DEFAULT_FIELD_UT, dtype=np.float64)

    def plan(self, faces: Sequence[int] | str, current: int | None) -> list[int]:
        """The faces `run` would visit, in order, starting from `current`."""
        if faces == "all":
            return list(range(1, FACE_COUNT + 1))
        if faces == "random":
            start = current if current is not None else int(self._rng.integers(1, FACE_COUNT + 1))
            order, seen = [start], {start}
            while len(order) < FACE_COUNT:
                fresh = [f for f in self.geometry.neighbours(order[-1]) if f not in seen]
                pool = fresh or sorted(set(range(1, FACE_COUNT + 1)) - seen)
                nxt = int(pool[int(self._rng.integers(len(pool)))])
                order.append(nxt)
                seen.add(nxt)
            return order
        if isinstance(faces, str):
            raise ValueError(f'faces must be a list of face numbers, "random" or "all": {faces!r}')
        out = [int(f) for f in faces]
        for f in out:
            if not 1 <= f <= FACE_COUNT:
                raise ValueError(f"face numbers are 1..{FACE_COUNT}, got {f}")
        return out

    def _transition(
        self,
        *,
        t: float,
        duration: float,
        rot: FloatArray,
        centre: FloatArray,
        face: int | None,
        target: int,
    ) -> tuple[FloatArray, FloatArray]:
        geo = self.geometry
        if face is not None and target in geo.neighbours(face):
            n_a, n_b = geo.normal(face), geo.normal(target)
            edge_mid = FIXTURE_INRADIUS_M * (n_a + n_b) / (1.0 + float(n_a @ n_b))
            axis = rot @ np.cross(n_b, n_a)
            axis /= np.linalg.norm(axis)
            angle = math.acos(float(np.clip(n_a @ n_b, -1.0, 1.0)))
            turn = Turn(t, t + duration, rot, centre, axis, angle, centre + rot @ edge_mid,
                        face, target)  # fmt: skip
        else:
            goal = geo.resting_rotation(target, float(self._rng.uniform(0, 2 * math.pi)))
            axis, angle = _axis_angle(goal @ rot.T)
            turn = Turn(t, t + duration, rot, centre, axis, angle, centre.copy(), face, target)
        self.motion.append(turn)
        end_rot, end_centre = turn.end()
        return end_rot, end_centre


def _axis_angle(r: FloatArray) -> tuple[FloatArray, float]:
    angle = math.acos(float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < 1e-9:
        return np.array([0.0, 0.0, 1.0]), 0.0
    if math.pi - angle < 1e-6:  # half turn: the axis is the eigenvector with eigenvalue 1
        w, v = np.linalg.eigh((r + r.T) / 2.0)
        axis = v[:, int(np.argmax(w))]
        if np.allclose(rotation_about(axis, angle), r, atol=1e-6):
            return axis, angle
        return -axis, angle
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return axis / np.linalg.norm(axis), angle
