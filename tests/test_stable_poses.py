"""Stable poses: probabilities, merging of equivalent poses, resting on the table."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from factory.core.spec import StablePosesSpec
from workers.objects.stable_poses import compute_stable_poses

SPEC = StablePosesSpec()


def _centred(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    mesh.apply_translation(-mesh.center_mass)
    return mesh


def test_box_opposite_faces_merge_and_largest_face_is_most_probable() -> None:
    box = _centred(trimesh.creation.box((0.02, 0.04, 0.08)))
    poses = compute_stable_poses(box, SPEC)
    assert len(poses) == 3
    assert poses.probabilities.sum() == pytest.approx(1.0)
    # most probable first: resting on the 4 × 8 face, centre of mass 1 cm above the table
    heights = [(trimesh.transform_points(box.center_mass[None], T)[0, 2]) for T in poses.transforms]
    np.testing.assert_allclose(heights, [0.01, 0.02, 0.04], atol=1e-9)


@pytest.mark.parametrize(
    "mesh",
    [trimesh.creation.icosphere(subdivisions=2, radius=0.02), trimesh.creation.icosahedron()],
    ids=["icosphere", "icosahedron"],
)
def test_round_objects_give_one_merged_pose(mesh: trimesh.Trimesh) -> None:
    poses = compute_stable_poses(_centred(mesh), SPEC)
    assert len(poses) == 1
    assert poses.probabilities[0] == pytest.approx(1.0)


def test_cylinder_sides_merge_into_one_pose() -> None:
    cyl = _centred(trimesh.creation.cylinder(radius=0.01, height=0.08, sections=32))
    poses = compute_stable_poses(cyl, SPEC)
    assert len(poses) == 2  # lying on its side (all 32 sides), standing on an end (both ends)
    heights = [trimesh.transform_points(np.zeros((1, 3)), T)[0, 2] for T in poses.transforms]
    np.testing.assert_allclose(sorted(heights), [0.01, 0.04], atol=1e-3)


def test_poses_rest_on_the_table() -> None:
    mesh = _centred(trimesh.creation.annulus(r_min=0.01, r_max=0.03, height=0.02))
    for T in compute_stable_poses(mesh, SPEC).transforms:
        assert trimesh.transform_points(mesh.vertices, T)[:, 2].min() == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)


def test_threshold_and_cap() -> None:
    box = _centred(trimesh.creation.box((0.02, 0.04, 0.08)))
    all_probs = compute_stable_poses(box, SPEC).probabilities
    capped = compute_stable_poses(box, StablePosesSpec(max_per_object=2))
    assert len(capped) == 2
    pruned = compute_stable_poses(box, StablePosesSpec(min_probability=float(all_probs[-1])))
    assert len(pruned) == 2


def test_probabilities_do_not_depend_on_the_mesh_orientation() -> None:
    box = _centred(trimesh.creation.box((0.02, 0.04, 0.08)))
    turned = box.copy()
    turned.apply_transform(
        trimesh.transformations.compose_matrix(angles=Rotation.random(random_state=1).as_euler("xyz"))
    )
    a = compute_stable_poses(box, SPEC).probabilities
    b = compute_stable_poses(_centred(turned), SPEC).probabilities
    np.testing.assert_allclose(a, b, atol=1e-9)
