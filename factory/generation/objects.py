"""The object catalog: load or generate each object, prepare it, and write meshes, catalog.json and a contact sheet.

This is the I/O side of stage 1. The science lives in ``workers.objects``: :mod:`workers.objects.procedural`
builds the seeded shapes, :mod:`workers.objects.mesh_prep` repairs and canonicalises every mesh,
:mod:`workers.objects.stable_poses` finds its resting poses, :mod:`workers.objects.thumbnail` draws it. An object
that cannot be prepared is quarantined: recorded in catalog.json with the reason, while the build goes on.

Output layout under ``out_dir``::

    meshes/<object_id>.obj   prepared meshes (metres, canonical pose)
    catalog.json             one entry per prepared object, plus the quarantined ones
    contact_sheet.png        labelled thumbnails of the prepared objects
"""

from __future__ import annotations

import hashlib
import importlib
import io
import json
import math
import os
import re
import xml.etree.ElementTree as ET
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from PIL import Image, ImageDraw
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

from factory.core.errors import BadInput
from factory.core.progress import progress as progress_on_stderr
from factory.core.seeding import rng_for
from factory.core.spec import JobSpec
from factory.core.storage import write_file_atomic
from workers.objects.mesh_prep import MeshError, PreparedMesh, concatenate, mesh_from_bytes, prepare_mesh
from workers.objects.procedural import FAMILIES, ObjectRecipe, build_mesh, sample_recipe
from workers.objects.stable_poses import StablePoses, compute_stable_poses
from workers.objects.thumbnail import shaded_thumbnail

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".urdf")
CATALOG_FILE = "catalog.json"
CONTACT_SHEET_FILE = "contact_sheet.png"
MESHES_DIR = "meshes"
CATALOG_VERSION = 1
THUMBNAIL_PX = 128
LABEL_PX = 28
# A sheet of every object of a 1,500-object job would be ~25 megapixels; the first few hundred show the set.
SHEET_MAX_OBJECTS = 400
# Nine decimals of a metre keep the prepared 1 nm vertex grid exactly in the OBJ text.
OBJ_DIGITS = 9


class SourceError(BadInput, ValueError):
    """An object source that cannot be listed: a missing directory, no mesh files, a missing optional extra."""


