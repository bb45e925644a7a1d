"""The geometry's one error (its place in the tree: `icocal.errors`)."""

from __future__ import annotations

from icocal.errors import IcocalError


class GeometryError(IcocalError, ValueError):
    """No such face, or normals that are not a regular icosahedron.

    Also a ValueError: it is always a value the caller passed in.
    """
