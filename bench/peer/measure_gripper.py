"""Measure a Dex-Net gripper folder's ``gripper.obj`` into the factory's collision pieces; print the Python module.

The factory ships no Dex-Net mesh (its licence is not the project's): ``factory/core/yumi_gripper.py`` holds
measurements of yumi_metal_spline, made by this script from the public file and written out as numbers.

- Fingers: each connected piece of the +y finger. A piece whose volume equals its bounding box's is a box; the
  root, an L of three boxes (its cross-member is half as thick as the finger, on +z for the +y finger and on
  −z for the −y one: the fingers are one part turned 180° about the approach axis), is given as those boxes;
  any other piece is its convex hull.
- Palm: the housing behind the fingers, a thin shell with a slot in front that the fingers run in, as thick
  as they are. Behind the roots' cross-members (the deepest an object between the fingers reaches in the mesh)
  it stands as its convex hull; in front of them, as the hulls of its parts above and below the slot.
- Hulls keep the fewest vertices that stay within ``--tolerance`` of the full hull (farthest point first).

Usage: ``python bench/peer/measure_gripper.py DEXNET_GRIPPER_FOLDER > factory/core/yumi_gripper.py``.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from cross_collision import gripper_in_grasp_frame  # noqa: E402 - the script's own folder

DECIMALS = 6  # 1 µm: the inner faces decide grasps as wide as the opening


def reduced_hull(points: np.ndarray, tolerance: float) -> np.ndarray:
    """The fewest hull vertices, added farthest first, whose hull every point of ``points`` (n, 3) is within
    ``tolerance`` metres of."""
    hull = ConvexHull(points)
    candidates = points[hull.vertices]
    # Start from the extremes along the 26 grid directions: never a flat set for a solid piece.
    directions = np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T
    centred = candidates - candidates.mean(axis=0)
    chosen = sorted({int(np.argmax(centred @ d)) for d in directions if d.any()})
    while True:
        sub = ConvexHull(candidates[chosen])
        outside = candidates @ sub.equations[:, :3].T + sub.equations[:, 3]  # (n, facets): > 0 outside
        distance = outside.max(axis=1)
        worst = int(np.argmax(distance))
        if distance[worst] <= tolerance:
            return candidates[sorted(chosen)]
        chosen.append(worst)


def root_boxes(piece: trimesh.Trimesh) -> list[tuple[np.ndarray, np.ndarray]]:
    """The root's boxes (low, high corners): its grid of distinct vertex coordinates, keeping the cells whose
    centres lie inside it."""
    grid = [np.unique(piece.vertices[:, i].round(DECIMALS)) for i in range(3)]
    cells = []
    for i in range(len(grid[0]) - 1):
        for j in range(len(grid[1]) - 1):
            for k in range(len(grid[2]) - 1):
                low = np.array([grid[0][i], grid[1][j], grid[2][k]])
                high = np.array([grid[0][i + 1], grid[1][j + 1], grid[2][k + 1]])
                if piece.contains([(low + high) / 2.0])[0]:
                    cells.append((low, high))
    return merge_cells(cells)


def merge_cells(cells: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Merge boxes that share a whole face, until none do."""
    boxes = [(low.copy(), high.copy()) for low, high in cells]
    merged = True
    while merged:
        merged = False
        for a in range(len(boxes)):
            for b in range(a + 1, len(boxes)):
                (la, ha), (lb, hb) = boxes[a], boxes[b]
                for axis in range(3):
                    others = [i for i in range(3) if i != axis]
                    same = np.allclose(la[others], lb[others]) and np.allclose(ha[others], hb[others])
                    if same and (np.isclose(ha[axis], lb[axis]) or np.isclose(hb[axis], la[axis])):
                        boxes[a] = (np.minimum(la, lb), np.maximum(ha, hb))
                        del boxes[b]
                        merged = True
                        break
                if merged:
                    break
            if merged:
                break
    return boxes


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("folder", help="a Dex-Net gripper folder (gripper.obj and its .tf files)")
    parser.add_argument("--tolerance", type=float, default=2e-4, help="hull reduction tolerance, metres")
    args = parser.parse_args()
    gripper = gripper_in_grasp_frame(args.folder)
    pieces = gripper.split(only_watertight=False)
    low_x = min(p.bounds[0][0] for p in pieces if p.bounds[0][1] > 0.0 and p.bounds[1][0] > -0.06)
    finger = [p for p in pieces if p.bounds[0][1] > 0.0 and p.bounds[0][0] >= low_x - 1e-9]
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    hulls: list[np.ndarray] = []
    for piece in sorted(finger, key=lambda p: -p.bounds[1][0]):
        extent = piece.bounds[1] - piece.bounds[0]
        if np.isclose(piece.volume, np.prod(extent), rtol=1e-3):
            boxes.append((piece.bounds[0], piece.bounds[1]))
        elif piece.volume < 0.6 * np.prod(extent):
            boxes.extend(root_boxes(piece))
        else:
            hulls.append(reduced_hull(piece.vertices, args.tolerance))

    # The cross-members' front face, and the slot: the fingers' thickness.
    cut = max(high[0] for low, high in boxes if low[1] < 0.01)
    slot_low = min(p.bounds[0][2] for p in finger)
    slot_high = max(p.bounds[1][2] for p in finger)
    housing = trimesh.util.concatenate([p for p in pieces if len(p.faces) > 1000])
    back = trimesh.intersections.slice_mesh_plane(housing, [-1.0, 0.0, 0.0], [cut, 0.0, 0.0])
    front = trimesh.intersections.slice_mesh_plane(housing, [1.0, 0.0, 0.0], [cut, 0.0, 0.0])
    palm = [reduced_hull(back.vertices, args.tolerance)]
    for normal, height in (([0.0, 0.0, 1.0], slot_high), ([0.0, 0.0, -1.0], slot_low)):
        plate = trimesh.intersections.slice_mesh_plane(front, normal, [0.0, 0.0, height])
        palm.append(reduced_hull(plate.vertices, args.tolerance))

    print(MODULE.format(tolerance=args.tolerance, cut=cut, slot_low=slot_low, slot_high=slot_high), end="")
    print("FINGER_BOXES = (")
    for low, high in boxes:
        print(f"    ({_point(low)}, {_point(high)}),")
    print(")")
    for name, group in (("FINGER_HULLS", hulls), ("PALM_HULLS", palm)):
        print(f"{name} = (")
        for hull in group:
            print("    (")
            for row in hull:
                print(f"        {_point(row)},")
            print("    ),")
        print(")")


def _point(row: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.6f}" for v in np.round(row, DECIMALS)) + ")"


MODULE = '''"""yumi_metal_spline's collision pieces in the grasp frame at full opening, metres, measured from Dex-Net's
gripper.obj by bench/peer/measure_gripper.py (hull tolerance {tolerance} m). Numbers only: the mesh itself is not
shipped.

FINGER_BOXES: the +y finger's boxes as (low corner, high corner); FINGER_HULLS: its convex pieces by hull
vertices; the −y finger is the +y finger turned 180° about x. PALM_HULLS: the housing behind x = {cut:.6f} m,
then its nose above and below the fingers' slot, z {slot_low:.6f} to {slot_high:.6f} m.
"""

'''


if __name__ == "__main__":
    main()
