"""Fixture motion as closed-form segments, evaluated for many times at once.

World frame: z up. R maps fixture-frame vectors into the world frame. Each
segment gives, for an array of times, the rotation, the angular velocity and
angular acceleration (world frame), and the point the rotation is about (an
edge of the resting face when rolling), so that the linear acceleration of any
point on the fixture follows from rigid-body kinematics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.hardware.sim.dance import DancePlan

FloatArray = NDArray[np.float64]
_Z = np.array([0.0, 0.0, 1.0])
_X = np.array([1.0, 0.0, 0.0])


def rotations_about(axis: FloatArray, angles: FloatArray) -> FloatArray:
    """(N, 3, 3) right-handed rotations of angles about one unit axis (Rodrigues)."""
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s = np.sin(angles)[:, None, None]
    c = (1.0 - np.cos(angles))[:, None, None]
    out: FloatArray = np.eye(3)[None] + s * k[None] + c * (k @ k)[None]
    return out


@dataclass(frozen=True, slots=True)
class MotionState:
    """Fixture state at N times."""

    rotation: FloatArray  # (N, 3, 3) fixture -> world
    omega: FloatArray  # (N, 3) rad/s, world frame
    alpha: FloatArray  # (N, 3) rad/s^2, world frame
    pivot: FloatArray  # (N, 3) m, world point that stays fixed during the motion
    centre: FloatArray  # (N, 3) m, fixture centre in the world

    def point_acceleration(self, offset: FloatArray) -> FloatArray:
        """(N, 3) acceleration of the fixture point at `offset` (fixture frame, m)."""
        if not (self.omega.any() or self.alpha.any()):  # holding still: the common case
            return np.zeros_like(self.omega)
        d = self.centre + self.rotation @ offset - self.pivot
        return _cross(self.alpha, d) + _cross(self.omega, _cross(self.omega, d))


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise cross product; np.cross costs tens of us per call on small arrays."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


@dataclass(frozen=True, slots=True)
class Hold:
    t0: float
    t1: float
    rotation: FloatArray
    centre: FloatArray
    face: int | None

    def evaluate(self, t: FloatArray) -> MotionState:
        n = t.shape[0]
        zero = np.zeros((n, 3))
        centre = np.broadcast_to(self.centre, (n, 3)).copy()
        rot = np.broadcast_to(self.rotation, (n, 3, 3)).copy()
        return MotionState(rot, zero, zero.copy(), centre, centre.copy())

    def end(self) -> tuple[FloatArray, FloatArray]:
        return self.rotation, self.centre


def smooth_profile(s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Minimum-jerk 0..1 with its first and second derivative in s."""
    s = np.clip(s, 0.0, 1.0)
    p = s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
    dp = 30.0 * s**2 * (1.0 - s) ** 2
    ddp = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
    return p, dp, ddp


@dataclass(frozen=True, slots=True)
class Turn:
    """Rotate by `angle` about a world axis through `pivot` with a smooth profile.

    A roll over an edge pivots on that edge; a pick-up-and-place turns about the centre.
    """

    t0: float
    t1: float
    rotation0: FloatArray
    centre0: FloatArray
    axis: FloatArray  # unit, world
    angle: float
    pivot: FloatArray
    face_from: int | None
    face_to: int | None

    def evaluate(self, t: FloatArray) -> MotionState:
        duration = self.t1 - self.t0
        p, dp, ddp = smooth_profile((t - self.t0) / duration)
        theta = self.angle * p
        turn = rotations_about(self.axis, theta)
        rot = turn @ self.rotation0
        omega = np.outer(self.angle * dp / duration, self.axis)
        alpha = np.outer(self.angle * ddp / duration**2, self.axis)
        centre = self.pivot + turn @ (self.centre0 - self.pivot)
        pivot = np.broadcast_to(self.pivot, centre.shape).copy()
        return MotionState(rot, omega, alpha, pivot, centre)

    def end(self) -> tuple[FloatArray, FloatArray]:
        turn = rotations_about(self.axis, np.array([self.angle]))[0]
        rot: FloatArray = turn @ self.rotation0
        centre: FloatArray = self.pivot + turn @ (self.centre0 - self.pivot)
        return rot, centre


