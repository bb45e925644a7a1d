import itertools
import math

import numpy as np
import pytest

from icocal.geometry import ADJACENT_FACE_ANGLE_DEG, Icosahedron


def test_adjacent_angle_matches_paper() -> None:
    # The paper: adjacent faces are 41.81 degrees apart.
    assert ADJACENT_FACE_ANGLE_DEG == pytest.approx(41.81, abs=0.005)


def test_normals_are_unit_and_numbering_is_documented() -> None:
    ico = Icosahedron()
    assert np.allclose(np.linalg.norm(ico.normals, axis=1), 1.0)
    assert np.allclose(ico.normal(1), [0, 0, -1])
    assert np.allclose(ico.normal(20), [0, 0, 1])
    assert ico.normal(2)[1] == pytest.approx(0.0, abs=1e-12) and ico.normal(2)[0] > 0
    assert 2 in ico.neighbours(1)


def test_every_face_has_three_neighbours_symmetrically() -> None:
    ico = Icosahedron()
    edges = set()
    for f in range(1, 21):
        for g in ico.neighbours(f):
            assert f in ico.neighbours(g)
            edges.add(frozenset((f, g)))
    assert len(edges) == 30  # an icosahedron has 30 edges


def test_minimum_separation_is_adjacent_angle() -> None:
    ico = Icosahedron()
    angles = [
        math.degrees(math.acos(np.clip(ico.normal(a) @ ico.normal(b), -1, 1)))
        for a, b in itertools.combinations(range(1, 21), 2)
    ]
    assert min(angles) == pytest.approx(ADJACENT_FACE_ANGLE_DEG, abs=1e-6)


@pytest.mark.parametrize("face", range(1, 21))
def test_resting_rotation_puts_face_down(face: int) -> None:
    ico = Icosahedron()
    rot = ico.resting_rotation(face, yaw_rad=0.7)
    accel_fixture = rot.T @ np.array([0.0, 0.0, 9.8])  # specific force points up
    found, err = ico.down_face(accel_fixture)
    assert found == face and err < 1e-6


def test_mounting_and_numbering() -> None:
    ico = Icosahedron()
    labels = list(range(20, 0, -1))
    relabelled = ico.with_numbering(labels)
    assert np.allclose(relabelled.normal(20), ico.normal(1))
    with pytest.raises(ValueError, match="permutation"):
        ico.with_numbering([1] * 20)
    mount = ico.resting_rotation(5)  # any rotation serves as a mounting
    accel_fixture = ico.resting_rotation(9).T @ np.array([0.0, 0.0, 9.8])
    accel_sensor = mount.T @ accel_fixture
    assert ico.down_face(accel_sensor, mounting=mount)[0] == 9
