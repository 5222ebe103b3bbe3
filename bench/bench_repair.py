"""Watertight repair of open meshes: how well each method keeps the shape, at what cost.

Cases (each scaled so its smallest axis-aligned extent is the canonical 4 cm):

- "open": the real open or non-manifold surfaces that ``prepare_mesh`` cannot close by hole filling, Dex-Net's
  ``spray.obj`` and the open pieces of pybullet's ``random_urdfs/121``. The reference is the open surface
  itself, so ``added_m`` includes how far a patch over a hole lies from the hole's rim; no volume ratio.
- "holed": watertight real meshes (Dex-Net's box, clown, bar clamp; the largest piece of pybullet's first
  ``--urdfs`` random URDFs) without the 3 % of their faces (at least 3) nearest a seeded surface point.
  The reference is the intact surface, so the Hausdorff distance and the volume ratio measure the repair.

Per case and method one line: symmetric Hausdorff distance (``kept_m``: reference surface to result, how far
the given surface moved; ``added_m``: result to reference), volume ratio, seconds and whether the result is one
watertight, outward-wound solid. Then one summary line per method. Methods: ``hull`` (the old fallback);
``winding-N`` (:func:`workers.objects.mesh_prep.winding_solid`: N cells across, default simplification); ``manifold3d``
(taking the surface as it is); and, where their packages are importable, ``mesh2sdf`` (its fix mode, 128
cells), ``voxel`` (trimesh voxelize, fill, marching cubes; 100 cells) and ``pymeshfix``.
Usage: ``python bench/bench_repair.py [--urdfs 30] [--methods hull,winding-64]``.
"""

from __future__ import annotations

import argparse
import subprocess
import time
from collections import defaultdict
from collections.abc import Callable

import manifold3d
import numpy as np
import trimesh
from common import emit

from factory.core.spec import ObjectsSpec
from workers.objects.mesh_prep import farthest_distance, mesh_from_bytes, winding_solid

DEXNET_REPO = "/work/.mirror/BerkeleyAutomation+dex-net/repo"
DEXNET_MESHES = {
    "spray": "data/meshes/example/spray.obj",
    "box": "data/meshes/example/box.obj",
    "clown": "data/meshes/example/clown.obj",
    "bar_clamp": "data/test/models/bar_clamp.obj",
}
TARGET_SCALE_M = 0.04
HOLE_FRACTION = 0.03  # of the faces, at least HOLE_MIN_FACES
HOLE_MIN_FACES = 3
SAMPLE_SPACING_M = 5e-4  # Hausdorff samples every 0.5 mm (at most 0.3 mm low), below every method's error


def dexnet_mesh(name: str) -> trimesh.Trimesh:
    """One of Dex-Net's example meshes, read from its repository's mirror (see ``DEXNET_REPO``)."""
    show = ["git", "-C", DEXNET_REPO, "show", f"HEAD:{DEXNET_MESHES[name]}"]
    return mesh_from_bytes(subprocess.run(show, capture_output=True, check=True).stdout, "obj", name)


def urdf_mesh(index: int) -> trimesh.Trimesh:
    import pybullet_data

    path = f"{pybullet_data.getDataPath()}/random_urdfs/{index:03d}/{index:03d}.obj"
    return trimesh.load(path, process=False, force="mesh")


