"""The icosahedron unfolded into a flat net of 20 triangles, with the fixture's face numbers.

The net is the usual strip of five "caps" around one vertex, a band of ten, and five
caps around the opposite vertex. Which fixture face goes into which triangle follows
from the face normals (icocal.geometry), so two triangles that share an edge in the
net are faces that share an edge on the fixture; the page draws what this returns.

Layout in units of one triangle's side: row 0 holds the top caps (point up), row 1
the band (alternating point down, point up), row 2 the bottom caps (point down).
`x` is the left end of the triangle's base (or top side), half-integer steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icocal.geometry import FACE_COUNT, Icosahedron

CAP_FACES = 5  # faces around one vertex of the icosahedron


@dataclass(frozen=True, slots=True)
class NetTriangle:
    face: int
    row: int  # 0 top caps, 1 band, 2 bottom caps
    x: float  # left corner, in triangle sides
    up: bool  # apex at the top


def _vertex_of(fixture: Icosahedron, face: int) -> np.ndarray:
    """One vertex of `face`: equally far from it and two of its neighbours."""
    n = fixture.normal(face)
    a, b, _ = fixture.neighbours(face)
    v = np.cross(n - fixture.normal(a), n - fixture.normal(b))
    v = v / np.linalg.norm(v)
    return v if v @ n > 0 else -v


def icosahedron_net(fixture: Icosahedron | None = None) -> list[NetTriangle]:
    """Every face once, placed so that edges shared in the net are shared on the fixture."""
    ico = fixture if fixture is not None else Icosahedron()
    top = _vertex_of(ico, 1)  # face 1 (the face the fixture starts on) is a top cap
    closeness = ico.normals @ top
    caps = [int(i) + 1 for i in np.argsort(-closeness)[:CAP_FACES]]
    # Around the vertex in one sense of rotation, starting from face 1.
    e1 = ico.normal(1) - (ico.normal(1) @ top) * top
    e1 = e1 / np.linalg.norm(e1)
    e2 = np.cross(top, e1)
    caps.sort(key=lambda f: float(np.arctan2(ico.normal(f) @ e2, ico.normal(f) @ e1)) % (2 * np.pi))
    upper = [next(g for g in ico.neighbours(f) if g not in caps) for f in caps]
    lower = []
    for i, f in enumerate(upper):
        following = upper[(i + 1) % CAP_FACES]
        shared = set(ico.neighbours(f)) & set(ico.neighbours(following))
        lower.append(next(g for g in shared if g not in caps))
    placed = set(caps) | set(upper) | set(lower)
    bottom = [next(g for g in ico.neighbours(f) if g not in placed) for f in lower]
    net = [NetTriangle(f, 0, float(i), True) for i, f in enumerate(caps)]
    net += [NetTriangle(f, 1, float(i), False) for i, f in enumerate(upper)]
    net += [NetTriangle(f, 1, i + 0.5, True) for i, f in enumerate(lower)]
    net += [NetTriangle(f, 2, i + 0.5, False) for i, f in enumerate(bottom)]
    assert sorted(t.face for t in net) == list(range(1, FACE_COUNT + 1))
    return net
