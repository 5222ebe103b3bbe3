"""The object catalog: `factory objects`, mesh-file and URDF loading, sources, quarantine, thumbnails."""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner
from PIL import Image

from factory.cli import cli
from factory.core.errors import EXIT_BAD_INPUT, EXIT_NOT_FOUND
from factory.core.presets import resolve_job
from factory.core.spec import load_spec, parse_spec
from factory.generation.objects import (
    CONTACT_SHEET_FILE,
    LABEL_PX,
    THUMBNAIL_PX,
    ObjectSource,
    SourceError,
    build_catalog,
    directory_sources,
    load_mesh_file,
    plan_catalog,
    pybullet_sources,
)
from workers.objects.mesh_prep import MeshError
from workers.objects.thumbnail import shaded_thumbnail

ENTRY_FIELDS = {
    "id",
    "family",
    "source",
    "source_path",
    "content_hash",
    "mesh_file",
    "extents_m",
    "volume_m3",
    "num_faces",
    "mass_kg",
    "center_of_mass_m",
    "stable_pose_count",
    "params",
    "repairs",
}


def _objects(*args: str):
    return CliRunner().invoke(cli, ["objects", "--no-progress", *args])


def _sheet_size(count: int) -> tuple[int, int]:
    columns = math.ceil(math.sqrt(count))
    return columns * THUMBNAIL_PX, math.ceil(count / columns) * (THUMBNAIL_PX + LABEL_PX)


# -- the command -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nine(tmp_path_factory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("nine")
    result = _objects("--count", "9", "--seed", "1", "--out", str(out))
    return out, result


def test_objects_command_writes_meshes_catalog_and_sheet(nine) -> None:
    out, result = nine
    assert result.exit_code == 0, result.output
    assert "prepared     9 objects from procedural (seed 1)" in result.output
    catalog = json.loads((out / "catalog.json").read_text())
    assert catalog["seed"] == 1 and catalog["quarantined"] == []
    entries = catalog["objects"]
    assert [e["id"] for e in entries] == [f"p{i:05d}" for i in range(9)]
    assert sorted(p.name for p in (out / "meshes").iterdir()) == [f"p{i:05d}.obj" for i in range(9)]
    smoke_families = load_spec(resolve_job("smoke")).objects.families
    assert [e["family"] for e in entries] == [r.family for r in plan_catalog(9, 1, smoke_families)]
    assert set(smoke_families) <= {e["family"] for e in entries}
    for entry in entries:
        assert set(entry) == ENTRY_FIELDS
        assert entry["source"] == "procedural" and entry["stable_pose_count"] >= 1
        assert entry["params"]["variant"]
        # The written mesh is the prepared one: watertight, smallest extent 4 cm, centred.
        mesh = trimesh.load(out / entry["mesh_file"], process=False)
        assert mesh.is_watertight and len(mesh.faces) == entry["num_faces"]
        assert mesh.extents == pytest.approx(entry["extents_m"], abs=1e-9)
        assert min(entry["extents_m"]) == pytest.approx(0.04, abs=1e-9)
        assert mesh.bounds.mean(axis=0) == pytest.approx(np.zeros(3), abs=1e-9)
        assert mesh.volume == pytest.approx(entry["volume_m3"], rel=1e-6)
    with Image.open(out / CONTACT_SHEET_FILE) as sheet:
        assert sheet.format == "PNG" and sheet.size == _sheet_size(9)
    assert not [p for p in out.rglob("*partial*")]


def test_objects_command_is_deterministic(nine, tmp_path) -> None:
    out, _ = nine
    again = _objects("--count", "9", "--seed", "1", "--out", str(tmp_path))
    assert again.exit_code == 0, again.output
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert len(files) == 1 + 9 + 1  # catalog.json, the meshes and the contact sheet: every file, byte for byte
    for rel in files:
        assert (tmp_path / rel).read_bytes() == (out / rel).read_bytes(), rel


