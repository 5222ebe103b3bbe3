"""The contact model a job names (``grasps.contact_model``): a function that closes jaws on one object."""

from __future__ import annotations

from functools import partial

import trimesh

from workers.grasps.contacts import JawCloser, close_jaws
from workers.grasps.sdf import DistanceGrid, close_jaws_sdf, distance_grid


def jaw_closer(mesh: trimesh.Trimesh, model: str = "mesh", grid: DistanceGrid | None = None) -> JawCloser:
    """Close jaws on ``mesh`` (watertight, metres): ``mesh`` casts rays against its triangles and takes face
    normals; ``sdf`` marches Dex-Net's distance grid of it (``grid``, else built here: :mod:`workers.grasps.sdf`)."""
    if model == "mesh":
        return partial(close_jaws, mesh)
    if model == "sdf":
        return partial(close_jaws_sdf, grid if grid is not None else distance_grid(mesh))
    raise ValueError(f"unknown contact model {model!r} (known: mesh, sdf)")
