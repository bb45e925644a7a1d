"""Sensor mountings: rotations from a sensor's frame into the fixture frame.

A board sits in its holder at whatever angle it fits, so the daemon estimates each
mounting from what the sensors see. Two problems are solved here:

- Wahba's problem (Wahba 1965; SVD solution, Markley 1988): the rotation that best
  maps a set of directions measured in one frame onto the same directions known in
  another. It gives the relative mounting of two devices on one rigid fixture from the
  gravity directions both saw in the same holds, and a device's mounting from faces an
  operator declared.
- The fixture mounting of one device with nothing declared: every still gravity
  direction must be a face normal, but which face is unknown. Candidates are tried,
  and one is accepted only when it is clearly determined: its misfit at least
  `AMBIGUITY_RATIO` times better than the best distinct runner-up (the rule ArduPilot
  and PX4 apply to magnetometer orientations). No table of rotations is ever snapped
  to: face normals are not multiples of 45 degrees from each other.

The regular icosahedron has 60 rotational symmetries (`symmetry_group`): with no
reference at all, a rotation and its 60 images under the group explain the data
equally well, so face numbers are defined only up to that group. Among them the
one nearest the identity is chosen (`canonical`), so that a board mounted square
keeps the fixture's own numbering; a configured mounting fixes it outright.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icocal.geometry.errors import GeometryError
from icocal.geometry.icosahedron import Icosahedron
from icocal.vocabulary import FACE_COUNT

FloatArray = NDArray[np.float64]

# Best misfit must be at least this many times better than the runner-up's before a
# mounting is accepted (ArduPilot AP_Compass and PX4 mag orientation detection use 2x).
AMBIGUITY_RATIO = 2.0
# Misfits below this count as this (rms degrees): noise-free data gives a zero misfit
# for several rotations at once, and 0 < 2 x 0 must not read as "clearly better".
MISFIT_FLOOR_DEG = 0.05
# Two directions closer than this (or closer than this to opposite) fix no rotation
# about their common axis; the faces of an icosahedron are at least 41.8 deg apart.
MIN_SPAN_DEG = 20.0
# Proper rotations within this of one another are the same mounting.
SAME_ROTATION_DEG = 5.0
ORTHONORMAL_TOLERANCE = 1e-6


def check_rotation(value: object, what: str) -> FloatArray:
    """value as a proper rotation matrix, or a GeometryError naming `what`."""
    m = np.asarray(value, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise GeometryError(f"{what} must be a finite 3x3 matrix, got shape {m.shape}")
    if not np.allclose(m.T @ m, np.eye(3), atol=ORTHONORMAL_TOLERANCE):
        raise GeometryError(f"{what} is not orthonormal (R^T R differs from the identity)")
    det = float(np.linalg.det(m))
    if abs(det - 1.0) > 1e-6:
        raise GeometryError(f"{what} has determinant {det:.6g}; a rotation has determinant 1")
    return m


def rotation_angle_deg(r: FloatArray) -> float:
    """The angle of rotation r (0..180 degrees)."""
    c = (float(np.trace(r)) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def wahba(body: FloatArray, reference: FloatArray, weights: FloatArray | None = None) -> FloatArray:
    """The rotation R minimising sum w_k |reference_k - R body_k|^2 over unit directions.

    SVD of the attitude profile matrix B = sum w_k r_k b_k^T = U S V^T gives
    R = U diag(1, 1, det U det V) V^T (Markley 1988); the determinant factor keeps
    R proper when the data would prefer a reflection.
    """
    b = _unit_rows(body)
    r = _unit_rows(reference)
    if b.shape != r.shape or b.shape[0] < 1:
        raise GeometryError(f"wahba needs matching (N, 3) directions, got {b.shape} and {r.shape}")
    w = np.ones(b.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    profile = (r * w[:, None]).T @ b
    u, _, vt = np.linalg.svd(profile)
    d = np.diag([1.0, 1.0, float(np.linalg.det(u) * np.linalg.det(vt))])
    out: FloatArray = u @ d @ vt
    return out


def residuals_deg(rotation: FloatArray, body: FloatArray, reference: FloatArray) -> FloatArray:
    """Angle between each rotated body direction and its reference direction, degrees."""
    mapped = _unit_rows(body) @ rotation.T
    dots = np.clip(np.sum(mapped * _unit_rows(reference), axis=1), -1.0, 1.0)
    out: FloatArray = np.degrees(np.arccos(dots))
    return out


def spans(directions: FloatArray) -> bool:
    """True when some two directions are far enough from (anti)parallel to fix a rotation."""
    d = _unit_rows(directions)
    if d.shape[0] < 2:
        return False
    cos = np.abs(d @ d.T)
    return bool(np.min(cos) < math.cos(math.radians(MIN_SPAN_DEG)))


def symmetry_group(fixture: Icosahedron) -> FloatArray:
    """The 60 rotations (60, 3, 3) that map the fixture's face normals onto themselves.

    A rotation of the icosahedron is fixed by where it sends one face and one of that
    face's neighbours: 20 faces times 3 neighbours.
    """
    n = fixture.normals
    first = 1
    second = fixture.neighbours(first)[0]
    found: list[FloatArray] = []
    for face in range(1, FACE_COUNT + 1):
        for nb in fixture.neighbours(face):
            r = wahba(n[[first - 1, second - 1]], n[[face - 1, nb - 1]])
            found.append(r)
    group = np.array(found)
    if group.shape != (60, 3, 3):  # pragma: no cover - a regular icosahedron has 60
        raise GeometryError(f"found {group.shape[0]} symmetries, expected 60")
    return group


def same_up_to_symmetry(a: FloatArray, b: FloatArray, group: FloatArray) -> bool:
    """True when b = S a for some symmetry S of the fixture (within SAME_ROTATION_DEG)."""
    rel = b @ a.T
    traces = np.einsum("kij,ij->k", group, rel)  # trace(S^T rel) for every S
    cos = (float(np.max(traces)) - 1.0) / 2.0
    return cos >= math.cos(math.radians(SAME_ROTATION_DEG))


def canonical(rotation: FloatArray, group: FloatArray) -> FloatArray:
    """Of the 60 equivalent mountings S @ rotation, the one nearest the identity."""
    images = group @ rotation
    traces = np.trace(images, axis1=1, axis2=2)
    out: FloatArray = images[int(np.argmax(traces))]
    return out


@dataclass(frozen=True)
class MountingEstimate:
    """A device's sensor-to-fixture rotation, and how clearly the data determine it.

    rotation is None while undetermined; reason then says why and what to do.
    misfit_deg is the rms angle between the measured down directions and the face
    normals they were assigned; runner_up_deg the same for the best distinct rival.
    """

    rotation: FloatArray | None
    misfit_deg: float
    runner_up_deg: float | None
    holds: int
    reason: str

    @property
    def determined(self) -> bool:
        return self.rotation is not None


def _assign(rotation: FloatArray, downs: FloatArray, normals: FloatArray) -> FloatArray:
    """Refine a rotation: each down direction goes to its nearest face, then Wahba again."""
    r = rotation
    for _ in range(3):
        faces = np.argmax((downs @ r.T) @ normals.T, axis=1)
        r = wahba(downs, normals[faces])
    return r


def _misfit(rotation: FloatArray, downs: FloatArray, normals: FloatArray) -> float:
    mapped = downs @ rotation.T
    dots = np.clip(np.max(mapped @ normals.T, axis=1), -1.0, 1.0)
    # Two holds on one face mean the rotation explains two poses as one: a rival
    # that does so is not a solution at all.
    faces = np.argmax(mapped @ normals.T, axis=1)
    if len(set(faces.tolist())) < len(faces):
        return math.inf
    return float(math.degrees(math.sqrt(float(np.mean(np.arccos(dots) ** 2)))))


def mount_to_fixture(
    downs: FloatArray,
    fixture: Icosahedron,
    group: FloatArray,
    *,
    max_misfit_deg: float,
) -> MountingEstimate:
    """The mounting that puts every measured down direction (sensor frame) on a face.

    downs are the distinct poses held, one row each (-gravity, any length). Every
    rotation is equivalent under the group to one sending the first pose to face 1,
    so only the 19 choices for a second, well separated pose are tried, each refined
    over all poses; rivals equal up to the group are merged before the ratio test.
    """
    d = _unit_rows(downs)
    holds = d.shape[0]
    if not spans(d):
        return MountingEstimate(
            None, math.nan, None, holds,
            "needs holds on two faces that are not opposite; hold another face",
        )  # fmt: skip
    normals = fixture.normals
    anchor = d[0]
    other = d[int(np.argmin(np.abs(d @ anchor)))]
    candidates: list[tuple[float, FloatArray]] = []
    for face in range(2, FACE_COUNT + 1):
        start = wahba(np.array([anchor, other]), normals[[0, face - 1]])
        r = _assign(start, d, normals)
        candidates.append((_misfit(r, d, normals), r))
    candidates.sort(key=lambda c: c[0])
    distinct: list[tuple[float, FloatArray]] = []
    for misfit, r in candidates:
        if not math.isfinite(misfit):
            continue
        if not any(same_up_to_symmetry(r, kept, group) for _, kept in distinct):
            distinct.append((misfit, r))
    if not distinct:
        return MountingEstimate(
            None, math.inf, None, holds, "no rotation puts every hold on its own face"
        )
    best, best_r = distinct[0]
    runner = distinct[1][0] if len(distinct) > 1 else None
    if best > max_misfit_deg:
        return MountingEstimate(
            None, best, runner, holds,
            f"the best rotation leaves holds {best:.1f} deg (rms) from their faces "
            f"(limit {max_misfit_deg} deg): the holds are not on faces of one rigid fixture",
        )  # fmt: skip
    if runner is not None and runner < AMBIGUITY_RATIO * max(best, MISFIT_FLOOR_DEG):
        return MountingEstimate(
            None, best, runner, holds,
            f"two mountings fit almost equally ({best:.2f} and {runner:.2f} deg rms); "
            "hold another face",
        )  # fmt: skip
    return MountingEstimate(canonical(best_r, group), best, runner, holds, "determined")


def _unit_rows(v: FloatArray) -> FloatArray:
    a = np.atleast_2d(np.asarray(v, dtype=np.float64))
    norms = np.linalg.norm(a, axis=1, keepdims=True)
    if np.any(norms == 0) or not np.all(np.isfinite(a)):
        raise GeometryError("directions must be finite and non-zero")
    out: FloatArray = a / norms
    return out
