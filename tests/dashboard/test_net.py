"""The icosahedron's net: triangles that share an edge on the page share one on the fixture."""

from __future__ import annotations

import math
from itertools import combinations

from icocal.api.dashboard.net import icosahedron_net
from icocal.geometry import FACE_COUNT, Icosahedron

Point = tuple[float, float]


def _corners(row: int, x: float, up: bool) -> list[Point]:
    h = math.sqrt(3) / 2
    top, bottom = row * h, (row + 1) * h
    if up:
        return [(x, bottom), (x + 1, bottom), (x + 0.5, top)]
    return [(x, top), (x + 1, top), (x + 0.5, bottom)]


def _edges(corners: list[Point]) -> set[frozenset[Point]]:
    rounded = [(round(px, 6), round(py, 6)) for px, py in corners]
    return {frozenset(pair) for pair in combinations(rounded, 2)}


def test_every_face_appears_once() -> None:
    assert sorted(t.face for t in icosahedron_net()) == list(range(1, FACE_COUNT + 1))


def test_edges_shared_in_the_net_are_edges_of_the_fixture() -> None:
    net = icosahedron_net()
    fixture = Icosahedron()
    shared = []
    for a, b in combinations(net, 2):
        if _edges(_corners(a.row, a.x, a.up)) & _edges(_corners(b.row, b.x, b.up)):
            shared.append((a.face, b.face))
            assert b.face in fixture.neighbours(a.face), (a, b)
    # A net of 20 triangles is a tree of them: 19 shared edges, all connected.
    assert len(shared) == FACE_COUNT - 1


def test_triangles_do_not_overlap() -> None:
    centres = set()
    for t in icosahedron_net():
        c = _corners(t.row, t.x, t.up)
        centres.add((round(sum(p[0] for p in c) / 3, 6), round(sum(p[1] for p in c) / 3, 6)))
    assert len(centres) == FACE_COUNT
