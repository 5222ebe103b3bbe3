"""A user's gripper collision mesh (``gripper.collision_mesh``): read, checked against its sha256, placed in the
grasp frame.

The file is read where the grasp stage runs, like a mesh folder's objects, so on a cluster it must be reachable
from every worker at the same path. Its sha256 is part of the spec, so a dataset's config hash names the exact
gripper that labelled it, and a file edited since is refused rather than silently used.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np
import trimesh

from factory.core.gripper_spec import GripperMeshSpec
from factory.core.spec import JobSpec
from factory.generation.objects import SourceError
from workers.objects.mesh_prep import MeshError, mesh_from_bytes


@functools.lru_cache(maxsize=4)
def load_gripper_mesh(spec: GripperMeshSpec) -> trimesh.Trimesh:
    """The gripper mesh in the grasp frame at full opening, metres; cached per process (a job has one gripper).

    Raises :class:`SourceError` naming the file when it is missing, unreadable, not the file the spec's sha256
    names, or holds no triangles.
    """
    path = Path(spec.path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SourceError(f"gripper.collision_mesh: cannot read {path}: {exc.strerror or exc}") from None
    actual = hashlib.sha256(data).hexdigest()
    if actual != spec.sha256:
        raise SourceError(
            f"gripper.collision_mesh: {path} has sha256 {actual}, but the spec says {spec.sha256} "
            "(the file changed since the spec was written; put the new hash in the spec if the new file is meant)"
        )
    try:
        mesh = mesh_from_bytes(data, path.suffix, str(path))
    except MeshError as exc:
        raise SourceError(f"gripper.collision_mesh: {exc}") from None
    T = np.asarray(spec.transform, dtype=np.float64)
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * spec.unit_m @ T[:3, :3].T + T[:3, 3]
    # Merged vertices: formats like STL repeat each one per triangle, which would make a closed gripper look open
    # (no inside test) and every triangle a piece of its own.
    placed = trimesh.Trimesh(vertices, np.asarray(mesh.faces), process=False)
    placed.merge_vertices()
    placed.vertices.flags.writeable = False  # shared by every grasp stage of the process (lru_cache)
    return placed


def gripper_collision_mesh(spec: JobSpec) -> trimesh.Trimesh | None:
    """The job's gripper mesh (:func:`load_gripper_mesh`), or None when the job uses the gripper's boxes and hulls."""
    mesh_spec = spec.gripper.collision_mesh
    return None if mesh_spec is None else load_gripper_mesh(mesh_spec)