@pytest.mark.parametrize(
    ("args", "message", "code"),
    [
        (["--count", "0"], "objects.count", EXIT_BAD_INPUT),
        (["--source", "directory"], "objects.path is required", EXIT_BAD_INPUT),
        (["--seed", "-3"], "seed", EXIT_BAD_INPUT),
        (["no-such-job"], "no job spec file", EXIT_NOT_FOUND),
    ],
)
def test_objects_command_refuses_bad_overrides(args: list[str], message: str, code: int, tmp_path) -> None:
    result = _objects(*args, "--out", str(tmp_path / "o"))
    assert result.exit_code == code
    assert message in result.output
    assert not (tmp_path / "o").exists()


def test_objects_command_reports_missing_pybullet(tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "pybullet_data", None)  # import fails as if not installed
    result = _objects("--source", "pybullet_random_urdfs", "--out", str(tmp_path / "o"))
    assert result.exit_code == EXIT_BAD_INPUT
    assert "pip install -e .[pybullet]" in result.output


# -- directory import and quarantine ---------------------------------------------------------------


def _write_mesh(path: Path, mesh: trimesh.Trimesh) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    data = mesh.export(file_type=path.suffix.lstrip("."))
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def _urdf(path: Path, links: str, joints: str = "") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f'<?xml version="1.0"?>\n<robot name="r">{links}{joints}</robot>\n')
    return path


def _mesh_link(name: str, filename: str, scale: str = "1 1 1", xyz: str = "0 0 0", rpy: str = "0 0 0") -> str:
    return (
        f'<link name="{name}"><visual><origin xyz="{xyz}" rpy="{rpy}"/>'
        f'<geometry><mesh filename="{filename}" scale="{scale}"/></geometry></visual></link>'
    )


def test_directory_import_quarantines_the_bad_file_and_keeps_the_rest(tmp_path) -> None:
    meshes = tmp_path / "meshes in"
    _write_mesh(meshes / "box.stl", trimesh.creation.box(extents=(0.1, 0.06, 0.03)))
    _write_mesh(meshes / "tools" / "can 1.obj", trimesh.creation.cylinder(radius=0.02, height=0.07))
    (meshes / "broken.ply").write_bytes(b"ply\nthis is not a mesh\n")
    _write_mesh(meshes / "robot" / "part.obj", trimesh.creation.icosphere(2, radius=0.5))
    _urdf(meshes / "robot" / "ball.urdf", _mesh_link("base", "part.obj", scale="0.05"))
    spec = parse_spec({"name": "dir", "seed": 3, "objects": {"source": "directory", "path": str(meshes)}})
    catalog = build_catalog(spec, tmp_path / "out", progress=False)

    assert [e.object_id for e in catalog.entries] == ["box.stl", "robot_ball.urdf", "tools_can_1.obj"]
    broken = [(q.object_id, q.source_path) for q in catalog.quarantined]
    assert broken == [("broken.ply", str(meshes / "broken.ply"))]
    document = json.loads(catalog.catalog_path.read_text())
    assert [q["id"] for q in document["quarantined"]] == ["broken.ply"]
    assert "cannot parse as ply" in document["quarantined"][0]["reason"]
    entry = {e["id"]: e for e in document["objects"]}
    box = entry["box.stl"]
    assert box["family"] is None and box["source"] == "directory"
    assert box["extents_m"] == pytest.approx([0.1 / 0.03 * 0.04, 0.06 / 0.03 * 0.04, 0.04], abs=1e-8)
    meshes_written = sorted(p.name for p in catalog.meshes_dir.iterdir())
    assert meshes_written == ["box.stl.obj", "robot_ball.urdf.obj", "tools_can_1.obj.obj"]
    with Image.open(catalog.contact_sheet_path) as sheet:
        assert sheet.size == _sheet_size(3)


def test_directory_command_prints_quarantine_reasons(tmp_path) -> None:
    _write_mesh(tmp_path / "in" / "good.off", trimesh.creation.box(extents=(0.04, 0.05, 0.06)))
    (tmp_path / "in" / "empty.obj").write_bytes(b"")
    result = _objects("--source", "directory", "--path", str(tmp_path / "in"), "--out", str(tmp_path / "o"))
    assert result.exit_code == 0, result.output
    assert "prepared     1 objects from directory" in result.output
    assert "empty.obj: empty obj file" in result.output