def canonical_scale(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh merged, consistently wound and scaled so its smallest axis-aligned extent is 4 cm."""
    mesh = mesh.copy()
    mesh.merge_vertices()
    trimesh.repair.fix_normals(mesh, multibody=True)
    mesh.apply_scale(TARGET_SCALE_M / mesh.extents.min())
    return mesh


def open_pieces(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """The pieces of a mesh that are neither closed nor flat, as ``prepare_mesh`` would have to close them."""
    pieces = mesh.split(only_watertight=False)
    return [p for p in pieces if not p.is_watertight and np.linalg.svd(p.vertices - p.vertices.mean(0))[1][-1] > 1e-9]


def holed(mesh: trimesh.Trimesh, seed: int) -> trimesh.Trimesh:
    """The mesh without the ``HOLE_FRACTION`` of its faces whose centres lie nearest a seeded surface point."""
    centre = trimesh.sample.sample_surface(mesh, 1, seed=seed)[0][0]
    count = max(HOLE_MIN_FACES, round(HOLE_FRACTION * len(mesh.faces)))
    nearest = np.argsort(np.linalg.norm(mesh.triangles_center - centre, axis=1), kind="stable")[:count]
    keep = np.ones(len(mesh.faces), dtype=bool)
    keep[nearest] = False
    out = mesh.copy()
    out.update_faces(keep)
    out.remove_unreferenced_vertices()
    return out


def cases(urdfs: int) -> list[tuple[str, str, trimesh.Trimesh, trimesh.Trimesh]]:
    """(name, kind, surface to repair, reference surface) for every case."""
    spray = canonical_scale(dexnet_mesh("spray"))
    out = [("spray", "open", spray, spray)]
    u121 = canonical_scale(urdf_mesh(121))
    out += [(f"urdf121 piece {k}", "open", p, p) for k, p in enumerate(open_pieces(u121))]
    intact = [(name, canonical_scale(dexnet_mesh(name))) for name in ("box", "clown", "bar_clamp")]
    for i in range(urdfs):
        pieces = canonical_scale(urdf_mesh(i)).split(only_watertight=True)
        intact.append((f"urdf{i:03d}", max(pieces, key=lambda p: p.volume)))
    out += [(f"{name} holed", "holed", holed(mesh, seed=k), mesh) for k, (name, mesh) in enumerate(intact)]
    return out


Repair = Callable[[trimesh.Trimesh], trimesh.Trimesh | None]


def hull(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(mesh.vertices)


def winding(cells: int) -> Repair:
    """What ``prepare_mesh`` does to an open piece, at ``cells`` cells and the default simplification."""

    def repair(mesh: trimesh.Trimesh) -> trimesh.Trimesh | None:
        solid = winding_solid(mesh, float(mesh.extents.max()) / cells, ObjectsSpec().repair_simplify)
        return None if solid is None else from_manifold(solid)

    return repair


def from_manifold(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    out = solid.to_mesh64()
    return trimesh.Trimesh(out.vert_properties[:, :3], out.tri_verts, process=False)


def as_manifold(mesh: trimesh.Trimesh) -> trimesh.Trimesh | None:
    solid = manifold3d.Manifold(
        manifold3d.Mesh64(vert_properties=mesh.vertices, tri_verts=mesh.faces.astype(np.uint64))
    )
    return from_manifold(solid) if solid.status() == manifold3d.Error.NoError else None


def mesh2sdf_fix(mesh: trimesh.Trimesh, size: int = 128) -> trimesh.Trimesh:
    import mesh2sdf

    centre, half = mesh.bounds.mean(axis=0), mesh.extents.max() / 2 / 0.9  # its grid spans [-1, 1]
    _, out = mesh2sdf.compute(
        (mesh.vertices - centre) / half, mesh.faces, size, fix=True, level=2 / size, return_mesh=True
    )
    return trimesh.Trimesh(out.vertices * half + centre, out.faces, process=False)


def voxel_fill(mesh: trimesh.Trimesh, cells: int = 100) -> trimesh.Trimesh:
    grid = mesh.voxelized(mesh.extents.max() / cells).fill()
    return grid.marching_cubes.apply_transform(grid.transform)


def meshfix(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    import pymeshfix

    vertices, faces = pymeshfix.clean_from_arrays(mesh.vertices, mesh.faces.astype(np.int32))
    return trimesh.Trimesh(vertices, faces, process=False)


def methods() -> dict[str, Repair]:
    found = {"hull": hull, **{f"winding-{n}": winding(n) for n in (32, 64, 100)}, "manifold3d": as_manifold}
    for name, fn, module in (
        ("mesh2sdf", mesh2sdf_fix, "mesh2sdf"),
        ("voxel", voxel_fill, "skimage"),
        ("pymeshfix", meshfix, "pymeshfix"),
    ):
        try:
            __import__(module)
        except ImportError:
            continue
        found[name] = fn
    return found


def measure(kind: str, surface: trimesh.Trimesh, reference: trimesh.Trimesh, repair: Repair) -> dict | None:
    """One repair's figures (see the module), or None where it gives no mesh."""
    start = time.perf_counter()
    result = repair(surface.copy())
    seconds = time.perf_counter() - start
    if result is None or len(result.faces) == 0:
        return None
    kept = farthest_distance(reference, result, SAMPLE_SPACING_M)
    added = farthest_distance(result, reference, SAMPLE_SPACING_M)
    return {
        "hausdorff_m": max(kept, added),
        "kept_m": round(kept, 6),
        "added_m": round(added, 6),
        "volume_ratio": round(abs(result.volume) / reference.volume, 4) if kind == "holed" else None,
        "volume_m3": float(abs(result.volume)),
        "faces": len(result.faces),
        "seconds": round(seconds, 3),
        "solid": bool(result.is_volume and result.body_count == 1),
    }


def summarise(method: str, rows: list[tuple[str, dict | None]]) -> None:
    """One line per method: Hausdorff and volume error over the holed cases, seconds and solids over all."""
    done = [row for _, row in rows if row is not None]
    holed_rows = [row for kind, row in rows if kind == "holed" and row is not None]
    if not holed_rows:
        emit("repair", "failed_cases", len(rows) - len(done), "cases", method=method)
        return
    errors = [abs(row["volume_ratio"] - 1.0) for row in holed_rows]
    hausdorff = [row["hausdorff_m"] for row in holed_rows]
    seconds = [row["seconds"] for row in done]
    emit(
        "repair",
        "median_hausdorff_m_holed",
        float(np.median(hausdorff)),
        "m",
        method=method,
        max_hausdorff_m_holed=round(max(hausdorff), 6),
        median_volume_error=round(float(np.median(errors)), 4),
        max_volume_error=round(max(errors), 4),
        median_seconds=round(float(np.median(seconds)), 3),
        max_seconds=round(max(seconds), 3),
        solid_fraction=round(sum(row["solid"] for row in done) / len(rows), 3),
        failed_cases=len(rows) - len(done),
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--urdfs", type=int, default=30)
    parser.add_argument("--methods", default=None, help="comma-separated subset of the methods")
    args = parser.parse_args()
    chosen = {k: v for k, v in methods().items() if args.methods is None or k in args.methods.split(",")}
    rows: dict[str, list[tuple[str, dict | None]]] = defaultdict(list)
    for name, kind, surface, reference in cases(args.urdfs):
        for method, repair in chosen.items():
            row = measure(kind, surface, reference, repair)
            rows[method].append((kind, row))
            if row is None:
                emit("repair", "failed", 1, "case", case=name, kind=kind, method=method)
            else:
                extra = {k: v for k, v in row.items() if k != "hausdorff_m"}
                emit("repair", "hausdorff_m", row["hausdorff_m"], "m", case=name, kind=kind, method=method, **extra)
    for method, method_rows in rows.items():
        summarise(method, method_rows)


if __name__ == "__main__":
    main()
