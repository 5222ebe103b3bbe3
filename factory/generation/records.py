"""Object records: the once-per-object grasp stage kept in the output, so a resume never redoes it.

``objects/<object_id>.npz`` holds the prepared mesh, its stable poses and the grasp analysis as plain
arrays (read back with ``allow_pickle=False``); ``objects/<object_id>.json`` is its manifest, written last,
with the npz's sha256. A record without a manifest whose checksum matches does not exist.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
import trimesh

from factory.core.hashing import sha256_hex
from workers.grasps.analysis import ObjectGrasps
from workers.grasps.collision import PoseCollision
from workers.grasps.sampling import Grasps
from workers.objects.stable_poses import StablePoses


def encode_record(mesh: trimesh.Trimesh, analysis: ObjectGrasps) -> bytes:
    """The npz bytes of an object record (deterministic: no timestamps, fixed key order)."""
    g, p = analysis.grasps, analysis.per_pose
    n = len(g)

    def stack(name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        if not p:
            return np.zeros((0, *shape), dtype=dtype)
        return np.stack([getattr(c, name) for c in p]).astype(dtype)

    arrays: dict[str, Any] = {  # Any: numpy's stubs would bind a key to savez's keyword arguments
        "vertices": np.asarray(mesh.vertices, dtype=np.float64),
        "faces": np.asarray(mesh.faces, dtype=np.int64),
        "pose_transforms": analysis.poses.transforms,
        "pose_probabilities": analysis.poses.probabilities,
        "centers": g.centers,
        "axes": g.axes,
        "contacts": g.contacts,
        "normals": g.normals,
        "sampling_friction": g.sampling_friction,
        "robust_ferrari_canny": analysis.robust_ferrari_canny,
        "ferrari_canny": analysis.ferrari_canny,
        "force_closure": analysis.force_closure,
        "aligned": stack("aligned", (n,), bool),
        "collision_free": stack("collision_free", (n,), bool),
        "approach_angles": stack("approach_angles", (n,), np.float64),
        "psi": stack("psi", (n,), np.float64),
        "T_table_grasp": stack("T_table_grasp", (n, 4, 4), np.float64),
    }
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def decode_record(data: bytes) -> tuple[trimesh.Trimesh, ObjectGrasps]:
    """Inverse of :func:`encode_record`."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    mesh = trimesh.Trimesh(a["vertices"], a["faces"], process=False)
    per_pose = tuple(
        PoseCollision(
            aligned=a["aligned"][k],
            collision_free=a["collision_free"][k],
            approach_angles=a["approach_angles"][k],
            psi=a["psi"][k],
            T_table_grasp=a["T_table_grasp"][k],
        )
        for k in range(len(a["pose_probabilities"]))
    )
    analysis = ObjectGrasps(
        grasps=Grasps(a["centers"], a["axes"], a["contacts"], a["normals"], a["sampling_friction"]),
        robust_ferrari_canny=a["robust_ferrari_canny"],
        ferrari_canny=a["ferrari_canny"],
        force_closure=a["force_closure"],
        poses=StablePoses(a["pose_transforms"], a["pose_probabilities"]),
        per_pose=per_pose,
    )
    return mesh, analysis


def record_checksum(data: bytes) -> str:
    """sha256 of a record's bytes, as stored in its manifest."""
    return sha256_hex(data)


def summary(analysis: ObjectGrasps, threshold: float) -> dict[str, Any]:
    """Label counts of an object record for its manifest and the ledger."""
    per_pose = [
        {
            "probability": float(analysis.poses.probabilities[k]),
            "aligned": int(c.aligned.sum()),
            "collision_free": int(c.collision_free.sum()),
            "positive": int(analysis.labels(k, threshold).sum()),
        }
        for k, c in enumerate(analysis.per_pose)
    ]
    return {
        "grasps": len(analysis.grasps),
        "robust_above_threshold": int((analysis.robust_ferrari_canny > threshold).sum()),
        "stable_poses": per_pose,
    }
