"""Where the jaws of a parallel-jaw gripper touch a mesh: batched Embree ray casts along the jaw axis."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class Contacts:
    """Contacts of m jaw pairs closing on a mesh.

    valid : (m,) bool
        Both jaws start outside the object and touch it before reaching the grasp centre.
    points : (m, 2, 3) float64
        Contact points, metres (undefined where not valid).
    normals : (m, 2, 3) float64
        Unit OUTWARD face normals at the contacts.
    jaw_dirs : (m, 2, 3) float64
        Unit direction each jaw closes in: jaw 0 along +axis, jaw 1 along −axis.
    """

    valid: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    jaw_dirs: np.ndarray

    @property
    def widths(self) -> np.ndarray:
        """(m,) distance between the two contacts, metres."""
        return np.linalg.norm(self.points[:, 1] - self.points[:, 0], axis=1)


#: A contact model: (centers (m, 3) metres, unit axes (m, 3), opening metres, scalar or (m,)) → the jaws'
#: contacts (:func:`close_jaws`, or :func:`workers.grasps.closing.jaw_closer`'s choice).
JawCloser = Callable[[np.ndarray, np.ndarray, "float | np.ndarray"], "Contacts"]


def first_hits(mesh: trimesh.Trimesh, origins: np.ndarray, directions: np.ndarray, max_dist: float | np.ndarray):
    """First surface hit of each ray within ``max_dist``.

    Parameters
    ----------
    origins, directions : (r, 3) float64
        Ray origins (metres) and unit directions.
    max_dist : float or (r,) float64
        Farthest hit that counts, metres.

    Returns
    -------
    hit : (r,) bool
    distance : (r,) float64, metres (inf where no hit)
    face : (r,) int64, face index (−1 where no hit)
    """
    r = len(origins)
    distance = np.full(r, np.inf)
    face = np.full(r, -1, dtype=np.int64)
    if r:
        locations, ray_idx, tri_idx = mesh.ray.intersects_location(origins, directions, multiple_hits=False)
        if len(ray_idx):
            d = np.einsum("ij,ij->i", locations - origins[ray_idx], directions[ray_idx])
            distance[ray_idx] = d
            face[ray_idx] = tri_idx
    hit = (face >= 0) & (distance <= max_dist)
    return hit, distance, face


def close_jaws(mesh: trimesh.Trimesh, centers: np.ndarray, axes: np.ndarray, width: float | np.ndarray) -> Contacts:
    """Close jaws that start ``width``/2 either side of each centre along the axis, as Dex-Net's close_fingers.

    Each jaw moves inwards from its start as far as the grasp centre (Dex-Net's line of action spans
    (open width − close width)/2, and the close width is 0) and touches the first surface its ray meets
    there. The pair is invalid when either jaw meets nothing before the centre, or meets a surface from the
    inside (the jaw started inside the object, so the object is wider than the opening there).

    Parameters
    ----------
    centers : (m, 3) float64
        Grasp centres, metres, in the mesh frame.
    axes : (m, 3) float64
        Unit jaw axes (jaw 0 sits at centre − axis·width/2).
    width : float or (m,) float64
        Opening width, metres, one for all or one per grasp.
    """
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    m = len(centers)
    half = np.broadcast_to(np.asarray(width, dtype=np.float64) / 2.0, (m,))
    jaw_dirs = np.stack([axes, -axes], axis=1)  # (m,2,3)
    starts = centers[:, None, :] - jaw_dirs * half[:, None, None]
    origins = starts.reshape(-1, 3)
    dirs = jaw_dirs.reshape(-1, 3)
    hit, distance, face = first_hits(mesh, origins, dirs, max_dist=np.repeat(half, 2))
    normals = np.zeros((2 * m, 3))
    normals[hit] = mesh.face_normals[face[hit]]
    # A ray that meets a face from its back side started inside the object.
    entering = np.einsum("ij,ij->i", normals, dirs) < 0.0
    ok = (hit & entering).reshape(m, 2).all(axis=1)
    points = (origins + dirs * np.where(hit, distance, 0.0)[:, None]).reshape(m, 2, 3)
    return Contacts(valid=ok, points=points, normals=normals.reshape(m, 2, 3), jaw_dirs=jaw_dirs)
