"""Fixture geometry: the regular icosahedron's faces, numbering and rotations."""

from icocal.geometry.errors import GeometryError
from icocal.geometry.icosahedron import (
    ADJACENT_FACE_ANGLE_DEG,
    Icosahedron,
    rotation_about,
    rotation_between,
)
from icocal.vocabulary import FACE_COUNT

__all__ = [
    "ADJACENT_FACE_ANGLE_DEG",
    "FACE_COUNT",
    "GeometryError",
    "Icosahedron",
    "rotation_about",
    "rotation_between",
]