@dataclass(frozen=True, slots=True)
class Dance:
    """Hand-held tumble that sweeps the field, seen from the fixture, over the sphere.

    R(t) = Rot(f, chi) Rot(e, sigma) Rot(f, -phi) R0 with the angles of `plan`
    (icocal.hardware.sim.dance); f is the unit field direction (world), e a unit
    vector perpendicular to it. The fixture turns about its centre, which stays
    put; omega and alpha are the analytic derivatives, so the gyro and the
    rigid-body acceleration agree with the rotation.
    """

    t0: float
    t1: float
    rotation0: FloatArray
    centre0: FloatArray
    field_axis: FloatArray  # f, unit, world
    tilt_axis: FloatArray  # e, unit, world, perpendicular to f
    plan: DancePlan

    @classmethod
    def create(
        cls,
        t0: float,
        duration: float,
        rotation0: FloatArray,
        centre0: FloatArray,
        *,
        field_world: FloatArray,
        max_rate: float,
    ) -> Dance:
        f = np.asarray(field_world, dtype=np.float64).reshape(3)
        norm = float(np.linalg.norm(f))
        if not (norm > 0 and math.isfinite(norm)):
            raise ValueError(f"the dance needs a finite, non-zero field direction, got {f}")
        f = f / norm
        # e: horizontal and perpendicular to the field (east-west for a field in the
        # x-z plane); any perpendicular works, a vertical field takes world x.
        e = np.cross(f, _Z)
        e = _X.copy() if np.linalg.norm(e) < 1e-6 else e / np.linalg.norm(e)
        plan = DancePlan.create(duration, max_rate)
        return cls(t0, t0 + duration, rotation0, centre0, f, e, plan)

    def evaluate(self, t: FloatArray) -> MotionState:
        n = t.shape[0]
        ang = self.plan.angles(t - self.t0)
        (sig, phi, chi), (d_sig, d_phi, d_chi), (dd_sig, dd_phi, dd_chi) = (
            ang.value,
            ang.rate,
            ang.accel,
        )
        f, e = self.field_axis, self.tilt_axis
        a = rotations_about(f, chi)
        b = rotations_about(e, sig)
        c = rotations_about(f, -phi)
        ab = a @ b
        rot = ab @ c @ self.rotation0
        a_e = a @ e  # (N, 3)
        ab_f = ab @ f
        # omega = chi' f + sigma' A e - phi' A B f (each rotation's rate, carried
        # out through the rotations applied after it)
        spin = d_sig[:, None] * a_e - d_phi[:, None] * ab_f
        omega = d_chi[:, None] * f + spin
        e_x_bf = _cross(np.broadcast_to(e, (n, 3)), b @ f)
        alpha = (
            dd_chi[:, None] * f
            + dd_sig[:, None] * a_e
            - dd_phi[:, None] * ab_f
            + d_chi[:, None] * _cross(np.broadcast_to(f, (n, 3)), spin)
            - (d_phi * d_sig)[:, None] * np.einsum("nij,nj->ni", a, e_x_bf)
        )
        centre = np.broadcast_to(self.centre0, (n, 3)).copy()
        return MotionState(rot, omega, alpha, centre, centre.copy())

    def end(self) -> tuple[FloatArray, FloatArray]:
        # the plan returns to the start exactly (D(end) = identity)
        return self.rotation0, self.centre0


Segment = Hold | Turn | Dance


