"""The factory's own label for a planned grasp: collision-free in the stable pose and robust ε above the threshold.

This is the label every datapoint of a job gets (:meth:`workers.grasps.analysis.ObjectGrasps.labels`), computed by
the same code for any 3-D grasp: :class:`workers.grasps.collision.GraspCollisionChecker` aligns the approach with
the table and checks the approach path with the job's gripper model, and
:func:`workers.grasps.quality.robust_ferrari_canny` closes the jaws on the object with the job's contact model
(``grasps.contact_model``) under the job's perturbations. As in the datasets, robust ε is stored as
collision_free × ε, so a grasp in collision has ε 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from factory.core.spec import JobSpec
from workers.grasps.closing import jaw_closer
from workers.grasps.collision import GraspCollisionChecker
from workers.grasps.quality import robust_ferrari_canny


@dataclass(frozen=True)
class GraspLabels:
    """Labels of n grasps in one stable pose.

    collision_free : (n,) bool, aligned with the table and some approach offset has a clear path.
    robust_ferrari_canny : (n,) float64, collision_free × robust ε.
    success : (n,) bool, collision_free and robust ε > ``quality.label_threshold``.
    """

    collision_free: np.ndarray
    robust_ferrari_canny: np.ndarray
    success: np.ndarray


def label_grasps(
    mesh: trimesh.Trimesh,
    T_table_obj: np.ndarray,
    T_table_grasp: np.ndarray,
    checker: GraspCollisionChecker,
    spec: JobSpec,
    rng: np.random.Generator,
) -> GraspLabels:
    """Label n 3-D grasps on ``mesh`` resting in the stable pose ``T_table_obj``.

    Parameters
    ----------
    mesh : the prepared object, object frame, metres (watertight).
    T_table_obj : (4, 4) float, the stable pose.
    T_table_grasp : (n, 4, 4) float, grasp poses in the table frame (y = jaw axis, translation = centre), metres.
    checker : the job's collision checker built on ``mesh``.
    spec : the job (gripper, quality).
    rng : draws the robust metric's perturbations, for the collision-free grasps only, in their order.
    """
    T_obj_grasp = np.linalg.inv(np.asarray(T_table_obj, dtype=np.float64))[None] @ np.asarray(T_table_grasp)
    if not len(T_obj_grasp):
        return GraspLabels(np.zeros(0, dtype=bool), np.zeros(0), np.zeros(0, dtype=bool))
    centers, axes = T_obj_grasp[:, :3, 3], T_obj_grasp[:, :3, 1]
    free = checker.check(T_table_obj, centers, axes).collision_free.copy()
    robust = np.zeros(len(centers))
    if free.any():
        g, q = spec.gripper, spec.quality
        close = jaw_closer(mesh, spec.grasps.contact_model)
        robust[free] = robust_ferrari_canny(
            mesh, centers[free], axes[free], g.max_width_m, q, g.finger_radius_m, rng, close
        )
    return GraspLabels(free, robust, free & (robust > spec.quality.label_threshold))
