"""Our collision check against Dex-Net's on the same grasps and poses, from a peer run's per-object npz files.

Each npz holds Dex-Net's grasps (``centers``, ``axes``), our prepared mesh and stable poses, and Dex-Net's own
alignment and collision verdicts (``peer_aligned``, ``peer_free``). This puts those grasps through
:class:`GraspCollisionChecker` at the default settings, with the gripper's pieces and, given ``--gripper-mesh``
(a Dex-Net gripper folder), with that folder's ``gripper.obj``, and counts the aligned pairs whose verdicts
differ, each way. Usage: ``python bench/peer/cross_collision.py RUN_DIR [--gripper-mesh FOLDER]``.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys

import numpy as np
import trimesh

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

from factory.core.spec import parse_spec  # noqa: E402 - after the path: run from a source tree
from workers.grasps.collision import GraspCollisionChecker  # noqa: E402


def _tf(path: str) -> np.ndarray:
    """An autolab_core ``.tf`` file (from-frame, to-frame, translation, three rotation rows) as a 4 × 4 matrix."""
    rows = [[float(v) for v in line.split()] for line in open(path).read().splitlines()[2:6]]
    out = np.eye(4)
    out[:3, 3], out[:3, :3] = rows[0], rows[1:]
    return out


def gripper_in_grasp_frame(folder: str) -> trimesh.Trimesh:
    """A Dex-Net gripper folder's ``gripper.obj`` in the grasp frame: T_grasp_gripper · T_mesh_gripper⁻¹."""
    mesh = trimesh.load(os.path.join(folder, "gripper.obj"), force="mesh", process=False)
    grasp_gripper = _tf(os.path.join(folder, "T_grasp_gripper.tf"))
    mesh_gripper = _tf(os.path.join(folder, "T_mesh_gripper.tf"))
    mesh.apply_transform(grasp_gripper @ np.linalg.inv(mesh_gripper))
    return mesh


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run")
    parser.add_argument("--gripper-mesh", default=None, help="a Dex-Net gripper folder (gripper.obj and its .tf files)")
    args = parser.parse_args()
    spec = parse_spec({"name": "cross", "seed": 0})
    models: dict[str, trimesh.Trimesh | None] = {"the spec's pieces": None}
    if args.gripper_mesh:
        models["gripper.obj"] = gripper_in_grasp_frame(args.gripper_mesh)
    for name, gripper_mesh in models.items():
        pairs = only_peer = only_ours = 0
        for path in sorted(glob.glob(os.path.join(args.run, "*.npz"))):
            z = np.load(path, allow_pickle=False)
            mesh = trimesh.Trimesh(z["vertices"], z["faces"], process=False)
            checker = GraspCollisionChecker(mesh, spec.gripper, spec.collision, gripper_mesh)
            free = np.array([checker.check(T, z["centers"], z["axes"]).collision_free for T in z["transforms"]])
            aligned, peer_free = z["peer_aligned"], z["peer_free"]
            pairs += int(aligned.sum())
            only_peer += int((peer_free & ~free & aligned).sum())
            only_ours += int((free & ~peer_free & aligned).sum())
        print(f"{name}: {pairs} aligned pairs; free by Dex-Net only {only_peer}, free by ours only {only_ours}")


if __name__ == "__main__":
    main()
