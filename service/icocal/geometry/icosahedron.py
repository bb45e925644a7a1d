"""The 20 faces of a regular icosahedron in the fixture frame.

Fixture frame (documented convention, used by the simulator and the segmenter):
- the outward normals of the 20 faces are the 20 vertices of the dual
  dodecahedron, normalised;
- the set is rotated so that face 1's outward normal is -z (when the fixture
  rests on face 1 its z axis points up) and face 2, a neighbour of face 1, has
  its normal in the x-z half-plane with x > 0;
- faces 3..20 follow by increasing height of their normal (z), then by
  azimuth atan2(y, x) increasing from -pi; face 20 is opposite face 1 (+z).

A fixture whose faces are labelled differently supplies its own numbering as a
permutation (`Icosahedron.with_numbering`).

"Face k is down" means the fixture rests on face k: its outward normal points
along gravity. A still accelerometer reads the specific force, which points up,
so in the fixture frame the down face is the one whose normal is closest to
-accel/|accel|.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from icocal.geometry.errors import GeometryError
from icocal.vocabulary import FACE_COUNT

FloatArray = NDArray[np.float64]

_PHI = (1.0 + math.sqrt(5.0)) / 2.0

# Angle between the normals of two faces that share an edge: 180 deg minus the
# dihedral angle of the regular icosahedron, arccos(-sqrt(5)/3) = 138.19 deg.
ADJACENT_FACE_ANGLE_DEG = 180.0 - math.degrees(math.acos(-math.sqrt(5.0) / 3.0))


def rotation_about(axis: FloatArray, angle_rad: float) -> FloatArray:
    """Rotation matrix for a right-handed rotation of angle_rad about axis (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    rot: FloatArray = np.eye(3) + math.sin(angle_rad) * k + (1.0 - math.cos(angle_rad)) * (k @ k)
    return rot


def rotation_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """The smallest rotation R with R @ a_hat = b_hat."""
    a_hat = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b_hat = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = np.cross(a_hat, b_hat)
    s = float(np.linalg.norm(axis))
    c = float(np.clip(a_hat @ b_hat, -1.0, 1.0))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # Opposite vectors: turn half way round any axis perpendicular to a.
        helper = np.array([1.0, 0.0, 0.0]) if abs(a_hat[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        return rotation_about(np.cross(a_hat, helper), math.pi)
    return rotation_about(axis, math.atan2(s, c))


def _default_normals() -> FloatArray:
    inv = 1.0 / _PHI
    verts: list[tuple[float, float, float]] = [
        (sx, sy, sz) for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)
    ]
    for s1 in (-1.0, 1.0):
        for s2 in (-1.0, 1.0):
            verts.append((0.0, s1 * inv, s2 * _PHI))
            verts.append((s1 * inv, s2 * _PHI, 0.0))
            verts.append((s2 * _PHI, 0.0, s1 * inv))
    raw = np.array(verts)
    raw /= np.linalg.norm(raw, axis=1, keepdims=True)
    # Put one normal at -z, then turn about z so that its first neighbour lies in +x.
    r1 = rotation_between(raw[0], np.array([0.0, 0.0, -1.0]))
    rotated = raw @ r1.T
    first = rotated[0]
    cos_adj = math.cos(math.radians(ADJACENT_FACE_ANGLE_DEG))
    neighbours = [i for i in range(FACE_COUNT) if abs(rotated[i] @ first - cos_adj) < 1e-9]
    nb = rotated[neighbours[0]]
    yaw = -math.atan2(nb[1], nb[0])
    rotated = rotated @ rotation_about(np.array([0.0, 0.0, 1.0]), yaw).T
    rotated[np.abs(rotated) < 1e-12] = 0.0
    rest = [i for i in range(FACE_COUNT) if i != 0]
    second = max(
        (i for i in rest if abs(rotated[i] @ rotated[0] - cos_adj) < 1e-9),
        key=lambda i: rotated[i][0],
    )
    others = [i for i in rest if i != second]
    others.sort(key=lambda i: (round(rotated[i][2], 9), math.atan2(rotated[i][1], rotated[i][0])))
    order = [0, second, *others]
    return np.ascontiguousarray(rotated[order])


@dataclass(frozen=True)
class Icosahedron:
    """Face normals (outward, unit, fixture frame) indexed by face number 1..20."""

    normals: FloatArray = field(default_factory=_default_normals)

    def __post_init__(self) -> None:
        if self.normals.shape != (FACE_COUNT, 3):
            raise GeometryError(
                f"an icosahedron has {FACE_COUNT} face normals, got shape {self.normals.shape}"
            )

    def normal(self, face: int) -> FloatArray:
        self._check(face)
        row: FloatArray = self.normals[face - 1]
        return row

    def with_numbering(self, labels: Sequence[int]) -> Icosahedron:
        """Relabel faces: labels[i] is the fixture's printed number of default face i+1."""
        if sorted(labels) != list(range(1, FACE_COUNT + 1)):
            raise GeometryError(f"a face numbering must be a permutation of 1..{FACE_COUNT}")
        normals = np.empty_like(self.normals)
        for default_index, label in enumerate(labels):
            normals[label - 1] = self.normals[default_index]
        return Icosahedron(normals)

    def neighbours(self, face: int) -> tuple[int, int, int]:
        """The three faces that share an edge with face."""
        n = self.normal(face)
        cos_adj = math.cos(math.radians(ADJACENT_FACE_ANGLE_DEG))
        dots = self.normals @ n
        found = [int(i) + 1 for i in np.flatnonzero(np.abs(dots - cos_adj) < 1e-6)]
        if len(found) != 3:
            raise GeometryError(
                f"face {face} has {len(found)} edge neighbours; normals are not regular"
            )
        return (found[0], found[1], found[2])

    def down_face(self, accel: FloatArray, mounting: FloatArray | None = None) -> tuple[int, float]:
        """Which face is down for a still accelerometer reading in the sensor frame.

        mounting maps sensor-frame vectors into the fixture frame (identity when
        the sensor axes are the fixture axes). Returns the face number and the
        angle in degrees between -accel and that face's normal.
        """
        a = np.asarray(accel, dtype=np.float64)
        if mounting is not None:
            a = np.asarray(mounting, dtype=np.float64) @ a
        down = -a / np.linalg.norm(a)
        dots = self.normals @ down
        best = int(np.argmax(dots))
        return best + 1, math.degrees(math.acos(float(np.clip(dots[best], -1.0, 1.0))))

    def resting_rotation(self, face: int, yaw_rad: float = 0.0) -> FloatArray:
        """Fixture-to-world rotation when the fixture rests on face (world z up).

        yaw_rad turns the resting fixture about the vertical.
        """
        r = rotation_between(self.normal(face), np.array([0.0, 0.0, -1.0]))
        rot: FloatArray = rotation_about(np.array([0.0, 0.0, 1.0]), yaw_rad) @ r
        return rot

    @staticmethod
    def _check(face: int) -> None:
        if not 1 <= face <= FACE_COUNT:
            raise GeometryError(f"face number must be 1..{FACE_COUNT}, got {face}")
