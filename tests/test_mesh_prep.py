"""Mesh preparation: canonical pose and scale, recorded repairs, and one typed error for every bad mesh."""

from __future__ import annotations

import re

import numpy as np
import pytest
import shapely.geometry
import trimesh

from factory.core.spec import ObjectsSpec, parse_spec
from factory.generation.objects import ObjectSource, catalog_entry, check_size, load_mesh_file
from workers.objects.mesh_prep import (
    MeshError,
    PreparedMesh,
    farthest_distance,
    hausdorff_distance,
    mesh_from_bytes,
    prepare_mesh,
    winding_remesh,
)

SPEC = ObjectsSpec()
BOX = (0.10, 0.06, 0.03)


def _box(extents=BOX) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents)


def _moved(mesh: trimesh.Trimesh, seed: int) -> trimesh.Trimesh:
    """The mesh under a random rotation and translation (seeded)."""
    rng = np.random.default_rng(seed)
    transform = trimesh.transformations.random_rotation_matrix(rng.random(3))
    transform[:3, 3] = rng.uniform(-1.0, 1.0, 3)
    moved = mesh.copy()
    moved.apply_transform(transform)
    return moved


def _raw(vertices, faces) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(vertices, dtype=float), np.asarray(faces), process=False)


# -- canonical pose, scale, mass -------------------------------------------------------------------


def test_rotated_translated_box_comes_back_centred_axis_aligned_and_scaled() -> None:
    prepared = prepare_mesh(_moved(_box(), seed=3), "box", SPEC)
    scale = 0.04 / min(BOX)  # smallest extent becomes target_scale_m
    expected = np.array(BOX) * scale  # x longest, z shortest
    assert prepared.extents_m == pytest.approx(expected, abs=1e-8)
    # Axis aligned: every vertex is a corner (±half extents), and the bbox centre is the origin.
    assert np.abs(np.abs(prepared.mesh.vertices) - expected / 2).max() < 1e-8
    assert prepared.mesh.bounds.mean(axis=0) == pytest.approx(np.zeros(3), abs=1e-9)
    assert prepared.volume_m3 == pytest.approx(np.prod(expected), rel=1e-6)
    assert prepared.mesh.is_volume
    assert prepared.mesh.vertices.dtype == np.float64
    assert prepared.repairs == ()


@pytest.mark.parametrize(("mode", "expected"), [("max", np.array(BOX) * 0.04 / 0.10), ("none", np.array(BOX))])
def test_scaling_modes(mode: str, expected: np.ndarray) -> None:
    prepared = prepare_mesh(_box(), "box", ObjectsSpec(scaling_mode=mode, target_scale_m=0.04))
    assert prepared.extents_m == pytest.approx(expected, abs=1e-8)


def test_mass_and_centre_of_mass_at_bounding_box_centre() -> None:
    prepared = prepare_mesh(_box(), "box", ObjectsSpec(mass_kg=2.5))
    assert prepared.mass_kg == 2.5
    assert np.array_equal(prepared.center_of_mass, np.zeros(3))


def test_principal_axes_follow_the_inertia_of_an_elongated_shape() -> None:
    # A rod 0.12 long and 0.04 across: its long (least-inertia) axis becomes x, 3 times the others.
    prepared = prepare_mesh(_moved(trimesh.creation.cylinder(0.02, 0.12, sections=48), seed=1), "rod", SPEC)
    x, y, z = prepared.extents_m
    assert min(y, z) == pytest.approx(0.04, abs=1e-9)
    assert x / max(y, z) == pytest.approx(3.0, rel=0.01)
    radial = np.linalg.norm(prepared.mesh.vertices[:, 1:], axis=1)
    rim = radial[radial > 1e-6]  # all but the two cap centres lie on the rim circle, about the x axis
    assert len(rim) == 96 and rim.max() == pytest.approx(rim.min(), rel=1e-6)