def test_directory_sources_ids_sorting_and_urdf_parts(tmp_path) -> None:
    for name in ["b.obj", "a.stl", "a.obj", "sub/x y.ply", "notes.txt", "parts/p.obj"]:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")
    _urdf(tmp_path / "parts" / "thing.urdf", _mesh_link("l", "p.obj"))
    sources = directory_sources(tmp_path)
    assert [i for i, _ in sources] == ["a.obj", "a.stl", "b.obj", "parts_thing.urdf", "sub_x_y.ply"]
    assert [p.name for _, p in sources] == ["a.obj", "a.stl", "b.obj", "thing.urdf", "x y.ply"]


def test_directory_ids_are_unique_by_construction(tmp_path) -> None:
    # Issue 12: with '-N' suffixes for repeated stems, 'x-2.obj' and the second of 'x.obj', 'x.stl' shared an id.
    names = ["x-2.obj", "x.obj", "x.stl", "a b.obj", "a_b.obj", "d/e.obj", "d_e.obj"]
    for name in names:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"")
    ids = dict((p.relative_to(tmp_path).as_posix(), i) for i, p in directory_sources(tmp_path))
    assert len(set(ids.values())) == len(names)
    assert (ids["x-2.obj"], ids["x.obj"], ids["x.stl"]) == ("x-2.obj", "x.obj", "x.stl")
    # sanitising makes one id of these pairs, so each gets the hash of its exact path
    for pair in (("a b.obj", "a_b.obj"), ("d/e.obj", "d_e.obj")):
        for name in pair:
            digest = hashlib.sha256(name.encode()).hexdigest()[:8]
            assert ids[name] == f"{pair[1]}-{digest}"


def test_duplicate_object_ids_are_refused_by_plan_and_merge(tmp_path, monkeypatch) -> None:
    import factory.generation.job_plan

    spec = parse_spec({"name": "dup", "seed": 1, "objects": {"source": "directory", "path": str(tmp_path)}})
    twice = [ObjectSource(0, "same", None, "a.obj", None), ObjectSource(1, "same", None, "b.obj", None)]
    monkeypatch.setattr(factory.generation.job_plan, "object_sources", lambda _spec: twice)
    with pytest.raises(SourceError, match="same"):
        factory.generation.job_plan.make_plan(spec)


def test_directory_sources_refuses_missing_or_empty_directory(tmp_path) -> None:
    with pytest.raises(SourceError, match="not found"):
        directory_sources(tmp_path / "nope")
    with pytest.raises(SourceError, match="no mesh files"):
        directory_sources(tmp_path)


def test_pybullet_random_urdfs_from_the_real_package(tmp_path) -> None:
    import pybullet_data  # the [pybullet] extra: scripts/setup.sh installs it, so this runs, never skips

    root = Path(pybullet_data.getDataPath()) / "random_urdfs"
    sources = pybullet_sources()
    assert len(sources) == 1000
    assert sources[0] == ("rnd000", root / "000" / "000.urdf") and sources[-1][0] == "rnd999"
    # The URDF's mesh at its scale attribute (0.015 in every random_urdf), against trimesh reading the OBJ itself.
    raw = trimesh.load(root / "000" / "000.obj", force="mesh", process=False)
    loaded = load_mesh_file(root / "000" / "000.urdf", "rnd000")
    np.testing.assert_allclose(np.sort(loaded.vertices, axis=0), np.sort(raw.vertices * 0.015, axis=0), atol=1e-12)
    result = _objects("--source", "pybullet_random_urdfs", "--count", "3", "--out", str(tmp_path / "o"))
    assert result.exit_code == 0, result.output
    entries = json.loads((tmp_path / "o" / "catalog.json").read_text())["objects"]
    assert [e["id"] for e in entries] == ["rnd000", "rnd001", "rnd002"]


def test_pybullet_sources_without_pybullet_says_how_to_install(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "pybullet_data", None)
    with pytest.raises(SourceError, match=r"pip install -e \.\[pybullet\]"):
        pybullet_sources()


# -- URDF ------------------------------------------------------------------------------------------


