"""The gripper's collision geometry as a picture: three orthographic views of its pieces in the grasp frame.

A user who types in a gripper's boxes and hulls (or brings a mesh) sees what the collision check will use before
running a job: ``factory validate JOB --gripper-png PATH``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from factory.core.gripper_spec import GripperSpec
from factory.core.plotting import pyplot, save_figure
from workers.grasps.gripper import gripper_boxes, gripper_hulls

#: (title, the grasp-frame axes drawn across and up): the approach from the side, from above, and head-on.
VIEWS = (
    ("side: approach x, thickness z", (0, 2)),
    ("top: approach x, jaw axis y", (0, 1)),
    ("head-on: jaw axis y, thickness z", (1, 2)),
)


def piece_outlines(
    gripper: GripperSpec, axes: tuple[int, int], mesh: trimesh.Trimesh | None = None
) -> list[tuple[str, np.ndarray]]:
    """Each collision piece at full opening projected on the plane of two grasp-frame ``axes``.

    Returns (part, polygon) pairs: part is 'finger' or 'palm' ('mesh' for each triangle of a collision mesh),
    polygon an (m, 2) array of the projection's outline in metres, counter-clockwise (a triangle's three
    corners for a mesh).
    """
    if mesh is not None:
        return [("mesh", triangle[:, list(axes)]) for triangle in np.asarray(mesh.triangles)]
    centers, half = gripper_boxes(gripper)
    fingers = 2 * len(gripper.finger_boxes)
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    boxes = [c + corners * h for c, h in zip(centers, half, strict=True)]
    pieces = [("finger" if i < fingers else "palm", points) for i, points in enumerate(boxes)]
    hull_fingers = 2 * len(gripper.finger_hulls)
    pieces += [("finger" if i < hull_fingers else "palm", p) for i, p in enumerate(gripper_hulls(gripper))]
    return [(part, _outline(points[:, list(axes)])) for part, points in pieces]


def _outline(points: np.ndarray) -> np.ndarray:
    """The convex outline of (n, 2) points, counter-clockwise; a flat projection keeps its extreme points."""
    try:
        hull = ConvexHull(points)
    except QhullError:  # the piece seen edge-on: a segment
        order = np.lexsort(points.T[::-1])
        return points[[order[0], order[-1]]]
    return points[hull.vertices]


def save_gripper_figure(gripper: GripperSpec, path: Path, mesh: trimesh.Trimesh | None = None) -> None:
    """Write the three views of the gripper's collision pieces (or of ``mesh``) as a PNG at ``path``."""
    from matplotlib.collections import PolyCollection

    plt = pyplot()
    fig, panels = plt.subplots(1, 3, figsize=(15, 5))
    colours = {"palm": "tab:orange", "finger": "tab:blue", "mesh": "tab:gray"}  # drawn in this order
    names = "xyz"
    for panel, (title, axes) in zip(panels, VIEWS, strict=True):
        outlines = piece_outlines(gripper, axes, mesh)
        for part in colours:
            polygons = [100.0 * p for name, p in outlines if name == part]
            if polygons:
                edge = "none" if part == "mesh" else "black"
                alpha = 0.08 if part == "mesh" else 0.35
                collection = PolyCollection(polygons, facecolors=colours[part], edgecolors=edge, alpha=alpha)
                panel.add_collection(collection)
        panel.plot([0.0], [0.0], "k+", markersize=12)  # the grasp centre
        panel.autoscale()
        panel.set_aspect("equal")
        panel.grid(True, alpha=0.3)
        panel.set_title(title)
        panel.set_xlabel(f"grasp {names[axes[0]]} (cm)")
        panel.set_ylabel(f"grasp {names[axes[1]]} (cm)")
    source = "collision mesh" if mesh is not None else "fingers blue, palm orange"
    fig.suptitle(f"{gripper.name}: collision geometry at full opening {100 * gripper.max_width_m:g} cm ({source})")
    fig.tight_layout()
    save_figure(fig, path)