def _shuffled(mesh: trimesh.Trimesh, seed: int) -> trimesh.Trimesh:
    """The same surface with its vertices and faces listed in a random order."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(mesh.vertices))
    inverse = np.argsort(order)
    return _raw(mesh.vertices[order], inverse[mesh.faces][rng.permutation(len(mesh.faces))])


@pytest.mark.parametrize(
    "shape",
    [
        # No symmetry: three distinct moments, every axis skewed. (Built by a union once: the triangulation
        # a boolean produces depends on its input's pose, so the test starts from its result.)
        lambda: (
            prepare_mesh(
                trimesh.util.concatenate(
                    [_box((0.08, 0.02, 0.03)), _translated_box((0.02, 0.05, 0.03), (-0.03, 0.03, 0.0))]
                ),
                "l",
                SPEC,
            ).mesh
        ),
        # Mirror symmetric across all three planes: axis directions fixed by the smallest hash.
        lambda: _box(),
        # Rotationally symmetric (two equal moments): in-plane axes from the rim vertices.
        lambda: trimesh.creation.cylinder(radius=0.02, height=0.05, sections=24),
        lambda: trimesh.creation.cone(radius=0.03, height=0.05, sections=7),
        # Three equal moments: the smallest box's axes in every order.
        lambda: _box((0.05, 0.05, 0.05)),
    ],
    ids=["l-shape", "box", "cylinder", "heptagonal-cone", "cube"],
)
def test_same_geometry_in_any_pose_and_order_gives_the_same_hash(shape) -> None:
    first = prepare_mesh(shape(), "s", SPEC)
    for seed in range(3):
        again = prepare_mesh(_shuffled(_moved(shape(), seed), seed), "s", SPEC)
        assert again.content_hash == first.content_hash
        assert np.array_equal(again.mesh.vertices, first.mesh.vertices)
        assert np.array_equal(again.mesh.faces, first.mesh.faces)


def test_different_geometry_gives_a_different_hash() -> None:
    assert (
        prepare_mesh(_box(), "a", SPEC).content_hash != prepare_mesh(_box((0.1, 0.06, 0.031)), "b", SPEC).content_hash
    )


def _translated_box(extents, offset) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(offset)
    return box


def test_prepared_mesh_keeps_its_fields() -> None:
    prepared = prepare_mesh(_box(), "b1", SPEC)
    assert isinstance(prepared, PreparedMesh)
    assert prepared.object_id == "b1"
    assert len(prepared.content_hash) == 64 and int(prepared.content_hash, 16) >= 0


# -- repairs ---------------------------------------------------------------------------------------


def test_duplicate_vertices_are_merged_and_recorded() -> None:
    box = _box()
    box.unmerge_vertices()  # 12 faces × 3 corners = 36 vertices for 8 distinct points
    prepared = prepare_mesh(_raw(box.vertices, box.faces), "box", SPEC)
    assert "merged 28 duplicate vertices" in prepared.repairs


def test_inverted_faces_are_rewound_and_recorded() -> None:
    box = _box()
    faces = box.faces.copy()
    faces[:5] = faces[:5, ::-1]
    prepared = prepare_mesh(_raw(box.vertices, faces), "box", SPEC)
    assert "re-wound 5 faces to outward normals" in prepared.repairs
    assert prepared.volume_m3 > 0


def test_duplicate_and_degenerate_faces_are_dropped_and_recorded() -> None:
    box = _box()
    faces = np.vstack([box.faces, box.faces[:2], [[0, 0, 1]]])
    prepared = prepare_mesh(_raw(box.vertices, faces), "box", SPEC)
    assert "dropped 1 degenerate faces" in prepared.repairs
    assert "dropped 2 duplicate faces" in prepared.repairs
    assert len(prepared.mesh.faces) == 12


def test_small_hole_is_filled_and_recorded() -> None:
    box = _box()
    prepared = prepare_mesh(_raw(box.vertices, box.faces[1:]), "box", SPEC)
    assert prepared.repairs == ("filled holes in the mesh",)
    assert prepared.volume_m3 == pytest.approx(np.prod(np.array(BOX) * 0.04 / 0.03), rel=1e-6)


def test_overlapping_pieces_are_united_into_one_solid() -> None:
    a = _box()
    b = _box()
    b.apply_translation((0.05, 0.02, 0.01))
    prepared = prepare_mesh(trimesh.util.concatenate([a, b]), "pair", ObjectsSpec(scaling_mode="none"))
    assert "united 2 pieces into one solid" in prepared.repairs
    overlap = (0.10 - 0.05) * (0.06 - 0.02) * (0.03 - 0.01)
    assert prepared.volume_m3 == pytest.approx(2 * np.prod(BOX) - overlap, rel=1e-6)
    assert prepared.mesh.body_count == 1


def _without(mesh: trimesh.Trimesh, drop: np.ndarray) -> trimesh.Trimesh:
    """The surface without the faces where the (m,) mask ``drop`` is true, and without their lone vertices."""
    kept = _raw(mesh.vertices, mesh.faces[~drop])
    kept.remove_unreferenced_vertices()
    return kept


def _fine(mesh: trimesh.Trimesh, max_edge: float) -> trimesh.Trimesh:
    """The same surface subdivided into edges no longer than ``max_edge``, so holes have many edges."""
    fine = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge))
    return _raw(fine.vertices, fine.faces)  # processed: the subdivision's duplicate vertices merged


def _l_block(arm: float = 0.01) -> trimesh.Trimesh:
    """An L-shaped prism: a 3 x 3 arm square less a 2 x 2 corner, 6 arms tall; volume 30, hull 42 arm³."""
    outline = shapely.geometry.Polygon([(0, 0), (3, 0), (3, 1), (1, 1), (1, 3), (0, 3)])
    block = trimesh.creation.extrude_polygon(outline, height=6.0)
    block.apply_scale(arm)
    return _fine(block, arm / 4)


def test_open_box_is_remeshed_watertight_with_its_volume() -> None:
    # Distinct extents, so the principal frame is the box's own and the smallest extent stays 4 cm.
    box = _fine(trimesh.creation.box(extents=(0.04, 0.06, 0.10)), 0.01)
    open_box = _without(box, box.triangles_center[:, 2] > 0.0499)  # the 4 x 6 cm top face: a 20-edge hole
    spec = ObjectsSpec(repair_cells=32)  # a coarse grid keeps the test fast
    prepared = prepare_mesh(open_box, "box", spec)
    cell = 0.10 / spec.repair_cells
    assert prepared.repairs == (
        f"remeshed the mesh watertight from its winding number ({spec.repair_cells} cells across; "
        "open or non-manifold surface)",
    )
    assert prepared.mesh.is_volume and prepared.mesh.body_count == 1
    assert prepared.extents_m == pytest.approx((0.10, 0.06, 0.04), abs=cell / 2)
    assert prepared.volume_m3 == pytest.approx(0.04 * 0.06 * 0.10, rel=0.03)
    # The winding number is 1/2 on the plane of the missing face, so the patch is flat and its middle lies
    # half the face's width from the nearest remaining surface: that is the recorded (symmetric) distance.
    assert prepared.repair_hausdorff_m == pytest.approx(0.02, abs=cell)
    # The given surface itself moves by less than a cell.
    assert farthest_distance(open_box, winding_remesh(open_box, cell), cell / 4) < cell


def test_open_l_block_keeps_its_concavity() -> None:
    arm = 0.01
    block = _l_block(arm)
    centre = np.array([0.0, 1.5, 3.0]) * arm  # on the outer wall x = 0
    holed = _without(block, np.linalg.norm(block.triangles_center - centre, axis=1) < 0.3 * arm)
    prepared = prepare_mesh(holed, "L", ObjectsSpec(scaling_mode="none"))
    assert any(r.startswith("remeshed the mesh watertight") for r in prepared.repairs)
    assert prepared.mesh.is_volume and prepared.mesh.body_count == 1
    assert prepared.volume_m3 == pytest.approx(30 * arm**3, rel=0.03)  # the hull would hold 42
    # The hull's distance would be an arm (its slanted face's middle from the inner walls, the inner corner
    # from the outer walls); the remesh only spans the hole (radius 0.3 arm plus a triangle).
    assert prepared.repair_hausdorff_m < 0.5 * arm
    hull = trimesh.convex.convex_hull(holed.vertices)
    assert hausdorff_distance(holed, hull, arm / 4) == pytest.approx(arm, rel=0.01)


def test_open_tube_is_remeshed_into_the_closed_cylinder() -> None:
    # A cylinder without its end caps: the 48-gon rims are too large to fill, so it is remeshed; the winding
    # number closes each end with a patch near the rim's plane, whose centre lies a radius from the rim.
    cylinder = trimesh.creation.cylinder(radius=0.02, height=0.06, sections=48)
    tube = _without(cylinder, np.abs(cylinder.face_normals[:, 2]) >= 0.5)
    spec = ObjectsSpec(scaling_mode="none", repair_cells=32)
    prepared = prepare_mesh(tube, "tube", spec)
    assert any(r.startswith("remeshed the mesh watertight") for r in prepared.repairs)
    assert prepared.mesh.is_volume
    assert sorted(prepared.extents_m) == pytest.approx([0.04, 0.04, 0.06], abs=2e-3)
    assert prepared.volume_m3 == pytest.approx(np.pi * 0.02**2 * 0.06, rel=0.05)
    assert prepared.repair_hausdorff_m == pytest.approx(0.02, abs=0.06 / spec.repair_cells)


def test_surface_bounding_almost_nothing_falls_back_to_its_convex_hull() -> None:
    # A strip of four triangles folded by 50 um over 2 cm: its winding number exceeds 1/2 only in a film far
    # thinner than a grid cell, so remeshing finds no inside and the last resort is the hull of its six
    # vertices, a flat tent whose base lies fold / sqrt(1 + fold²) (in 1 cm units) from the strip.
    fold = 0.005
    vertices = [[0, 0, 0], [0, 1, 0], [1, 0, fold], [1, 1, fold], [2, 0, 0], [2, 1, 0]]
    strip = _raw(np.array(vertices) * 0.01, [[0, 2, 1], [1, 2, 3], [2, 4, 3], [3, 4, 5]])
    prepared = prepare_mesh(strip, "strip", ObjectsSpec(scaling_mode="none"))
    assert prepared.repairs[-1] == "convex hull fallback for the mesh (open or non-manifold surface; remeshing failed)"
    assert prepared.mesh.is_volume
    assert prepared.volume_m3 == pytest.approx(0.5 * 2 * fold * 1 * 0.01**3, rel=1e-6)
    assert prepared.repair_hausdorff_m == pytest.approx(0.01 * fold / np.sqrt(1 + fold**2), abs=1e-8)


def test_repairs_that_keep_the_surface_record_no_distance() -> None:
    box = _box()
    assert prepare_mesh(box, "box", SPEC).repair_hausdorff_m is None
    assert prepare_mesh(_raw(box.vertices, box.faces[1:]), "box", SPEC).repair_hausdorff_m is None  # filled


def test_remeshing_is_deterministic() -> None:
    block = _l_block()
    holed = _without(block, np.linalg.norm(block.triangles_center - [0.0, 0.015, 0.03], axis=1) < 0.003)
    spec = ObjectsSpec(repair_cells=32)
    first, second = prepare_mesh(holed, "L", spec), prepare_mesh(holed.copy(), "L", spec)
    assert first.content_hash == second.content_hash
    assert first.repair_hausdorff_m == second.repair_hausdorff_m


def test_stray_flat_piece_is_dropped_and_recorded() -> None:
    box = _box()
    vertices = np.vstack([box.vertices, [[1.0, 1.0, 1.0], [1.1, 1.0, 1.0], [1.0, 1.1, 1.0]]])
    faces = np.vstack([box.faces, [[8, 9, 10]]])
    prepared = prepare_mesh(_raw(vertices, faces), "box", SPEC)
    assert "dropped 1 flat pieces (1 faces)" in prepared.repairs
    assert len(prepared.mesh.faces) == 12


def test_input_mesh_is_not_modified() -> None:
    box = _moved(_box(), seed=2)
    before = box.vertices.copy()
    prepare_mesh(box, "box", SPEC)
    assert np.array_equal(box.vertices, before)


# -- parsing ---------------------------------------------------------------------------------------


def test_scene_meshes_are_concatenated_with_their_transforms() -> None:
    scene = trimesh.Scene()
    scene.add_geometry(
        trimesh.creation.box(extents=(1, 1, 1)), transform=trimesh.transformations.translation_matrix((5, 0, 0))
    )
    scene.add_geometry(trimesh.creation.box(extents=(1, 1, 1)))
    mesh = mesh_from_bytes(scene.export(file_type="glb"), "glb", "scene")
    assert len(mesh.faces) == 24
    assert mesh.bounds == pytest.approx(np.array([[-0.5, -0.5, -0.5], [5.5, 0.5, 0.5]]))


def test_stl_bytes_round_trip() -> None:
    mesh = mesh_from_bytes(_box().export(file_type="stl"), "stl", "box")
    assert prepare_mesh(mesh, "box", SPEC).extents_m == pytest.approx(np.array(BOX) * 0.04 / 0.03, abs=1e-8)


def test_mesh_error_rebuilds_from_its_reduce_with_its_fields() -> None:
    # Ray ships exceptions between processes by pickling: their __reduce__ must rebuild them whole.
    rebuild, args = MeshError("obj7", "too few faces").__reduce__()[:2]
    error = rebuild(*args)
    assert (error.object_id, error.reason) == ("obj7", "too few faces")
    assert "obj7" in str(error) and "too few faces" in str(error)


# -- every bad mesh is one MeshError naming the object and the reason ------------------------------


def _grid(n: int = 3) -> trimesh.Trimesh:
    """A flat n × n grid of squares in the plane z = 0: 2n² faces, no volume."""
    xs, ys = np.meshgrid(np.arange(n + 1), np.arange(n + 1))
    vertices = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)]) * 0.01
    faces = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            faces += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return _raw(vertices, faces)


def _with_vertex(value: float) -> trimesh.Trimesh:
    box = _box()
    vertices = box.vertices.copy()
    vertices[3, 1] = value
    return _raw(vertices, box.faces)


def _urdf(tmp_path, body: str) -> str:
    path = tmp_path / "robot.urdf"
    path.write_text(f'<?xml version="1.0"?>\n<robot name="r">{body}</robot>\n')
    return str(path)


POINT_CLOUD_PLY = (
    b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    b"end_header\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
)

BAD_MESHES = {
    "empty file bytes": (lambda tmp: mesh_from_bytes(b"", "obj", "bad"), "empty obj file"),
    "garbage bytes": (lambda tmp: mesh_from_bytes(b"\x00\x13garbage" * 9, "glb", "bad"), "cannot parse as glb"),
    "unsupported type": (lambda tmp: mesh_from_bytes(b"1 2 3", "abc", "bad"), "unsupported file type"),
    "point cloud": (lambda tmp: mesh_from_bytes(POINT_CLOUD_PLY, "ply", "bad"), "not a mesh"),
    "scene without geometry": (
        lambda tmp: mesh_from_bytes(b"# only a comment\no nothing\n", "obj", "bad"),
        "contains no mesh geometry",
    ),
    "empty mesh": (lambda tmp: prepare_mesh(trimesh.Trimesh(), "bad", SPEC), "empty mesh"),
    "NaN vertices": (lambda tmp: prepare_mesh(_with_vertex(np.nan), "bad", SPEC), "NaN"),
    "inf vertices": (lambda tmp: prepare_mesh(_with_vertex(np.inf), "bad", SPEC), "inf coordinates"),
    "face index out of range": (
        lambda tmp: prepare_mesh(_raw(_box().vertices, np.vstack([_box().faces, [[0, 1, 99]]])), "bad", SPEC),
        "out of range",
    ),
    "fewer than 4 faces": (
        lambda tmp: prepare_mesh(_raw(_box().vertices, _box().faces[:3]), "bad", SPEC),
        "too few faces: 3",
    ),
    "more faces than max_faces": (
        lambda tmp: prepare_mesh(trimesh.creation.icosphere(2), "bad", ObjectsSpec(max_faces=100)),
        "too many faces: 320 > max_faces 100",
    ),
    "flat mesh": (lambda tmp: prepare_mesh(_grid(), "bad", SPEC), "zero volume"),
    "all faces degenerate": (
        lambda tmp: prepare_mesh(_raw(_box().vertices, [[0, 0, 1], [1, 1, 2], [2, 2, 3], [3, 3, 4]]), "bad", SPEC),
        "all 4 faces are degenerate",
    ),
    "too few faces after cleaning": (
        lambda tmp: prepare_mesh(_raw(_box().vertices, [[0, 1, 2], [0, 1, 2], [0, 1, 2], [2, 3, 4]]), "bad", SPEC),
        "too few faces after cleaning",
    ),
    "nonexistent file": (lambda tmp: load_mesh_file(tmp / "missing.obj", "bad"), "mesh file not found"),
    "zero-byte file": (lambda tmp: load_mesh_file(_touch(tmp / "zero.stl"), "bad"), "empty stl file"),
    "URDF mesh file missing": (
        lambda tmp: load_mesh_file(
            _urdf(tmp, '<link name="a"><visual><geometry><mesh filename="gone.obj"/></geometry></visual></link>'),
            "bad",
        ),
        "URDF mesh file not found",
    ),
    "URDF without visual": (
        lambda tmp: load_mesh_file(_urdf(tmp, '<link name="a"><inertial/></link>'), "bad"),
        "no <visual> geometry",
    ),
    "URDF not XML": (lambda tmp: load_mesh_file(_write(tmp / "x.urdf", "<robot><link>"), "bad"), "not valid URDF XML"),
    "URDF package path": (
        lambda tmp: load_mesh_file(
            _urdf(
                tmp, '<link name="a"><visual><geometry><mesh filename="package://p/m.obj"/></geometry></visual></link>'
            ),
            "bad",
        ),
        "package://",
    ),
}


def _touch(path):
    path.write_bytes(b"")
    return path


def _write(path, text: str):
    path.write_text(text)
    return path


@pytest.mark.parametrize("case", sorted(BAD_MESHES))
def test_bad_mesh_is_one_mesh_error_naming_object_and_reason(case: str, tmp_path) -> None:
    make, reason = BAD_MESHES[case]
    with pytest.raises(MeshError) as info:
        make(tmp_path)
    assert info.value.object_id == "bad"
    assert reason in info.value.reason
    assert "bad" in str(info.value) and reason in str(info.value)


def test_catalog_entry_carries_the_repair_distance_only_where_set() -> None:
    spec = parse_spec({"name": "records", "seed": 1})
    item = ObjectSource(index=0, object_id="o", family=None, source_path="o.obj", params=None)
    cylinder = trimesh.creation.cylinder(radius=0.02, height=0.06, sections=48)
    tube = _without(cylinder, np.abs(cylinder.face_normals[:, 2]) >= 0.5)
    remeshed = prepare_mesh(tube, "o", ObjectsSpec(repair_cells=32))
    record = catalog_entry(item, remeshed, 1, "meshes/o.obj", spec).to_json()
    assert record["repair_hausdorff_m"] == remeshed.repair_hausdorff_m > 0.0
    # Unrepaired objects keep the record's old keys, as catalogs written before the field have them.
    assert "repair_hausdorff_m" not in catalog_entry(item, prepare_mesh(_box(), "o", SPEC), 1, "m", spec).to_json()


@pytest.mark.parametrize(
    ("extents_m", "said"),
    # A box drawn in millimetres but read as metres (40 to 80 m across), and a 1 mm sheet.
    [((40.0, 60.0, 80.0), "4e+04 to 8e+04 mm across"), ((0.001, 0.02, 0.03), "1 to 30 mm across")],
)
def test_an_object_no_gripper_could_pick_at_its_own_scale_is_quarantined_with_the_reason(extents_m, said) -> None:
    box = trimesh.creation.box(extents_m)
    with pytest.raises(MeshError, match=re.escape(f"{said} after scaling_mode 'none', outside the 2 mm to 2 m")):
        check_size(prepare_mesh(box, "box", ObjectsSpec(scaling_mode="none")), "none")
    # Scaled (the default), the same file is an object: its smallest extent 4 cm.
    scaled = prepare_mesh(box, "box", ObjectsSpec())
    check_size(scaled, "min")
    assert min(scaled.extents_m) == pytest.approx(0.04)


def test_the_summary_never_names_a_scaling_that_does_not_happen() -> None:
    assert ObjectsSpec(scaling_mode="none").scaling_text() == "kept at the mesh's own scale (metres)"
    assert ObjectsSpec(scaling_mode="max", target_scale_m=0.1).scaling_text() == "largest extent scaled to 10 cm"
    assert ObjectsSpec().scaling_text() == "smallest extent scaled to 4 cm"