def test_urdf_visual_scale_and_origin_are_applied(tmp_path) -> None:
    _write_mesh(tmp_path / "cube.obj", trimesh.creation.box(extents=(1.0, 1.0, 1.0)))
    # Scaled to 2 × 3 × 4 cm, turned 90° about z (x and y swap), moved to (1, 2, 3).
    link = _mesh_link("base", "cube.obj", scale="0.02 0.03 0.04", xyz="1 2 3", rpy=f"0 0 {math.pi / 2}")
    mesh = load_mesh_file(_urdf(tmp_path / "r.urdf", link))
    assert mesh.extents == pytest.approx([0.03, 0.02, 0.04])
    assert mesh.bounds.mean(axis=0) == pytest.approx([1.0, 2.0, 3.0])


def test_urdf_links_are_placed_by_their_joints(tmp_path) -> None:
    _write_mesh(tmp_path / "cube.obj", trimesh.creation.box(extents=(0.01, 0.01, 0.01)))
    links = _mesh_link("base", "cube.obj") + _mesh_link("tip", "cube.obj", xyz="0 0 0.01")
    joint = (
        '<joint name="j" type="fixed"><parent link="base"/><child link="tip"/>'
        '<origin xyz="0.05 0 0" rpy="0 0 0"/></joint>'
    )
    mesh = load_mesh_file(_urdf(tmp_path / "r.urdf", links, joint))
    assert len(mesh.faces) == 24
    assert mesh.bounds == pytest.approx(np.array([[-0.005, -0.005, -0.005], [0.055, 0.005, 0.015]]))


def test_urdf_primitive_visuals(tmp_path) -> None:
    link = '<link name="b"><visual><geometry><box size="0.01 0.02 0.03"/></geometry></visual></link>'
    assert load_mesh_file(_urdf(tmp_path / "r.urdf", link)).extents == pytest.approx([0.01, 0.02, 0.03])


# -- thumbnails ------------------------------------------------------------------------------------


def test_thumbnail_is_shaded_object_on_white() -> None:
    image = shaded_thumbnail(trimesh.creation.box(extents=(0.04, 0.04, 0.04)), size_px=64)
    assert image.shape == (64, 64, 3) and image.dtype == np.uint8
    assert (image[0, 0] == 255).all() and (image[-1, -1] == 255).all()  # background corners
    assert (image[32, 32] < 250).any()  # the cube covers the centre
    # Three visible faces of a cube from an oblique view: three distinct shades.
    covered = image[(image < 250).any(axis=2)]
    assert len(np.unique(covered // 8 * 8, axis=0)) >= 3


def test_paths_that_leave_the_source_folder_are_refused_by_name(tmp_path) -> None:
    folder = tmp_path / "meshes"
    outside = _write_mesh(tmp_path / "outside.obj", trimesh.creation.box(extents=(0.04, 0.05, 0.06)))
    _write_mesh(folder / "inside.obj", trimesh.creation.box(extents=(0.04, 0.05, 0.06)))
    _urdf(folder / "up.urdf", _mesh_link("l", "../outside.obj"))
    _urdf(folder / "absolute.urdf", _mesh_link("l", str(outside)))
    _urdf(folder / "sub" / "sibling.urdf", _mesh_link("l", "../inside.obj"))  # inside the folder: fine
    (folder / "linked.obj").symlink_to(outside)
    (folder / "inner").mkdir()
    (folder / "inner" / "escape.obj").symlink_to(outside)
    _urdf(folder / "via_link.urdf", _mesh_link("l", "inner/escape.obj"))
    spec = parse_spec({"name": "c", "seed": 1, "objects": {"source": "directory", "path": str(folder)}})
    catalog = build_catalog(spec, tmp_path / "out", progress=False)
    reasons = {q.object_id: q.reason for q in catalog.quarantined}
    # (inner/escape.obj is via_link.urdf's part, not an object of its own)
    assert sorted(reasons) == ["absolute.urdf", "linked.obj", "up.urdf", "via_link.urdf"]
    for reason in reasons.values():
        assert f"resolves to {outside}, outside the source folder {folder}" in reason
    assert [e.object_id for e in catalog.entries] == ["sub_sibling.urdf"]  # inside.obj is its part
    # Loading a file directly contains it in its own folder.
    with pytest.raises(MeshError, match="outside the source folder"):
        load_mesh_file(folder / "up.urdf")
