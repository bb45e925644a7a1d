"""Mountings: Wahba's problem, the icosahedron's symmetries, and the clearly-determined rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from icocal.geometry import GeometryError, Icosahedron, rotation_about
from icocal.geometry.mounting import (
    AMBIGUITY_RATIO,
    canonical,
    check_rotation,
    mount_to_fixture,
    rotation_angle_deg,
    same_up_to_symmetry,
    symmetry_group,
    wahba,
)
from icocal.hardware.sim.truth import uniform_rotation

FIXTURE = Icosahedron()
GROUP = symmetry_group(FIXTURE)
NOISE_RAD = 0.003  # ~0.2 deg: a hold's mean direction with a calibrated accelerometer


def _downs(mounting: np.ndarray, faces: list[int], rng: np.random.Generator) -> np.ndarray:
    """Down directions in the sensor frame while the fixture rests on each face."""
    return np.array([mounting.T @ FIXTURE.normal(f) + rng.normal(0, NOISE_RAD, 3) for f in faces])


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(math.degrees(math.acos(np.clip(a @ b, -1.0, 1.0))))


def test_wahba_recovers_a_rotation_and_stays_proper() -> None:
    rng = np.random.default_rng(3)
    truth = uniform_rotation(rng)
    body = rng.normal(size=(5, 3))
    assert np.allclose(wahba(body, body @ truth.T), truth, atol=1e-12)
    # A reflection fits these data perfectly; the answer must still be a rotation.
    mirrored = body * np.array([1.0, 1.0, -1.0])
    assert np.linalg.det(wahba(body, mirrored)) == pytest.approx(1.0)


def test_the_icosahedron_has_sixty_rotations_each_permuting_its_faces() -> None:
    assert GROUP.shape == (60, 3, 3)
    for s in GROUP:
        mapped = FIXTURE.normals @ s.T
        nearest = np.argmax(mapped @ FIXTURE.normals.T, axis=1)
        assert sorted(nearest.tolist()) == list(range(20))
        assert np.allclose(mapped, FIXTURE.normals[nearest], atol=1e-9)
    # All distinct: no two differ by less than the smallest symmetry angle (72 deg).
    angles = [rotation_angle_deg(a @ b.T) for i, a in enumerate(GROUP) for b in GROUP[:i]]
    assert min(angles) == pytest.approx(72.0)


@pytest.mark.parametrize("seed", range(5))
def test_two_adjacent_faces_determine_a_random_mounting_up_to_the_symmetries(seed: int) -> None:
    rng = np.random.default_rng(seed)
    truth = uniform_rotation(rng)
    estimate = mount_to_fixture(_downs(truth, [1, 2], rng), FIXTURE, GROUP, max_misfit_deg=5)
    assert estimate.determined, estimate.reason
    assert estimate.rotation is not None
    assert same_up_to_symmetry(truth, estimate.rotation, GROUP)
    assert estimate.runner_up_deg is not None
    assert estimate.runner_up_deg >= AMBIGUITY_RATIO * estimate.misfit_deg


def test_mirror_image_poses_are_ambiguous_until_another_face_is_held() -> None:
    rng = np.random.default_rng(7)
    truth = uniform_rotation(rng)
    # Faces 1 and 5 are 70.5 deg apart: two mountings, mirror images of each other
    # about the plane of the two normals, explain them equally well.
    assert _angle(FIXTURE.normal(1), FIXTURE.normal(5)) == pytest.approx(70.53, abs=0.01)
    two = mount_to_fixture(_downs(truth, [1, 5], rng), FIXTURE, GROUP, max_misfit_deg=5)
    assert not two.determined
    assert "hold another face" in two.reason
    assert two.runner_up_deg is not None and two.runner_up_deg < 2 * two.misfit_deg + 0.1
    three = mount_to_fixture(_downs(truth, [1, 5, 2], rng), FIXTURE, GROUP, max_misfit_deg=5)
    assert three.determined and three.rotation is not None
    assert same_up_to_symmetry(truth, three.rotation, GROUP)


def test_opposite_faces_and_poses_off_the_faces_are_explained() -> None:
    rng = np.random.default_rng(1)
    truth = uniform_rotation(rng)
    opposite = mount_to_fixture(_downs(truth, [1, 20], rng), FIXTURE, GROUP, max_misfit_deg=5)
    assert not opposite.determined and "not opposite" in opposite.reason
    # Three directions 30 deg apart: no face pair of an icosahedron is 30 deg apart.
    tilted = np.array([[0, 0, 1.0], [0.5, 0, math.sqrt(3) / 2], [0, 0.5, math.sqrt(3) / 2]])
    off = mount_to_fixture(tilted, FIXTURE, GROUP, max_misfit_deg=5)
    assert not off.determined and "not on faces" in off.reason


def test_a_mounting_off_every_45_degree_step_is_found_not_snapped() -> None:
    """PX4 once snapped a -30 deg mount to the nearest table entry; nothing here snaps."""
    truth = rotation_about(np.array([0.0, 0.0, 1.0]), math.radians(-30.0))
    rng = np.random.default_rng(2)
    estimate = mount_to_fixture(_downs(truth, [1, 2, 3, 7], rng), FIXTURE, GROUP, max_misfit_deg=5)
    assert estimate.rotation is not None
    # The canonical choice is the image nearest the identity: here the truth itself.
    assert rotation_angle_deg(estimate.rotation @ truth.T) < 0.5


def test_canonical_keeps_a_square_board_in_the_fixtures_numbering() -> None:
    tilt = rotation_about(np.array([1.0, 2.0, 0.5]), math.radians(3.0))
    for s in GROUP[::7]:
        assert np.allclose(canonical(s @ tilt, GROUP), tilt, atol=1e-9)


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        ([[1, 0, 0], [0, 1, 0]], "3x3"),
        ([[1, 0, 0], [0, 2, 0], [0, 0, 1]], "not orthonormal"),
        ([[1, 0, 0], [0, 1, 0], [0, 0, -1]], "determinant -1"),
    ],
)
def test_a_matrix_that_is_no_rotation_is_refused_by_name(value: object, problem: str) -> None:
    with pytest.raises(GeometryError, match=f"the mounting .*{problem}"):
        check_rotation(value, "the mounting")