class Motion:
    """The fixture's whole trajectory: segments in time order, holding still around them.

    Bus threads evaluate the motion while the event loop appends to it (a triggered
    session's operator places each face mid-session), so the segments and their start
    times are published together as one immutable snapshot, replaced whole on append
    and read once per evaluation: no reader sees a new segment with old start times.
    """

    def __init__(self, rotation: FloatArray, centre: FloatArray, face: int | None) -> None:
        self._initial = Hold(-math.inf, math.inf, rotation, centre, face)
        self._timeline = _Timeline((), _frozen(np.zeros(0)))

    @property
    def segments(self) -> tuple[Segment, ...]:
        return self._timeline.segments

    @property
    def end_time(self) -> float:
        segments = self._timeline.segments
        return segments[-1].t1 if segments else -math.inf

    def first_start_from(self, count: int) -> float:
        """When the segments after the first `count` begin (inf if there are none).

        Before that time the motion is what it was with `count` segments: a segment
        starts where the motion rests, and until then it rests as before."""
        segments = self._timeline.segments
        return segments[count].t0 if count < len(segments) else math.inf

    def final_pose(self) -> tuple[FloatArray, FloatArray, int | None]:
        return self._final_pose(self._timeline)

    def _final_pose(self, timeline: _Timeline) -> tuple[FloatArray, FloatArray, int | None]:
        if not timeline.segments:
            return self._initial.rotation, self._initial.centre, self._initial.face
        return self._pose_after(timeline, len(timeline.segments) - 1)

    def _pose_after(self, timeline: _Timeline, i: int) -> tuple[FloatArray, FloatArray, int | None]:
        """Where segment i leaves the fixture: its end pose and the face it rests on."""
        seg = timeline.segments[i]
        rot, centre = seg.end()
        face = (
            seg.face
            if isinstance(seg, Hold)
            else seg.face_to
            if isinstance(seg, Turn)
            else self._face_at(timeline, seg.t0)
        )
        return rot, centre, face

    def append(self, segment: Segment) -> None:
        timeline = self._timeline
        if timeline.segments and segment.t0 < timeline.segments[-1].t1 - 1e-9:
            raise ValueError("motion segments must not overlap")
        segments = (*timeline.segments, segment)
        # One assignment publishes both: a reader has either the old snapshot or this one.
        self._timeline = _Timeline(segments, _frozen(np.append(timeline.starts, segment.t0)))

    def _tail(self, timeline: _Timeline) -> Hold:
        rot, centre, face = self._final_pose(timeline)
        end = timeline.segments[-1].t1 if timeline.segments else -math.inf
        return Hold(end, math.inf, rot, centre, face)

    def segment_at(self, t: float) -> Segment:
        return self._segment_at(self._timeline, t)

    def _segment_at(self, timeline: _Timeline, t: float) -> Segment:
        i = int(np.searchsorted(timeline.starts, t, side="right")) - 1
        if i < 0:
            return self._initial
        seg = timeline.segments[i]
        if t < seg.t1:
            return seg
        if i == len(timeline.segments) - 1:
            return self._tail(timeline)
        # between two segments (a script planned to start later): at rest where this
        # one left the fixture, as `evaluate` has it
        rot, centre, face = self._pose_after(timeline, i)
        return Hold(seg.t1, timeline.segments[i + 1].t0, rot, centre, face)

    def face_at(self, t: float) -> int | None:
        """The face the fixture rests on at t, None while it moves."""
        return self._face_at(self._timeline, t)

    def _face_at(self, timeline: _Timeline, t: float) -> int | None:
        seg = self._segment_at(timeline, t)
        return seg.face if isinstance(seg, Hold) else None

    def evaluate(self, t: FloatArray) -> MotionState:
        timeline = self._timeline  # read once: every sample comes from the same snapshot
        n = t.shape[0]
        if n == 0 or not timeline.segments:
            return (self._initial if not timeline.segments else self._tail(timeline)).evaluate(t)
        idx = np.searchsorted(timeline.starts, t, side="right") - 1
        first, last = int(idx[0]), int(idx[-1])
        if first == last:  # the common case: one segment covers the whole span
            return self._piece(timeline, first, t)
        rot = np.empty((n, 3, 3))
        parts = [np.empty((n, 3)) for _ in range(4)]
        # The few segments a span covers, not np.unique: its first call imports numpy.ma,
        # 20-40 ms without an answer to any bus (numpy 2 loads it lazily; the daemon's
        # processes have it from scipy, but a bench in a plain process does not).
        for i in range(int(idx.min()), int(idx.max()) + 1):
            mask = idx == i
            if not mask.any():
                continue
            st = self._piece(timeline, i, t[mask])
            rot[mask] = st.rotation
            for arr, val in zip(parts, (st.omega, st.alpha, st.pivot, st.centre), strict=True):
                arr[mask] = val
        return MotionState(rot, parts[0], parts[1], parts[2], parts[3])

    def _piece(self, timeline: _Timeline, i: int, t: FloatArray) -> MotionState:
        if i < 0:
            return self._initial.evaluate(t)
        seg = timeline.segments[i]
        if t[-1] < seg.t1:
            return seg.evaluate(t)
        is_last = i == len(timeline.segments) - 1
        inside = t < seg.t1
        if not inside.any():
            return self._tail(timeline).evaluate(t) if is_last else seg.evaluate(t)
        a = seg.evaluate(t[inside])
        b = self._tail(timeline).evaluate(t[~inside]) if is_last else seg.evaluate(t[~inside])
        return MotionState(
            np.concatenate([a.rotation, b.rotation]),
            np.concatenate([a.omega, b.omega]),
            np.concatenate([a.alpha, b.alpha]),
            np.concatenate([a.pivot, b.pivot]),
            np.concatenate([a.centre, b.centre]),
        )


@dataclass(frozen=True, slots=True)
class _Timeline:
    """One published state of a Motion: its segments and their start times, never changed."""

    segments: tuple[Segment, ...]
    starts: FloatArray  # segments[i].t0, read-only


def _frozen(a: FloatArray) -> FloatArray:
    a.flags.writeable = False
    return a
