"""Mesh preparation: turn a raw triangle mesh into the canonical, watertight solid every later stage uses.

Dex-Net 2.0 centred each mesh on its bounding-box centre, aligned it to its principal axes, rescaled it so
the smallest bounding-box dimension is 4 cm and gave it a 1 kg mass centred in the bounding box
(``../shared/reference/dexnet2-facts.md`` §2.2). This module does the same, after the repairs that make
downstream ray casting, collision checking and stable-pose computation well defined. Anything it cannot
repair raises :class:`MeshError` naming the object and the reason.
"""

from __future__ import annotations

import hashlib
import io
import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import igl
import manifold3d
import numpy as np
import trimesh
from scipy.spatial import QhullError

from workers.objects.repairs import HULLED, REMESHED

if TYPE_CHECKING:  # only the spec's type: this module reads its fields by attribute
    from factory.core.spec import ObjectsSpec

# Vertices are stored and hashed on a 1 nm grid: far below any geometric tolerance of the pipeline, far
# above float64 noise, so equal geometry gives equal bytes.
HASH_GRID_M = 1e-9
# A solid whose volume is below this fraction of its largest extent cubed is treated as flat.
MIN_RELATIVE_VOLUME = 1e-6
# Vertex spread below this fraction of the largest spread along some direction means a flat or linear mesh.
MIN_RELATIVE_THICKNESS = 1e-9
# Principal moments closer than this fraction of the largest are treated as equal (a symmetric shape).
DEGENERATE_MOMENTS = 1e-4
# Vertices within this fraction of the largest distance from a symmetry axis are on its rim; at most this
# many rim directions are tried as in-plane axes.
RIM_TOLERANCE = 1e-6
MAX_RIM_DIRECTIONS = 64
# Third moments (of the shape scaled to unit radius) below this are treated as zero: the shape does not
# fix the axis' direction, and the pose with the smallest hash is taken instead.
SKEW_TOLERANCE = 1e-6


# Below this largest extent (in the file's unit) a mesh is refused: oriented bounds, hulls and repairs lose all
# precision on it (a 1e-12-sized box fails inside trimesh). 1e-6 is a micrometre in metres, a nanometre in mm.
MIN_EXTENT = 1e-6


class MeshError(ValueError):
    """A mesh that cannot be used: ``object_id`` names the object, ``reason`` says why."""

    def __init__(self, object_id: str, reason: str):
        self.object_id = object_id
        self.reason = reason
        super().__init__(f"object {object_id}: {reason}")

    def __reduce__(self):
        # Exceptions pickle their args by default; this one's args are the formatted message, so rebuild
        # from the fields instead (Ray ships exceptions between processes).
        return (MeshError, (self.object_id, self.reason))


@dataclass(frozen=True, eq=False)
class PreparedMesh:
    """A canonical object mesh.

    Attributes
    ----------
    object_id : str
        The object's id.
    mesh : trimesh.Trimesh
        Watertight, outward-wound, float64 vertices in metres; bounding-box centre at the origin; x, y, z
        the principal axes of least, middle and greatest moment of inertia; vertices in canonical order.
    content_hash : str
        sha256 hex of the canonical vertex and face encoding (see :func:`content_hash`).
    repairs : tuple of str
        What was done to the input beyond the canonical pose, in order, e.g. "merged 12 duplicate vertices".
    repair_hausdorff_m : float or None
        Where a piece was remeshed or replaced by its convex hull (the repairs that change its shape), the
        largest symmetric Hausdorff distance between such a piece's surface as given and its solid, in metres
        after the canonical scaling; it includes how far a patch over a hole lies from the hole's rim. None
        when no piece was remeshed or hulled.
    mass_kg : float
        Object mass.
    center_of_mass : numpy.ndarray
        (3,) centre of mass in metres: the bounding-box centre, which is the origin.
    """

    object_id: str
    mesh: trimesh.Trimesh
    content_hash: str
    repairs: tuple[str, ...]
    mass_kg: float
    center_of_mass: np.ndarray = field(default_factory=lambda: np.zeros(3))
    repair_hausdorff_m: float | None = None

    @property
    def extents_m(self) -> tuple[float, float, float]:
        """Bounding-box size along x, y, z in metres, on the 1 nm vertex grid."""
        x, y, z = (round(float(e), 9) for e in self.mesh.extents)
        return x, y, z

    @property
    def volume_m3(self) -> float:
        """Enclosed volume in cubic metres."""
        return float(self.mesh.volume)