@dataclass(frozen=True)
class CatalogEntry:
    """One prepared object as catalog.json records it (``to_json``); lengths in metres."""

    object_id: str
    family: str | None
    source: str
    source_path: str | None
    content_hash: str
    mesh_file: str
    extents_m: tuple[float, float, float]
    volume_m3: float
    num_faces: int
    mass_kg: float
    center_of_mass_m: tuple[float, float, float]
    stable_pose_count: int
    params: dict[str, Any] | None
    repairs: tuple[str, ...]
    # Hausdorff distance (m) of a remesh or hull repair; None where no repair changed the shape.
    repair_hausdorff_m: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The entry as JSON; ``repair_hausdorff_m`` only where set, as in catalogs older than the field."""
        optional = {} if self.repair_hausdorff_m is None else {"repair_hausdorff_m": self.repair_hausdorff_m}
        return {
            "id": self.object_id,
            "family": self.family,
            "source": self.source,
            "source_path": self.source_path,
            "content_hash": self.content_hash,
            "mesh_file": self.mesh_file,
            "extents_m": list(self.extents_m),
            "volume_m3": self.volume_m3,
            "num_faces": self.num_faces,
            "mass_kg": self.mass_kg,
            "center_of_mass_m": list(self.center_of_mass_m),
            "stable_pose_count": self.stable_pose_count,
            "params": self.params,
            "repairs": list(self.repairs),
            **optional,
        }


@dataclass(frozen=True)
class Quarantined:
    """An object left out of the catalog, and why."""

    object_id: str
    reason: str
    source_path: str | None

    def to_json(self) -> dict[str, Any]:
        return {"id": self.object_id, "reason": self.reason, "source_path": self.source_path}


@dataclass(frozen=True)
class Catalog:
    """The result of :func:`build_catalog`: entries in catalog order and where everything was written."""

    entries: tuple[CatalogEntry, ...]
    quarantined: tuple[Quarantined, ...]
    out_dir: Path
    catalog_path: Path
    contact_sheet_path: Path
    meshes_dir: Path


@dataclass(frozen=True)
class ObjectSource:
    """An object to prepare: its identity and where its raw mesh comes from (a procedural recipe or a file).

    Plain data, so it can travel to a Ray task.
    """

    index: int
    object_id: str
    family: str | None
    source_path: str | None
    params: dict[str, Any] | None
    source_root: str | None = None

    def load(self) -> trimesh.Trimesh:
        """The raw mesh; raises :class:`MeshError` naming the object when it cannot be read. A file (and every
        mesh a URDF refers to) must lie inside ``source_root``, the source folder, symlinks resolved."""
        if self.params is not None:
            return build_mesh(ObjectRecipe(self.object_id, self.family or "", self.index, self.params))
        return load_mesh_file(self.source_path or "", self.object_id, self.source_root)


# -- loading mesh files --------------------------------------------------------------------------


def load_mesh_file(path: str | Path, object_id: str | None = None, root: str | Path | None = None) -> trimesh.Trimesh:
    """Read an OBJ, STL, PLY, OFF, GLB or URDF file as one triangle mesh, in the file's own units.

    A URDF contributes every link's <visual> geometry (mesh files with their scale, boxes, cylinders,
    spheres), each placed by its <origin> and its link's pose in the zero joint configuration.
    ``object_id`` (default: the file's stem) is named in errors. The file and every mesh a URDF names must
    resolve (symlinks followed) inside ``root``, the source folder (default: the file's own folder); a
    path like '../../outside.obj', an absolute one or a symlink that leaves it is refused. Raises
    :class:`MeshError`.
    """
    path = Path(path)
    object_id = object_id or sanitize_id(path.stem)
    root = Path(root) if root is not None else path.parent
    if not path.is_file():
        raise MeshError(object_id, f"mesh file not found: {path}")
    _contained(path, root, object_id)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(object_id, f"unsupported file type '{suffix}' ({path}); supported: {', '.join(MESH_SUFFIXES)}")
    if suffix == ".urdf":
        return _load_urdf(path, object_id, root)
    return mesh_from_bytes(_read_bytes(path, object_id), suffix, object_id)


def _contained(path: Path, root: Path, object_id: str) -> None:
    """Refuse a file that resolves outside the source folder ``root``."""
    resolved, folder = path.resolve(), root.resolve()
    if not resolved.is_relative_to(folder):
        raise MeshError(object_id, f"{path} resolves to {resolved}, outside the source folder {folder}")


def _read_bytes(path: Path, object_id: str) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise MeshError(object_id, f"cannot read {path}: {exc.strerror or exc}") from None


def _parse_urdf(path: Path, object_id: str) -> ET.Element:
    try:
        root = ET.fromstring(_read_bytes(path, object_id))
    except ET.ParseError as exc:
        raise MeshError(object_id, f"not valid URDF XML ({path}): {exc}") from None
    if root.tag != "robot":
        raise MeshError(object_id, f"not a URDF ({path}): the root element is <{root.tag}>, not <robot>")
    return root


def _floats(text: str | None, count: int, default: float, what: str, object_id: str) -> np.ndarray:
    """Parse a URDF attribute of ``count`` space-separated floats; one value is repeated (as for scale)."""
    if text is None:
        return np.full(count, default)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        raise MeshError(object_id, f"URDF {what} is not a list of numbers: {text!r}") from None
    if len(values) == 1 and count > 1:
        values = np.repeat(values, count)
    if len(values) != count or not np.isfinite(values).all():
        raise MeshError(object_id, f"URDF {what} must be {count} finite numbers, got {text!r}")
    return values


def _origin(element: ET.Element | None, object_id: str) -> np.ndarray:
    """The 4×4 transform of a URDF <origin xyz rpy> (fixed-axis roll, pitch, yaw); identity when absent."""
    if element is None:
        return np.eye(4)
    roll, pitch, yaw = _floats(element.get("rpy"), 3, 0.0, "origin rpy", object_id)
    transform = trimesh.transformations.euler_matrix(roll, pitch, yaw, "sxyz")
    transform[:3, 3] = _floats(element.get("xyz"), 3, 0.0, "origin xyz", object_id)
    return transform


def _link_poses(root: ET.Element, object_id: str) -> dict[str, np.ndarray]:
    """Each link's pose in the root link's frame with every joint at zero, from the joints' <origin>s."""
    children: dict[str, list[tuple[str, np.ndarray]]] = {}
    child_links = set()
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            raise MeshError(object_id, f"URDF joint '{joint.get('name')}' lacks a <parent> or <child>")
        children.setdefault(parent.get("link", ""), []).append(
            (child.get("link", ""), _origin(joint.find("origin"), object_id))
        )
        child_links.add(child.get("link", ""))
    poses: dict[str, np.ndarray] = {}
    stack = [(link.get("name", ""), np.eye(4)) for link in root.findall("link") if link.get("name") not in child_links]
    while stack:
        name, pose = stack.pop()
        if name in poses:
            raise MeshError(object_id, f"URDF kinematic tree has a loop through link '{name}'")
        poses[name] = pose
        stack.extend((child, pose @ offset) for child, offset in children.get(name, []))
    return poses


def _visual_file(mesh: ET.Element, urdf: Path, object_id: str) -> Path:
    filename = mesh.get("filename")
    if not filename:
        raise MeshError(object_id, f"URDF <mesh> without a filename ({urdf})")
    if filename.startswith("package://"):
        raise MeshError(object_id, f"URDF mesh '{filename}' uses package:// paths, which are not supported")
    return urdf.parent / filename.removeprefix("file://")


def _visual_geometry(geometry: ET.Element, urdf: Path, object_id: str, root: Path) -> trimesh.Trimesh:
    """One <visual><geometry> as a mesh in the visual's own frame; a mesh file must lie inside ``root``."""
    shape = next(iter(geometry), None)
    if shape is None:
        raise MeshError(object_id, f"URDF <geometry> is empty ({urdf})")
    if shape.tag == "mesh":
        path = _visual_file(shape, urdf, object_id)
        if not path.is_file():
            raise MeshError(object_id, f"URDF mesh file not found: {path}")
        _contained(path, root, object_id)
        mesh = mesh_from_bytes(_read_bytes(path, object_id), path.suffix, object_id)
        mesh.apply_scale(_floats(shape.get("scale"), 3, 1.0, "mesh scale", object_id))
        return mesh
    if shape.tag == "box":
        return trimesh.creation.box(extents=_floats(shape.get("size"), 3, 0.0, "box size", object_id))
    if shape.tag == "cylinder":
        radius = _floats(shape.get("radius"), 1, 0.0, "cylinder radius", object_id)[0]
        length = _floats(shape.get("length"), 1, 0.0, "cylinder length", object_id)[0]
        return trimesh.creation.cylinder(radius=radius, height=length, sections=32)
    if shape.tag == "sphere":
        return trimesh.creation.icosphere(3, radius=_floats(shape.get("radius"), 1, 0.0, "sphere radius", object_id)[0])
    raise MeshError(object_id, f"unsupported URDF geometry <{shape.tag}> ({urdf})")


def _load_urdf(path: Path, object_id: str, root: Path) -> trimesh.Trimesh:
    robot = _parse_urdf(path, object_id)
    poses = _link_poses(robot, object_id)
    parts = []
    for link in robot.findall("link"):
        for visual in link.findall("visual"):
            geometry = visual.find("geometry")
            if geometry is None:
                raise MeshError(object_id, f"URDF <visual> without <geometry> in link '{link.get('name')}'")
            part = _visual_geometry(geometry, path, object_id, root)
            part.apply_transform(poses.get(link.get("name", ""), np.eye(4)) @ _origin(visual.find("origin"), object_id))
            parts.append(part)
    if not parts:
        raise MeshError(object_id, f"URDF has no <visual> geometry ({path})")
    return concatenate(parts)


def _urdf_mesh_files(path: Path) -> list[Path]:
    """The mesh files a URDF's visuals and collisions refer to; none if it cannot be parsed (loading reports that)."""
    try:
        root = ET.fromstring(path.read_bytes())
    except (OSError, ET.ParseError):
        return []
    files = []
    for mesh in root.iter("mesh"):
        filename = mesh.get("filename") or ""
        if filename and not filename.startswith("package://"):
            # Normalised, not resolved: a URDF names a part by its path; a symlink elsewhere with the same
            # target stays an object of its own (and is refused if it leaves the folder).
            files.append(Path(os.path.abspath(path.parent / filename.removeprefix("file://"))))
    return files


# -- object sources ------------------------------------------------------------------------------


def sanitize_id(text: str) -> str:
    """An object id from free text: runs of characters outside [A-Za-z0-9._-] become '_'."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_.-") or "object"


def directory_sources(path: str | Path) -> list[tuple[str, Path]]:
    """(object id, file) for every mesh file under ``path``, sorted by relative path.

    The id is the relative path with its suffix, sanitised ('chairs/oak 2.obj' → 'chairs_oak_2.obj'). Where
    sanitising makes two paths one id ('a b.obj' and 'a_b.obj'), each of them gets '-' and the first 8 hex
    digits of the sha256 of its exact relative path appended instead. Ids therefore never depend on which other
    files are present except for such a pair, and are unique: a plain id ends in its mesh suffix, an appended one
    in eight hex digits. Mesh files that a URDF in the tree refers to are parts of that URDF's object, not
    objects of their own. Raises :class:`SourceError`.
    """
    root = Path(path)
    if not root.is_dir():
        raise SourceError(f"object directory not found: {root}")
    files = sorted(
        (p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES),
        key=lambda p: p.relative_to(root).as_posix(),
    )
    parts = {part for f in files if f.suffix.lower() == ".urdf" for part in _urdf_mesh_files(f)}
    files = [f for f in files if Path(os.path.abspath(f)) not in parts]
    if not files:
        raise SourceError(f"no mesh files ({', '.join(MESH_SUFFIXES)}) under {root}")
    relative = [f.relative_to(root).as_posix() for f in files]
    base = [sanitize_id(r) for r in relative]
    shared = {b for b, n in Counter(base).items() if n > 1}
    return [
        (f"{b}-{hashlib.sha256(r.encode()).hexdigest()[:8]}" if b in shared else b, f)
        for b, r, f in zip(base, relative, files, strict=True)
    ]


def pybullet_sources() -> list[tuple[str, Path]]:
    """(object id, URDF) for pybullet_data's random_urdfs 000..999, ids 'rnd000'…; needs the pybullet extra."""
    try:
        pybullet_data = importlib.import_module("pybullet_data")
    except ImportError:
        raise SourceError(
            "objects.source 'pybullet_random_urdfs' needs the optional pybullet package: pip install -e .[pybullet]"
        ) from None
    root = Path(pybullet_data.getDataPath()) / "random_urdfs"
    if not root.is_dir():
        raise SourceError(f"pybullet_data has no random_urdfs folder ({root})")
    sources = [
        (f"rnd{d.name}", d / f"{d.name}.urdf") for d in sorted(root.iterdir()) if (d / f"{d.name}.urdf").is_file()
    ]
    if not sources:
        raise SourceError(f"no random_urdfs/NNN/NNN.urdf files under {root}")
    return sources


def plan_catalog(count: int, seed: int, families: Sequence[str] | None = None) -> list[ObjectRecipe]:
    """The first ``count`` procedural recipes of a job seed.

    Families are assigned by :func:`family_sequence` over ``families`` (all families by default), so every
    prefix of the catalog follows the family weights; object i's parameters are drawn from
    ``rng_for(seed, "object", str(i))``, so an object depends only on the seed, its index and the families.
    """
    names = family_sequence(count, families or tuple(FAMILIES))
    return [sample_recipe(i, family, rng_for(seed, "object", str(i))) for i, family in enumerate(names)]


def family_sequence(count: int, families: Sequence[str]) -> list[str]:
    """The family of each of the first ``count`` objects: a deterministic weighted round robin.

    Each next object goes to the family furthest below its quota (its weight in ``FAMILIES`` over the total
    of the families named, times the objects so far), ties to the first in catalog order. The quota arithmetic
    is exact in integers, so the sequence is the same everywhere; with the catalog's weights every prefix of n
    objects holds each family's n × share to within one object (tests/test_procedural.py checks it).
    """
    unknown = sorted(set(families) - set(FAMILIES))
    if unknown:
        raise ValueError(f"unknown object family '{unknown[0]}' (known: {', '.join(FAMILIES)})")
    names = [f for f in FAMILIES if f in families]
    weights = [FAMILIES[f].weight for f in names]
    total = sum(weights)
    counts = [0] * len(names)
    sequence = []
    for n in range(1, count + 1):
        # Deficit of family k after n objects, in units of 1 / total: n * weight - count * total.
        k = max(range(len(names)), key=lambda j: (n * weights[j] - counts[j] * total, -j))
        counts[k] += 1
        sequence.append(names[k])
    return sequence


def object_sources(spec: JobSpec) -> list[ObjectSource]:
    """The objects a spec asks for, in catalog order; raises :class:`SourceError` before anything is written."""
    o = spec.objects
    if o.source == "procedural":
        return [
            ObjectSource(r.index, r.object_id, r.family, None, r.params)
            for r in plan_catalog(o.count, spec.seed, o.families)
        ]
    if o.source == "directory":
        assert o.path is not None  # noqa: S101 - JobSpec's validator requires objects.path for this source
        root, files = str(o.path), directory_sources(o.path)
    else:
        files = pybullet_sources()
        root = str(files[0][1].parent.parent)  # random_urdfs/
    return [ObjectSource(i, object_id, None, str(f), None, root) for i, (object_id, f) in enumerate(files[: o.count])]


# -- building the catalog ------------------------------------------------------------------------


def build_catalog(spec: JobSpec, out_dir: str | Path, progress: bool = True) -> Catalog:
    """Prepare every object of ``spec.objects`` and write meshes, catalog.json and the contact sheet.

    Objects that fail preparation (:class:`MeshError`) or have no stable pose above the spec's minimum
    probability are quarantined with their reason. Every file is written under a temporary name and
    renamed into place, so a crash never leaves a half-written file. Raises :class:`SourceError` when the
    source cannot be listed; nothing is written then.
    """
    pending = object_sources(spec)
    out_dir = Path(out_dir)
    meshes_dir = out_dir / MESHES_DIR
    meshes_dir.mkdir(parents=True, exist_ok=True)
    entries: list[CatalogEntry] = []
    quarantined: list[Quarantined] = []
    thumbnails: list[tuple[np.ndarray, str]] = []
    columns = (
        TextColumn("objects"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.description}"),
    )
    with progress_on_stderr(*columns, enabled=progress) as bar:  # stdout stays the report
        task = bar.add_task("", total=len(pending))
        for item in pending:
            bar.update(task, description=item.object_id)
            try:
                prepared, poses = prepare_object(item, spec)
            except MeshError as exc:
                quarantined.append(Quarantined(item.object_id, exc.reason, item.source_path))
            else:
                mesh_file = f"{MESHES_DIR}/{item.object_id}.obj"
                write_file_atomic(out_dir / mesh_file, _obj_bytes(prepared.mesh))
                entries.append(catalog_entry(item, prepared, len(poses), mesh_file, spec))
                if len(thumbnails) < SHEET_MAX_OBJECTS:
                    thumbnails.append((shaded_thumbnail(prepared.mesh, THUMBNAIL_PX), _label(item)))
            bar.advance(task)
    catalog_path, sheet_path = out_dir / CATALOG_FILE, out_dir / CONTACT_SHEET_FILE
    write_file_atomic(sheet_path, _contact_sheet(thumbnails))
    document = {
        "version": CATALOG_VERSION,
        "job": spec.name,
        "seed": spec.seed,
        "objects_spec": spec.objects.model_dump(mode="json"),
        "stable_poses_spec": spec.stable_poses.model_dump(mode="json"),
        "objects": [e.to_json() for e in entries],
        "quarantined": [q.to_json() for q in quarantined],
        "contact_sheet": CONTACT_SHEET_FILE,
    }
    text = json.dumps(document, sort_keys=True, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    write_file_atomic(catalog_path, text.encode("utf-8"))
    return Catalog(tuple(entries), tuple(quarantined), out_dir, catalog_path, sheet_path, meshes_dir)


#: The sizes (metres, smallest and largest bounding-box extent) an object may have once scaled: outside them it is
#: a mesh in other units or no object a tabletop gripper could pick, and it is quarantined with the reason.
PLAUSIBLE_EXTENT_M = (0.002, 2.0)


def check_size(prepared: PreparedMesh, scaling_mode: str) -> None:
    """Raise :class:`MeshError` (quarantine) for an object outside :data:`PLAUSIBLE_EXTENT_M` once scaled."""
    low, high = min(prepared.extents_m), max(prepared.extents_m)
    if not (PLAUSIBLE_EXTENT_M[0] <= low and high <= PLAUSIBLE_EXTENT_M[1]):
        raise MeshError(
            prepared.object_id,
            f"{low * 1000:.3g} to {high * 1000:.3g} mm across after scaling_mode '{scaling_mode}', outside the "
            f"{PLAUSIBLE_EXTENT_M[0] * 1000:g} mm to {PLAUSIBLE_EXTENT_M[1]:g} m an object a parallel-jaw gripper "
            "picks can be (a mesh in other units? scaling_mode 'min' or 'max' sets its size)",
        )


def prepare_object(item: ObjectSource, spec: JobSpec) -> tuple[PreparedMesh, StablePoses]:
    """Load, prepare and find the stable poses of one object; raises :class:`MeshError` to quarantine it."""
    prepared = prepare_mesh(item.load(), item.object_id, spec.objects)
    check_size(prepared, spec.objects.scaling_mode)
    poses = compute_stable_poses(prepared.mesh, spec.stable_poses, prepared.center_of_mass)
    if len(poses) == 0:
        raise MeshError(item.object_id, f"no stable pose with probability above {spec.stable_poses.min_probability}")
    return prepared, poses


def catalog_entry(
    item: ObjectSource, prepared: PreparedMesh, pose_count: int, mesh_file: str, spec: JobSpec
) -> CatalogEntry:
    """The catalog.json record of a prepared object."""
    com_x, com_y, com_z = prepared.center_of_mass
    return CatalogEntry(
        object_id=item.object_id,
        family=item.family,
        source=spec.objects.source,
        source_path=item.source_path,
        content_hash=prepared.content_hash,
        mesh_file=mesh_file,
        extents_m=prepared.extents_m,
        volume_m3=prepared.volume_m3,
        num_faces=len(prepared.mesh.faces),
        mass_kg=prepared.mass_kg,
        center_of_mass_m=(float(com_x), float(com_y), float(com_z)),
        stable_pose_count=pose_count,
        params=item.params,
        repairs=prepared.repairs,
        repair_hausdorff_m=prepared.repair_hausdorff_m,
    )


def _label(item: ObjectSource) -> str:
    return f"{item.object_id}\n{item.family or Path(item.source_path or '').suffix.lstrip('.') or 'file'}"


def _obj_bytes(mesh: trimesh.Trimesh) -> bytes:
    text = trimesh.exchange.obj.export_obj(
        mesh, include_normals=False, include_color=False, include_texture=False, digits=OBJ_DIGITS, header=None
    )
    return text.encode("utf-8")


def _contact_sheet(thumbnails: list[tuple[np.ndarray, str]]) -> bytes:
    """PNG bytes of a grid of labelled thumbnails, roughly square."""
    columns = max(1, math.ceil(math.sqrt(len(thumbnails))))
    rows = max(1, math.ceil(len(thumbnails) / columns))
    cell_h = THUMBNAIL_PX + LABEL_PX
    sheet = Image.new("RGB", (columns * THUMBNAIL_PX, rows * cell_h), "white")
    draw = ImageDraw.Draw(sheet)
    if not thumbnails:
        draw.text((4, 4), "no prepared objects", fill="black")
    for k, (image, label) in enumerate(thumbnails):
        x, y = (k % columns) * THUMBNAIL_PX, (k // columns) * cell_h
        sheet.paste(Image.fromarray(image), (x, y))
        draw.multiline_text((x + 4, y + THUMBNAIL_PX + 1), label, fill="black", spacing=1)
    buffer = io.BytesIO()
    sheet.save(buffer, format="PNG")
    return buffer.getvalue()
