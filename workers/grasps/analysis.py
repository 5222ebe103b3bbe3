"""The once-per-object grasp stage: stable poses, antipodal grasps, robust quality, per-pose collision.

As in Dex-Net 2.0, grasp metrics are computed once per grasp in the object frame and do not depend on the
stable pose; alignment with the table and collision are computed per stable pose (dexnet2-facts.md §1.3,
§3.1). A grasp's label in a pose is S = collision_free ∧ robust ε > δ.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import trimesh

from factory.core.spec import JobSpec
from workers.grasps.closing import jaw_closer
from workers.grasps.collision import GraspCollisionChecker, PoseCollision
from workers.grasps.dexnet_sampler import DexnetSampling, sample_dexnet_grasps
from workers.grasps.quality import WrenchModel, epsilon_batch, force_closure, robust_ferrari_canny
from workers.grasps.sampling import Grasps, sample_antipodal_grasps
from workers.grasps.sdf import distance_grid
from workers.objects.stable_poses import StablePoses, compute_stable_poses


@dataclass(frozen=True)
class ObjectGrasps:
    """Everything the grasp stage knows about one object.

    grasps : the n sampled grasps (object frame).
    robust_ferrari_canny : (n,) float64, robust ε (torque scaling ``quality.torque_scaling``).
    ferrari_canny : (n,) float64, deterministic ε (torque scaling ``quality.ferrari_canny_torque_scaling``).
    force_closure : (n,) bool, two-point test at the quality friction µ.
    poses : the kept stable poses.
    per_pose : one :class:`PoseCollision` per pose, same order as ``poses``.
    timings_s : seconds spent in each step.
    """

    grasps: Grasps
    robust_ferrari_canny: np.ndarray
    ferrari_canny: np.ndarray
    force_closure: np.ndarray
    poses: StablePoses
    per_pose: tuple[PoseCollision, ...]
    timings_s: dict[str, float] = field(default_factory=dict)

    def labels(self, pose_index: int, threshold: float) -> np.ndarray:
        """(n,) bool: S = collision-free in that pose and robust ε > ``threshold``."""
        return self.per_pose[pose_index].collision_free & (self.robust_ferrari_canny > threshold)


def analyse_object(
    mesh: trimesh.Trimesh,
    spec: JobSpec,
    rng: np.random.Generator,
    poses: StablePoses | None = None,
    gripper_mesh: trimesh.Trimesh | None = None,
) -> ObjectGrasps:
    """Run the grasp stage on one prepared object (watertight, metres, centre of mass at the origin).

    ``rng`` is the object's own generator; the sampler and the robust metric draw from it in a fixed order,
    so the result depends only on the mesh, the spec and the seed. ``poses`` may be passed when the
    stable poses were already computed (by the catalog). ``gripper_mesh`` is the gripper's collision mesh in
    the grasp frame, metres, when the spec names one (``gripper.collision_mesh``); else the spec's boxes and hulls.
    """
    timings: dict[str, float] = {}
    start = time.perf_counter()
    if poses is None:
        poses = compute_stable_poses(mesh, spec.stable_poses)
    timings["stable_poses"] = time.perf_counter() - start

    start = time.perf_counter()
    target = spec.grasps.target_num_grasps
    if spec.grasps.per == "stable_pose":
        target *= max(len(poses), 1)
    g = spec.grasps
    grid = distance_grid(mesh) if "sdf" in (g.contact_model, "sdf" if g.sampler == "dexnet" else "") else None
    close = jaw_closer(mesh, g.contact_model, grid)
    if g.sampler == "dexnet":
        assert grid is not None  # noqa: S101 - built above for this sampler
        settings = DexnetSampling(
            friction=g.friction_coef,
            max_calls=g.max_sampling_iters,
            dist_thresh_m=g.grasp_dist_thresh_m,
            dist_alpha=g.grasp_dist_alpha,
            min_width_m=spec.gripper.min_width_m,
        )
        grasps = sample_dexnet_grasps(grid, target, spec.gripper.max_width_m, settings, rng)
    else:
        grasps = sample_antipodal_grasps(mesh, target, g, spec.gripper, rng, close)
    timings["sample_grasps"] = time.perf_counter() - start

    start = time.perf_counter()
    q = spec.quality
    width = spec.gripper.max_width_m
    robust = robust_ferrari_canny(mesh, grasps.centers, grasps.axes, width, q, spec.gripper.finger_radius_m, rng, close)
    n = len(grasps)
    jaw_dirs = np.stack([grasps.axes, -grasps.axes], axis=1)
    friction = np.full(n, q.friction_coef)
    deterministic = epsilon_batch(
        grasps.contacts,
        grasps.normals,
        jaw_dirs,
        np.zeros((n, 3)),
        friction,
        WrenchModel(q.num_cone_faces, q.soft_fingers, spec.gripper.finger_radius_m, q.ferrari_canny_torque_scaling),
    )
    closure = force_closure(grasps.contacts, grasps.normals, q.friction_coef)
    timings["quality"] = time.perf_counter() - start

    start = time.perf_counter()
    checker = GraspCollisionChecker(mesh, spec.gripper, spec.collision, gripper_mesh)
    per_pose = tuple(checker.check(T, grasps.centers, grasps.axes) for T in poses.transforms)
    timings["collision"] = time.perf_counter() - start

    return ObjectGrasps(
        grasps=grasps,
        robust_ferrari_canny=robust,
        ferrari_canny=deterministic,
        force_closure=closure,
        poses=poses,
        per_pose=per_pose,
        timings_s=timings,
    )
