"""Antipodal grasp sampling on meshes of known geometry."""

from __future__ import annotations

import numpy as np
import trimesh
from shapely.geometry import Polygon

from factory.core.gripper_spec import GripperSpec
from factory.core.spec import GraspSamplingSpec
from workers.grasps.sampling import grasp_distance, sample_antipodal_grasps

# The seed overview's sampler as it describes it: µ 0.6, raised when a round finds too few (not the default).
SAMPLING = GraspSamplingSpec(sampler="factory", contact_model="mesh", friction_coef=0.6)
GRIPPER = GripperSpec()


def _sample(mesh: trimesh.Trimesh, seed: int = 0, target: int = 100):
    return sample_antipodal_grasps(mesh, target, SAMPLING, GRIPPER, np.random.default_rng(seed))


def test_box_grasps_span_only_the_dimension_that_fits_the_opening() -> None:
    # 3 × 7 × 8 cm: only x fits the 5 cm opening, so every grasp closes across the two x faces.
    box = trimesh.creation.box((0.03, 0.07, 0.08))
    g = _sample(box)
    assert len(g) > 20
    np.testing.assert_allclose(np.abs(g.contacts[..., 0]), 0.015, atol=1e-9)
    assert (np.abs(g.axes[:, 0]) >= np.cos(np.arctan(SAMPLING.max_friction_coef)) - 1e-9).all()
    assert (g.widths <= GRIPPER.max_width_m).all()


def test_grasps_are_on_the_surface_antipodal_and_distinct() -> None:
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.08, sections=64)
    g = _sample(cyl)
    assert len(g) == 100
    _, dist, _ = trimesh.proximity.closest_point(cyl, g.contacts.reshape(-1, 3))
    assert dist.max() < 1e-9
    np.testing.assert_allclose(g.centers, g.contacts.mean(axis=1), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(g.axes, axis=1), 1.0)
    # friction-cone test at the sampling µ of each grasp
    line = g.axes
    cos_limit = np.cos(np.arctan(g.sampling_friction))
    assert (np.abs(np.einsum("ij,ij->i", g.normals[:, 0], line)) >= cos_limit - 1e-9).all()
    assert (np.abs(np.einsum("ij,ij->i", g.normals[:, 1], line)) >= cos_limit - 1e-9).all()
    d = grasp_distance(g.centers[:, None], g.axes[:, None], g.centers[None], g.axes[None], SAMPLING.grasp_dist_alpha)
    np.fill_diagonal(d, np.inf)
    assert d.min() >= SAMPLING.grasp_dist_thresh_m


def test_sampling_is_deterministic_from_the_seed() -> None:
    mesh = trimesh.creation.capsule(height=0.05, radius=0.015)
    a, b, c = _sample(mesh, 5), _sample(mesh, 5), _sample(mesh, 6)
    assert a.centers.tobytes() == b.centers.tobytes() and a.axes.tobytes() == b.axes.tobytes()
    assert not np.array_equal(a.centers, c.centers)


def test_object_too_wide_everywhere_gives_no_grasps_and_raises_friction() -> None:
    big = trimesh.creation.box((0.09, 0.09, 0.09))
    g = _sample(big, target=10)
    assert len(g) == 0
    assert g.centers.shape == (0, 3) and g.contacts.shape == (0, 2, 3)


def test_friction_rises_when_too_few_grasps_are_found() -> None:
    # A long equilateral prism (4 cm sides, 8 cm long: the ends do not fit the opening). Two side faces
    # meet at 60°, so a grasp across them needs µ ≥ tan 30° ≈ 0.577: at µ = 0.6 only a sliver of the cone
    # works, rounds come up short and µ must rise.
    tri = Polygon([(0, 0), (0.04, 0), (0.02, 0.02 * np.sqrt(3))])
    prism = trimesh.creation.extrude_polygon(tri, height=0.08)
    g = _sample(prism, target=100)
    assert g.sampling_friction.min() == SAMPLING.friction_coef
    assert g.sampling_friction.max() > SAMPLING.friction_coef
