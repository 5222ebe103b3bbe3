"""Dex-Net's distance-grid contact model against known geometry: a linear field, a box and a sphere."""

from __future__ import annotations

import igl
import numpy as np
import pytest
import trimesh

from factory.core.spec import QualitySpec, parse_spec
from workers.grasps.closing import jaw_closer
from workers.grasps.contacts import close_jaws
from workers.grasps.quality import robust_ferrari_canny
from workers.grasps.sdf import DistanceGrid, close_jaws_sdf, distance_grid, quadratic_minimum

BOX = (0.03, 0.08, 0.05)


def test_lookup_is_trilinear_and_clamped_as_meshpy() -> None:
    n = 6
    i = np.arange(n, dtype=np.float64)
    gi, gj, gk = np.meshgrid(i, i, i, indexing="ij")
    grid = DistanceGrid(1.0 + 2.0 * gi + 3.0 * gj - 0.5 * gk, np.zeros(3), 0.01)
    q = np.array([[1.25, 2.5, 3.75], [0.0, 0.0, 0.0], [4.9, 0.1, 2.2]])
    expected = 1.0 + 2.0 * q[:, 0] + 3.0 * q[:, 1] - 0.5 * q[:, 2]
    np.testing.assert_allclose(grid.at(q), expected, rtol=1e-12)
    # Outside the grid the coordinates are clamped: x = −3 reads the x = 0 face, y = 9 the last node.
    np.testing.assert_allclose(grid.at(np.array([[-3.0, 9.0, 1.0]])), [1.0 + 3.0 * 5 - 0.5], rtol=1e-12)


def test_grid_is_sdfgens_cube_and_holds_the_distance_to_the_surface() -> None:
    box = trimesh.creation.box(BOX)
    grid = distance_grid(box)
    assert grid.values.shape == (100, 100, 100)
    assert grid.dx == pytest.approx(0.08 / 90)
    # The longest side spans nodes 5 … 95 (SDFGen centres the cube on the bounding box).
    np.testing.assert_allclose(grid.origin + 5 * grid.dx, [-0.04, -0.04, -0.04], atol=1e-12)
    # Node (50, 50, 50) is the box centre, 1.5 cm from the nearest (x) face; one at x = 2 cm is 5 mm outside.
    # Neither is near the band, so both are computed when read.
    assert np.isnan(grid.values[50, 50, 50])
    assert grid.at(np.array([50.0, 50.0, 50.0])) == pytest.approx(0.015, abs=1e-12)
    node = int(round((0.02 - grid.origin[0]) / grid.dx))
    x = grid.origin[0] + node * grid.dx
    assert grid.at(np.array([node, 50.0, 50.0])) == pytest.approx(x - 0.015, abs=1e-12)
    assert grid.values[node, 50, 50] == pytest.approx(x - 0.015, abs=1e-12)


def _every_node(mesh: trimesh.Trimesh) -> DistanceGrid:
    """The grid with every node's exact distance computed up front (igl's own point–mesh distance)."""
    lazy = distance_grid(mesh)
    axis = np.arange(100, dtype=np.float64)
    nodes = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3) * lazy.dx + lazy.origin
    squared, _, _ = igl.point_mesh_squared_distance(
        nodes, np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    )
    return DistanceGrid(np.sqrt(squared).reshape(100, 100, 100), lazy.origin, lazy.dx)


@pytest.mark.parametrize("shape", ["box", "sphere", "torus"])
def test_the_band_is_computed_in_full_and_every_node_read_is_its_exact_distance(shape: str) -> None:
    """The coarse-to-fine pass finds every node nearer than the band (its lower bounds are the distance's
    1-Lipschitz bound), and a node computed later, on reading, holds what computing all of them gives."""
    mesh = {
        "box": lambda: trimesh.creation.box(BOX),
        "sphere": lambda: trimesh.creation.icosphere(subdivisions=3, radius=0.02),
        "torus": lambda: trimesh.creation.torus(major_radius=0.03, minor_radius=0.006),
    }[shape]()
    lazy, full = distance_grid(mesh), _every_node(mesh)
    np.testing.assert_array_equal(lazy.band_nodes(), full.band_nodes())
    assert 0 < np.count_nonzero(~np.isnan(lazy.values)) < lazy.values.size // 4  # the point of it
    rng = np.random.default_rng(0)
    coords = rng.uniform(0.0, 99.0, size=(5000, 3))
    np.testing.assert_array_equal(lazy.at(coords), full.at(coords))
    known = ~np.isnan(lazy.values)
    np.testing.assert_array_equal(lazy.values[known], full.values[known])