def concatenate(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """The meshes as one mesh, vertices and faces in order (``trimesh.util.concatenate``, narrowed: trimesh
    annotates it as returning any ``Geometry``, but meshes in give a mesh out)."""
    return cast(trimesh.Trimesh, trimesh.util.concatenate(meshes))


def mesh_from_bytes(data: bytes, file_type: str, object_id: str) -> trimesh.Trimesh:
    """Parse a mesh file's bytes into one triangle mesh, unprocessed.

    A scene's meshes are concatenated with their scene transforms applied. Raises :class:`MeshError` for
    empty or unreadable data and for files that hold no triangles (point clouds, paths, empty scenes).
    """
    file_type = file_type.lower().lstrip(".")
    if not data:
        raise MeshError(object_id, f"empty {file_type} file (0 bytes)")
    if file_type not in trimesh.available_formats():
        raise MeshError(object_id, f"unsupported file type '{file_type}'")
    try:
        loaded = trimesh.load(io.BytesIO(data), file_type=file_type, process=False)
    except Exception as exc:  # noqa: BLE001 - parsers raise anything on bad input; report it as one type
        raise MeshError(object_id, f"cannot parse as {file_type}: {type(exc).__name__}: {exc}") from None
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if not meshes:
            raise MeshError(object_id, f"{file_type} file contains no mesh geometry (empty scene or unreadable)")
        return concatenate(meshes)
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(object_id, f"not a mesh: the {file_type} file holds a {type(loaded).__name__}")
    return loaded


def prepare_mesh(mesh: trimesh.Trimesh, object_id: str, spec: ObjectsSpec) -> PreparedMesh:
    """Validate, repair and canonicalise one object mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The raw mesh, in any unit; it is not modified.
    object_id : str
        Named in errors and recorded in the result.
    spec : ObjectsSpec
        Face limit, scaling mode, target scale (metres), mass and the remeshing grid of the repairs.

    Returns
    -------
    PreparedMesh
        See the class. The hash does not depend on vertex or face order, nor on the pose the mesh came in
        (for meshes that need no union or remeshing, whose output triangulation follows the input's pose; and for
        bodies of revolution with at most ``MAX_RIM_DIRECTIONS`` rim vertices).

    Raises
    ------
    MeshError
        For non-finite vertices, too few or too many faces, flat or zero-volume geometry, and anything the
        repairs (vertex merging, hole filling, manifold union, winding-number remeshing, convex-hull fallback)
        cannot make solid.
    """
    vertices, faces = _checked_arrays(mesh, object_id, spec.max_faces)
    repairs: list[str] = []
    distances: list[float] = []
    try:
        solid = _solid(trimesh.Trimesh(vertices, faces, process=False), object_id, spec, repairs, distances)
        volume = float(solid.volume)
        if not volume > MIN_RELATIVE_VOLUME * float(solid.extents.max()) ** 3:
            raise MeshError(object_id, f"zero or near-zero volume ({volume:.3g} for extents {solid.extents.tolist()})")
        digest, canonical_vertices, canonical_faces, scale = _canonical_pose(solid, spec)
    except MeshError:
        raise
    except Exception as exc:  # noqa: BLE001 - the geometry libraries fail on degenerate input in many ways
        raise MeshError(
            object_id,
            f"degenerate geometry the mesh tools cannot process (slivers, duplicate or collinear faces?): "
            f"{type(exc).__name__}: {exc}",
        ) from None
    return PreparedMesh(
        object_id=object_id,
        mesh=trimesh.Trimesh(canonical_vertices, canonical_faces, process=False),
        content_hash=digest,
        repairs=tuple(repairs),
        mass_kg=spec.mass_kg,
        # Rounded to the vertex grid: below it the figure is noise, and catalogs should compare as text.
        repair_hausdorff_m=round(max(distances) * scale, 9) if distances else None,
    )


def canonical_arrays(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices on the hash grid in lexicographic order, faces re-indexed, rotated and sorted.

    Parameters
    ----------
    vertices : numpy.ndarray
        (n, 3) float positions in metres.
    faces : numpy.ndarray
        (m, 3) int vertex indices, counter-clockwise seen from outside.

    Returns
    -------
    tuple of numpy.ndarray
        (n, 3) float64 vertices rounded to ``HASH_GRID_M`` and sorted by x, then y, then z; (m, 3) int64
        faces, each rotated so its smallest index comes first (winding kept), sorted row-wise.
    """
    # Adding 0.0 turns -0.0 into 0.0 so the bytes of equal values agree.
    grid = np.round(np.asarray(vertices, dtype=np.float64) / HASH_GRID_M) * HASH_GRID_M + 0.0
    order = np.lexsort((grid[:, 2], grid[:, 1], grid[:, 0]))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    a, b, c = rank[np.asarray(faces, dtype=np.int64)].T
    b_first, c_first = (b < a) & (b < c), (c < a) & (c < b)
    rolled = np.column_stack(
        [
            np.where(b_first, b, np.where(c_first, c, a)),
            np.where(b_first, c, np.where(c_first, a, b)),
            np.where(b_first, a, np.where(c_first, b, c)),
        ]
    )
    rolled = rolled[np.lexsort((rolled[:, 2], rolled[:, 1], rolled[:, 0]))]
    return grid[order], rolled


def content_hash(vertices: np.ndarray, faces: np.ndarray) -> str:
    """sha256 hex of canonical arrays from :func:`canonical_arrays`.

    Parameters
    ----------
    vertices : numpy.ndarray
        (n, 3) float64 canonical vertices, metres.
    faces : numpy.ndarray
        (m, 3) int64 canonical faces.
    """
    digest = hashlib.sha256()
    digest.update(f"vertices {len(vertices)} faces {len(faces)}\n".encode())
    digest.update(np.ascontiguousarray(vertices, dtype="<f8").tobytes())
    digest.update(np.ascontiguousarray(faces, dtype="<i8").tobytes())
    return digest.hexdigest()


def _checked_arrays(mesh: trimesh.Trimesh, object_id: str, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The mesh's (n, 3) float64 vertices and (m, 3) int64 faces, after the checks that need no geometry."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(vertices) == 0 or len(faces) == 0:
        raise MeshError(object_id, f"empty mesh ({len(vertices)} vertices, {len(faces)} faces)")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(object_id, f"not a triangle mesh (vertices {vertices.shape}, faces {faces.shape})")
    if np.isnan(vertices).any():
        raise MeshError(object_id, f"{int(np.isnan(vertices).any(axis=1).sum())} vertices have NaN coordinates")
    if np.isinf(vertices).any():
        raise MeshError(object_id, f"{int(np.isinf(vertices).any(axis=1).sum())} vertices have inf coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(object_id, f"face indices out of range for {len(vertices)} vertices")
    if len(faces) < 4:
        raise MeshError(object_id, f"too few faces: {len(faces)} (a closed surface needs at least 4)")
    if len(faces) > max_faces:
        raise MeshError(object_id, f"too many faces: {len(faces)} > max_faces {max_faces}")
    extent = float(np.ptp(vertices, axis=0).max())
    if extent < MIN_EXTENT:
        raise MeshError(
            object_id,
            f"too small to measure: its largest extent is {extent:.3g} (below {MIN_EXTENT:g} in the file's unit; "
            "a wrong unit?), where floating-point geometry breaks down",
        )
    return vertices, faces


def _solid(
    mesh: trimesh.Trimesh, object_id: str, spec: ObjectsSpec, repairs: list[str], distances: list[float]
) -> trimesh.Trimesh:
    """One watertight, outward-wound body as manifold3d returns it (degenerate slivers collapsed).

    A mesh that already is one closed, consistently wound body goes straight to manifold3d: merging
    near-coincident vertices of a valid solid (CSG output has some) could only break it. Anything else is
    cleaned, split into connected pieces, each piece closed (see :func:`_closed_piece`, which appends to
    ``repairs`` and ``distances``) and the pieces united.
    """
    if _is_flat(mesh.vertices):
        raise MeshError(object_id, "zero volume: all vertices lie in one plane or on one line (flat mesh)")
    if mesh.is_volume and mesh.body_count == 1:
        solid = _as_manifold(mesh)
        if solid is not None:
            result = _from_manifold(solid)
            if len(result.faces) < len(mesh.faces):
                repairs.append(f"collapsed {len(mesh.faces) - len(result.faces)} degenerate faces")
            return result
    work = _cleaned(mesh, object_id, repairs)
    pieces = work.split(only_watertight=False, repair=False)
    flat = [piece for piece in pieces if _is_flat(piece.vertices)]
    if flat:
        # A planar piece (a stray sheet or triangle) encloses nothing; the solid is the rest.
        pieces = [piece for piece in pieces if not _is_flat(piece.vertices)]
        repairs.append(f"dropped {len(flat)} flat pieces ({sum(len(p.faces) for p in flat)} faces)")
    solids = [
        _closed_piece(
            piece,
            f"piece {number} of {len(pieces)}" if len(pieces) > 1 else "the mesh",
            object_id,
            spec,
            repairs,
            distances,
        )
        for number, piece in enumerate(pieces, 1)
    ]
    if len(solids) > 1:
        repairs.append(f"united {len(solids)} pieces into one solid")
    united = manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add) if len(solids) > 1 else solids[0]
    if united.is_empty():
        raise MeshError(object_id, "unrepairable: the union of its pieces is empty")
    result = _from_manifold(united)
    if not result.is_volume:
        raise MeshError(object_id, "unrepairable: the repaired mesh is still not a closed, consistently wound solid")
    return result


def _cleaned(mesh: trimesh.Trimesh, object_id: str, repairs: list[str]) -> trimesh.Trimesh:
    """Merge duplicate vertices, drop degenerate and duplicate faces and stray vertices, fix winding."""
    total = len(mesh.faces)
    if not mesh.nondegenerate_faces().any():
        raise MeshError(object_id, f"all {total} faces are degenerate (zero area)")

    before = len(mesh.vertices)
    mesh.merge_vertices()
    if len(mesh.vertices) < before:
        repairs.append(f"merged {before - len(mesh.vertices)} duplicate vertices")

    f = mesh.faces
    # Only faces that repeat a vertex are dropped: zero-area slivers with three distinct vertices keep the
    # surface closed, and manifold3d collapses them.
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    if not keep.all():
        mesh.update_faces(keep)
        repairs.append(f"dropped {int((~keep).sum())} degenerate faces")
    unique = np.zeros(len(mesh.faces), dtype=bool)
    unique[mesh.unique_faces()] = True
    if not unique.all():
        mesh.update_faces(unique)
        repairs.append(f"dropped {int((~unique).sum())} duplicate faces")
    if len(mesh.faces) < 4:
        raise MeshError(object_id, f"too few faces after cleaning: {len(mesh.faces)} of {total} left")

    before = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()
    if len(mesh.vertices) < before:
        repairs.append(f"removed {before - len(mesh.vertices)} unreferenced vertices")

    wound = mesh.faces.copy()
    trimesh.repair.fix_normals(mesh, multibody=True)
    flipped = int(np.any(mesh.faces != wound, axis=1).sum())
    if flipped:
        repairs.append(f"re-wound {flipped} faces to outward normals")
    return mesh


def _closed_piece(
    piece: trimesh.Trimesh, label: str, object_id: str, spec: ObjectsSpec, repairs: list[str], distances: list[float]
) -> manifold3d.Manifold:
    """One connected piece as a manifold solid, by the first repair that works.

    As it is; with its small holes filled (trimesh fills three- and four-sided ones, which keeps every given
    triangle); remeshed from its winding number (:func:`winding_remesh`, ``spec.repair_cells`` cells across,
    which keeps the shape to about a cell) and simplified within ``spec.repair_simplify`` of a cell; else as
    its convex hull, the last resort, which fills every concavity. The last two change the shape: their
    symmetric Hausdorff distance to the piece as given (in the input's unit) is appended to ``distances``.
    """
    if not piece.is_watertight and trimesh.repair.fill_holes(piece):
        trimesh.repair.fix_normals(piece)
        repairs.append(f"filled holes in {label}")
    solid = _as_manifold(piece)
    if solid is not None:
        return solid
    spacing = float(piece.extents.max()) / spec.repair_cells
    solid = winding_solid(piece, spacing, spec.repair_simplify)
    if solid is not None:
        repairs.append(
            f"{REMESHED} {label} watertight from its winding number ({spec.repair_cells} cells across; "
            "open or non-manifold surface)"
        )
    else:
        solid = _as_manifold(_convex_hull(piece, object_id, label))
        if solid is None:
            raise MeshError(object_id, f"unrepairable: neither {label} nor its convex hull is a manifold solid")
        repairs.append(f"{HULLED} for {label} (open or non-manifold surface; remeshing failed)")
    distances.append(hausdorff_distance(piece, _from_manifold(solid), spacing))
    return solid


def winding_solid(piece: trimesh.Trimesh, spacing: float, simplify: float) -> manifold3d.Manifold | None:
    """:func:`winding_remesh` as a manifold solid, simplified within ``simplify`` cells; None where it fails."""
    remeshed = winding_remesh(piece, spacing)
    solid = None if remeshed is None else _as_manifold(remeshed)
    # Marching cubes tiles flat and gently curved parts with many more triangles than they need.
    return None if solid is None else solid.simplify(simplify * spacing)


def winding_remesh(piece: trimesh.Trimesh, spacing: float) -> trimesh.Trimesh | None:
    """The solid an open or non-manifold surface bounds, as the zero level set of its signed distance.

    Inside is where the generalized winding number exceeds 1/2 (Jacobson et al. 2013): a closed part of the
    surface bounds what it bounds exactly and a hole is spanned by a smooth patch, whatever the triangles'
    connectivity. The magnitude is the exact distance to the surface, so marching cubes places the given
    surface to well within a cell. Like Dex-Net's SDF of the raw mesh, features thinner than a cell are lost.

    Parameters
    ----------
    piece : trimesh.Trimesh
        One connected surface, consistently wound where it can be (its signed volume tells outward).
    spacing : float
        Grid cell size, in the piece's unit.

    Returns
    -------
    trimesh.Trimesh or None
        The closed surface, components smaller than a cell dropped; None where nothing is inside.
    """
    vertices = np.ascontiguousarray(piece.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(piece.faces if piece.volume >= 0 else piece.faces[:, ::-1], dtype=np.int64)
    nodes, counts = _grid_nodes(vertices, spacing)
    distance = np.sqrt(igl.point_mesh_squared_distance(nodes, vertices, faces)[0])
    inside = igl.fast_winding_number(vertices, faces, nodes) > 0.5
    level_vertices, level_faces, _ = igl.marching_cubes(np.where(inside, -distance, distance), nodes, *counts, 0.0)
    if len(level_faces) == 0:
        return None
    bodies = trimesh.Trimesh(level_vertices, level_faces, process=False).split(only_watertight=False)
    kept = [body for body in bodies if abs(body.volume) >= spacing**3]
    return concatenate(kept) if kept else None


def _grid_nodes(vertices: np.ndarray, spacing: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Nodes of a grid of ``spacing`` around (n, 3) vertices: (k, 3) positions, x fastest, and the counts.

    A margin of 1.5 cells keeps the level set inside the grid, so it closes, and keeps axis-aligned faces of
    the bounding box off the nodes, where marching cubes would make zero-area triangles.
    """
    low = vertices.min(axis=0) - 1.5 * spacing
    counts = np.floor((vertices.max(axis=0) - low) / spacing).astype(np.int64) + 3
    z, y, x = np.meshgrid(*(low[k] + spacing * np.arange(counts[k]) for k in (2, 1, 0)), indexing="ij")
    nx, ny, nz = (int(c) for c in counts)
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()]), (nx, ny, nz)


def hausdorff_distance(a: trimesh.Trimesh, b: trimesh.Trimesh, spacing: float) -> float:
    """Symmetric Hausdorff distance between two triangle surfaces, in their unit, to within ``spacing``.

    Each surface is sampled at the vertices of its subdivision into edges no longer than ``spacing`` (every
    point of it then lies within ``spacing`` / sqrt(3) of a sample) and each sample's distance to the other
    surface is exact, so the figure is deterministic and at most that much below the true one.
    """
    return max(farthest_distance(a, b, spacing), farthest_distance(b, a, spacing))


def farthest_distance(a: trimesh.Trimesh, b: trimesh.Trimesh, spacing: float) -> float:
    """The largest distance from a sample of surface ``a`` (see :func:`hausdorff_distance`) to surface ``b``."""
    samples, _ = trimesh.remesh.subdivide_to_size(a.vertices, a.faces, max_edge=spacing, max_iter=20)
    squared = igl.point_mesh_squared_distance(
        np.ascontiguousarray(samples, dtype=np.float64),
        np.ascontiguousarray(b.vertices, dtype=np.float64),
        np.ascontiguousarray(b.faces, dtype=np.int64),
    )[0]
    return float(np.sqrt(squared.max()))


def _is_flat(vertices: np.ndarray) -> bool:
    """True when (n, 3) vertices lie in one plane or on one line, relative to their largest spread."""
    spread = np.linalg.svd(vertices - vertices.mean(axis=0), compute_uv=False)
    return len(spread) < 3 or bool(spread[-1] <= MIN_RELATIVE_THICKNESS * spread[0])


def _as_manifold(mesh: trimesh.Trimesh) -> manifold3d.Manifold | None:
    """The mesh as a manifold3d solid, or None when it is not a closed oriented 2-manifold."""
    if not mesh.is_watertight:
        return None
    if mesh.volume < 0:
        mesh.invert()
    solid = manifold3d.Manifold(
        manifold3d.Mesh64(
            vert_properties=np.array(mesh.vertices, dtype=np.float64, order="C"),
            tri_verts=np.array(mesh.faces, dtype=np.uint64, order="C"),
        )
    )
    if solid.status() != manifold3d.Error.NoError or solid.is_empty():
        return None
    return solid


def _from_manifold(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    out = solid.to_mesh64()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=False)


def _convex_hull(mesh: trimesh.Trimesh, object_id: str, label: str) -> trimesh.Trimesh:
    try:
        return trimesh.convex.convex_hull(mesh.vertices)
    except QhullError as exc:
        raise MeshError(object_id, f"zero volume: no convex hull of {label} ({str(exc).splitlines()[0]})") from None


def _canonical_pose(mesh: trimesh.Trimesh, spec: ObjectsSpec) -> tuple[str, np.ndarray, np.ndarray, float]:
    """The mesh in a principal frame, bounding-box centre at the origin, scaled per the spec.

    Returns the content hash, the canonical (n, 3) vertices in metres and (m, 3) faces, and the scale factor
    from the mesh's unit to metres. Of the
    principal frames the shape cannot tell apart (see :func:`_principal_frames`) the one giving the
    smallest hash is taken, so the same mesh gets the same pose whatever pose it came in.
    """
    centred = mesh.vertices - mesh.center_mass
    candidates = []
    for axes in _principal_frames(centred, mesh.faces, mesh.moment_inertia):
        vertices = centred @ axes.T
        vertices -= (vertices.min(axis=0) + vertices.max(axis=0)) / 2.0
        extents = vertices.max(axis=0) - vertices.min(axis=0)
        scale = {"min": spec.target_scale_m / extents.min(), "max": spec.target_scale_m / extents.max()}.get(
            spec.scaling_mode, 1.0
        )
        vertices *= scale
        canonical = canonical_arrays(vertices, mesh.faces)
        candidates.append((content_hash(*canonical), *canonical, float(scale)))
    return min(candidates, key=lambda c: c[0])


def _principal_frames(vertices: np.ndarray, faces: np.ndarray, inertia: np.ndarray) -> list[np.ndarray]:
    """The right-handed principal frames of a solid that its moments and skew cannot tell apart.

    Parameters
    ----------
    vertices : numpy.ndarray
        (n, 3) vertices relative to the centre of mass.
    faces : numpy.ndarray
        (m, 3) outward-wound faces of a closed mesh.
    inertia : numpy.ndarray
        (3, 3) inertia tensor about the centre of mass.

    Returns
    -------
    list of numpy.ndarray
        (3, 3) rotations whose rows are the new x, y, z axes in the old frame, least moment first.

    Notes
    -----
    Axes are the inertia eigenvectors. Where two moments coincide (a body of revolution, a regular
    prism) any axes of that plane are principal and floating-point noise would pick them; candidates are
    then the directions of the vertices farthest from the symmetry axis, which a symmetric shape maps
    onto each other (with too many of them the smallest bounding rectangle's axes); where all three
    coincide (a cube), the smallest bounding box's axes in every order.
    An eigenvector's sign is arbitrary: axes are turned, two at a time so the frame stays right-handed,
    so the third moment of the solid along each is positive (the heavier tail points to +x, +y, +z);
    where it vanishes (the shape is symmetric across that axis' plane) both turns are candidates.
    """
    values, vectors = np.linalg.eigh(inertia)
    axes = vectors.T.copy()
    tied = np.diff(values) <= DEGENERATE_MOMENTS * values[-1]
    if tied.all():
        # No moment tells the axes apart: each order of the smallest box's axes is a candidate.
        box = trimesh.bounds.oriented_bounds(vertices)[0][:3, :3]
        bases = [box[list(order)] for order in itertools.permutations(range(3))]
    elif tied.any():
        k = int(np.argmax(tied))  # moments k and k + 1 coincide
        bases = []
        for rotation in _in_plane_rotations(vertices @ axes[k : k + 2].T):
            base = axes.copy()
            base[k : k + 2] = rotation @ axes[k : k + 2]
            bases.append(base)
    else:
        bases = [axes]
    moments = _third_moments(vertices / np.linalg.norm(vertices, axis=1).max(), faces)  # pose-free size
    frames = []
    for base in bases:
        if np.linalg.det(base) < 0:
            base = base * np.array([[1.0], [1.0], [-1.0]])
        skew = np.einsum("ijk,ni,nj,nk->n", moments, base, base, base)
        free = np.abs(skew) <= SKEW_TOLERANCE
        flip = (skew < 0) & ~free
        if flip.sum() % 2:
            # Turning an odd number of axes would mirror the shape: turn one more, one without skew if any
            # (the shape is symmetric across its plane), else the one with the least.
            flip[int(np.argmax(free)) if free.any() else int(np.argmin(np.abs(skew)))] ^= True
        signed = np.where(flip[:, None], -base, base)
        for pair in [(), *itertools.combinations(np.flatnonzero(free), 2)]:
            turned = signed.copy()
            turned[list(pair)] *= -1.0
            frames.append(turned)
    # A half turn of one rim direction is often another rim direction: try each distinct frame once.
    _, first = np.unique(np.round(np.array(frames), 6).reshape(len(frames), 9), axis=0, return_index=True)
    return [frames[i] for i in np.sort(first)]


def _in_plane_rotations(points: np.ndarray) -> list[np.ndarray]:
    """(2, 2) rotations taking the x axis to each direction of the (n, 2) points farthest from the origin.

    With more than ``MAX_RIM_DIRECTIONS`` such directions, the one rotation of the smallest bounding
    rectangle is returned instead.
    """
    radius = np.linalg.norm(points, axis=1)
    rim = points[radius >= radius.max() * (1.0 - RIM_TOLERANCE)]
    directions = rim / np.linalg.norm(rim, axis=1, keepdims=True)
    # Rounding only groups repeats (the top and bottom rims of a can); the exact directions are used.
    _, first = np.unique(np.round(directions, 6), axis=0, return_index=True)
    if len(first) > MAX_RIM_DIRECTIONS:
        return [trimesh.bounds.oriented_bounds_2D(points)[0][:2, :2]]
    return [np.array([[c, s], [-s, c]]) for c, s in directions[np.sort(first)]]


def _third_moments(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The (3, 3, 3) tensor T with T·u·u·u = ∫ (u·x)³ dV over the closed mesh, for any direction u.

    Exact, by summing signed tetrahedra from the origin: for a tetrahedron 0, p1, p2, p3 of volume V,
    ∫ (u·x)³ dV = V · h3(u·p1, u·p2, u·p3) / 20, with h3 the complete homogeneous symmetric polynomial of
    degree 3, h3 = (P1³ + 3 P1 P2 + 2 P3) / 6 in the power sums P of its arguments.
    """
    tri = vertices[faces]  # (m, 3 corners, 3 coordinates)
    weight = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0 / 120.0
    total = tri.sum(axis=1)
    second = np.einsum("mai,maj->mij", tri, tri)
    return (
        np.einsum("m,mi,mj,mk->ijk", weight, total, total, total)
        + 3.0 * np.einsum("m,mi,mjk->ijk", weight, total, second)
        + 2.0 * np.einsum("m,mai,maj,mak->ijk", weight, tri, tri, tri)
    )
