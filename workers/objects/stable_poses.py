"""Stable resting poses of an object on a table, with quasi-static probabilities."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from factory.core.spec import StablePosesSpec


@dataclass(frozen=True)
class StablePoses:
    """The kept poses of one object, most probable first.

    transforms : (k, 4, 4) float64
        Object frame → table frame. The object rests on the plane z = 0 with +z the table normal.
    probabilities : (k,) float64
        Quasi-static probability of each pose, merged poses summed (not renormalised after pruning).
    """

    transforms: np.ndarray
    probabilities: np.ndarray

    def __len__(self) -> int:
        return len(self.probabilities)


def _signatures(mesh: trimesh.Trimesh, transforms: np.ndarray, com: np.ndarray) -> np.ndarray:
    """Per-pose shape signature that is invariant to rotations about the table normal.

    Returns (n, 6) float64: centre-of-mass height, top height (both over the object's scale), and the
    z-rotation invariants of the inertia tensor in the table frame (Izz, both eigenvalues of the xy
    block, the norm of the xz/yz coupling), over its trace.
    """
    rotations = transforms[:, :3, :3]
    scale = float(mesh.scale)
    inertia = mesh.moment_inertia
    tilted = rotations @ inertia @ rotations.transpose(0, 2, 1)  # (n,3,3) inertia in the table frame
    trace = np.trace(inertia)
    xy_eig = np.linalg.eigvalsh(tilted[:, :2, :2])  # (n,2), ascending
    com_height = (rotations @ com)[:, 2] + transforms[:, 2, 3]
    hull = mesh.convex_hull.vertices
    top = (hull @ rotations.transpose(0, 2, 1))[:, :, 2].max(axis=1) + transforms[:, 2, 3]
    return np.column_stack(
        [
            com_height / scale,
            top / scale,
            tilted[:, 2, 2] / trace,
            xy_eig / trace,
            np.linalg.norm(tilted[:, :2, 2], axis=1) / trace,
        ]
    )


def compute_stable_poses(
    mesh: trimesh.Trimesh, spec: StablePosesSpec, center_of_mass: np.ndarray | None = None
) -> StablePoses:
    """The stable poses of ``mesh`` (watertight, metres) kept by ``spec``.

    ``center_of_mass`` (3,) defaults to the bounding-box centre, where Dex-Net puts every object's mass
    (RSS: "mass of 1.0 kg centered in the object bounding box"); prepared meshes have it at the origin.

    Quasi-static probabilities come from trimesh (Goldberg et al. 1999 on the convex hull), called with
    ``sigma=0`` so no unseeded global random draw happens. Poses whose resting shapes match up to a
    rotation about the table normal (every face of a sphere, the sides of a cylinder, opposite faces of a
    box) are merged into the most probable of them, probabilities summed; then poses with probability
    ≤ ``spec.min_probability`` are dropped and at most ``spec.max_per_object`` kept.
    """
    com = mesh.bounds.mean(axis=0) if center_of_mass is None else np.asarray(center_of_mass, dtype=np.float64)
    transforms, probs = trimesh.poses.compute_stable_poses(mesh, center_mass=com, sigma=0.0)
    transforms = np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4)
    probs = np.asarray(probs, dtype=np.float64).reshape(-1)
    # Stable sort by descending probability so ties keep trimesh's deterministic order.
    order = np.argsort(-probs, kind="stable")
    transforms, probs = transforms[order], probs[order]

    signatures = _signatures(mesh, transforms, com)
    kept: list[int] = []
    merged_probs: list[float] = []
    for i, sig in enumerate(signatures):
        for slot, j in enumerate(kept):
            if np.all(np.abs(sig - signatures[j]) <= spec.merge_tolerance * np.maximum(np.abs(signatures[j]), 1e-3)):
                merged_probs[slot] += probs[i]
                break
        else:
            kept.append(i)
            merged_probs.append(float(probs[i]))

    merged = np.asarray(merged_probs)
    reorder = np.argsort(-merged, kind="stable")
    idx = np.asarray(kept, dtype=np.int64)[reorder]  # int even when empty: no pose survives
    merged = merged[reorder]
    keep = merged > spec.min_probability
    idx, merged = idx[keep][: spec.max_per_object], merged[keep][: spec.max_per_object]
    return StablePoses(transforms=transforms[idx], probabilities=merged)