def test_quadratic_fit_takes_numpys_last_root_or_the_vertex() -> None:
    h = np.array([1.0])
    # A parabola with no real root: its vertex, here t = 0.6 cells.
    t = np.array([0.0, 1.0, 2.0])
    ok, tz = quadratic_minimum(((t - 0.6) ** 2 + 0.01)[None, :], h)
    assert ok[0] and tz[0] == pytest.approx(0.6)
    # Two roots in [0, 10]: the one numpy.roots lists last (Dex-Net's loop keeps the last that qualifies).
    y = (t - 0.3) * (t - 0.7)
    roots = np.roots(np.polyfit(t, y, 2))
    ok, tz = quadratic_minimum(y[None, :], h)
    assert ok[0] and tz[0] == pytest.approx(roots[-1])
    # A vertex more than a cell from the first sample, and a straight line, give no contact.
    assert not quadratic_minimum(((t - 1.8) ** 2 + 0.01)[None, :], h)[0][0]
    assert not quadratic_minimum((0.1 + 0.2 * t)[None, :], h)[0][0]


def test_jaws_touch_a_box_on_its_faces_with_its_face_normals() -> None:
    box = trimesh.creation.box(BOX)
    grid = distance_grid(box)
    centers = np.array([[0.0, 0.0, 0.0], [0.0, 0.01, 0.005], [0.0, 0.0, 0.0]])
    axes = np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    sdf = close_jaws_sdf(grid, centers, axes, 0.05)
    mesh = close_jaws(box, centers, axes, 0.05)
    # Across the 3 cm side both models find the faces; along the 8 cm side the jaws start inside and miss.
    assert sdf.valid.tolist() == mesh.valid.tolist() == [True, True, False]
    np.testing.assert_allclose(sdf.points[:2], mesh.points[:2], atol=0.05 * grid.dx)
    np.testing.assert_allclose(sdf.normals[:2], mesh.normals[:2], atol=1e-9)


def test_jaws_touch_a_sphere_within_a_quarter_cell_with_near_radial_normals() -> None:
    radius = 0.02
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    grid = distance_grid(sphere)
    rng = np.random.default_rng(0)
    axes = rng.normal(size=(100, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    contacts = close_jaws_sdf(grid, np.zeros((100, 3)), axes, 0.05)
    assert contacts.valid.all()
    r = np.linalg.norm(contacts.points, axis=2)
    # The quadratic fit of |d| across its V-shaped minimum is off by at most a quarter of the half-cell step.
    assert np.abs(r - radius).max() < 0.3 * grid.dx
    radial = contacts.points / r[..., None]
    cosines = np.einsum("mji,mji->mj", contacts.normals, radial)
    # A plane fitted to band points 1.5 cells around the contact: within 20° of the true normal, outward.
    assert cosines.min() > np.cos(np.radians(20))
    assert np.median(cosines) > np.cos(np.radians(8))


def test_robust_epsilon_with_the_grid_model_agrees_with_the_mesh_model_on_a_box() -> None:
    box = trimesh.creation.box(BOX)
    centers, axes = np.zeros((1, 3)), np.array([[1.0, 0, 0]])
    # Object shifts of 1 mm, so that no jaw starts at a face: there Dex-Net's march finds no contact (its first
    # sample is already on the surface) where a ray does, which is a difference of the models, not of the faces.
    spec = QualitySpec(sigma_obj_trans_m=0.001)
    by_mesh = robust_ferrari_canny(box, centers, axes, 0.05, spec, 0.01, np.random.default_rng(3))
    by_grid = robust_ferrari_canny(
        box, centers, axes, 0.05, spec, 0.01, np.random.default_rng(3), jaw_closer(box, "sdf")
    )
    # Same perturbations; flat faces give the same contacts to within a twentieth of a cell.
    assert by_grid[0] == pytest.approx(by_mesh[0], rel=0.02)
    assert by_grid[0] > spec.label_threshold


def test_contact_model_is_in_the_config_hash_only_when_it_changes_the_arrays() -> None:
    base = {"name": "t", "seed": 1, "objects": {"count": 2}}
    mesh = parse_spec({**base, "grasps": {"contact_model": "mesh"}})
    sdf = parse_spec(base)
    # mesh is how every earlier job found contacts, so earlier outputs keep their hashes.
    assert "contact_model" not in mesh.data_config()["grasps"]
    assert sdf.data_config()["grasps"]["contact_model"] == "sdf"
    assert mesh.config_hash() != sdf.config_hash()
    with pytest.raises(ValueError, match="contact_model"):
        parse_spec({**base, "grasps": {"contact_model": "voxels"}})


def _dexnet_grasps(mesh: trimesh.Trimesh, flip: bool, seed: int = 0):
    from workers.grasps.dexnet_sampler import DexnetSampling, sample_dexnet_grasps

    settings = DexnetSampling(flip=flip)
    return distance_grid(mesh), sample_dexnet_grasps(
        distance_grid(mesh), 100, 0.05, settings, np.random.default_rng(seed)
    )


def test_dexnets_sampler_without_flips_centres_grasps_between_opposite_faces() -> None:
    box = trimesh.creation.box(BOX)
    grid, grasps = _dexnet_grasps(box, flip=False)
    assert 0 < len(grasps) <= 100
    # Only the 3 cm and 5 cm sides fit the 5 cm opening; each grasp spans one of them, centred between its faces.
    spans = np.abs(grasps.axes).argmax(axis=1)
    assert set(spans.tolist()) <= {0, 2}
    half = np.array(BOX) / 2
    rows = np.arange(len(grasps))
    assert np.abs(grasps.centers[rows, spans]).max() < grid.dx
    # Contacts lie on those faces to within the quadratic fit's offset across an oblique line (a fraction of a cell).
    off_face = np.abs(np.abs(grasps.contacts[rows, :, spans]) - half[spans, None])
    assert off_face.max() < 0.25 * grid.dx, off_face.max() / grid.dx
    assert force_closure_all(grasps, 0.75)
    # Every kept grasp is at least 2.5 mm (Dex-Net's grasp distance) from every other.
    from workers.grasps.sampling import grasp_distance

    d = grasp_distance(grasps.centers[:, None], grasps.axes[:, None], grasps.centers[None], grasps.axes[None], 0.05)
    assert (d[~np.eye(len(grasps), dtype=bool)] >= 0.0025).all()


def test_dexnets_reversed_draws_keep_no_grasp_centred_on_a_face_and_the_sampler_is_seeded() -> None:
    # A 1.5 cm slab: a reversed draw's far line finds its first point again, so its grasp would be stored on a
    # face, and both jaws would start outside. The jaw closing towards that centre meets the surface at the end of
    # its line, where the three samples fall on a straight line and the quadratic fit has no minimum: no contact,
    # so such grasps are never kept (bench/peer/README.md §6 measures the same on Dex-Net's own code).
    slab = trimesh.creation.box((0.015, 0.07, 0.07))
    grid, grasps = _dexnet_grasps(slab, flip=True)
    _, again = _dexnet_grasps(slab, flip=True)
    assert grasps.centers.tobytes() == again.centers.tobytes()
    assert len(grasps) > 0
    assert np.linalg.norm(grasps.centers - grasps.contacts.mean(axis=1), axis=1).max() < grid.dx
    assert (np.abs(grasps.axes).argmax(axis=1) == 0).all()  # only the 1.5 cm side fits the opening


def force_closure_all(grasps, friction: float) -> bool:
    from workers.grasps.quality import force_closure

    return bool(force_closure(grasps.contacts, grasps.normals, friction).all())


def test_sampler_is_in_the_config_hash_only_when_it_changes_the_arrays() -> None:
    base = {"name": "t", "seed": 1, "objects": {"count": 2}}
    # factory is how every earlier job sampled, so earlier outputs keep their hashes; dexnet is the default now.
    assert "sampler" not in parse_spec({**base, "grasps": {"sampler": "factory"}}).data_config()["grasps"]
    assert parse_spec(base).data_config()["grasps"]["sampler"] == "dexnet"


def test_the_grasp_stage_on_the_grid_computed_as_read_is_the_stage_on_every_node(monkeypatch) -> None:
    """Dex-Net's sampler, contacts and robust metric read the grid far from the surface too (a jaw's line starts
    outside the object, the approach check looks 10 cm back): computing the nodes as they are read changes no bit
    of what the stage gives."""
    from workers.grasps import analysis

    torus = trimesh.creation.torus(major_radius=0.025, minor_radius=0.008)
    spec = parse_spec({"name": "t", "seed": 1, "grasps": {"target_num_grasps": 30}})
    lazy = analysis.analyse_object(torus, spec, np.random.default_rng(4))
    monkeypatch.setattr(analysis, "distance_grid", _every_node)
    full = analysis.analyse_object(torus, spec, np.random.default_rng(4))
    assert len(full.grasps) > 10
    for name in ("centers", "axes", "contacts", "normals"):
        assert getattr(lazy.grasps, name).tobytes() == getattr(full.grasps, name).tobytes(), name
    assert lazy.robust_ferrari_canny.tobytes() == full.robust_ferrari_canny.tobytes()
    assert lazy.ferrari_canny.tobytes() == full.ferrari_canny.tobytes()
