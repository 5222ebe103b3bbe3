"""Image grasps to 3-D grasps: the inverse of :func:`workers.images.projection.project_grasps`.

Generation projects a 3-D grasp to the image as (centre pixel, angle of the jaw axis's camera-xy components, camera
z of the grasp centre). Going back, the centre is the centre pixel's ray at that depth, and the jaw axis is a
direction whose camera-xy components point along the angle. That leaves one degree of freedom, the axis's camera-z
component, which the image does not show:

- with no table known (``factory plan``), the axis is taken perpendicular to the optical axis and the gripper
  approaches along it (camera +z): Dex-Net 2.0's planar grasp;
- with the table normal known (the benchmark, whose cameras are placed relative to the table), the axis is taken in
  the table plane, as every grasp the factory labels is aligned (its approach within a few degrees of the table
  normal, :mod:`workers.grasps.collision`), and the gripper approaches down the table normal.

Grasp frames are Dex-Net's (:mod:`workers.grasps.gripper`): columns x = approach, y = jaw axis, z = x × y.
"""

from __future__ import annotations

import numpy as np


def table_normal_in_camera(T_table_camera: np.ndarray) -> np.ndarray:
    """(3,) unit table normal (+z of the table frame) in the camera frame of a (4, 4) camera pose."""
    return np.asarray(T_table_camera, dtype=np.float64)[2, :3].copy()


def camera_grasp_poses(
    center_rc: np.ndarray,
    angle: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    table_normal: np.ndarray | None = None,
) -> np.ndarray:
    """3-D grasp poses in the camera frame of n image grasps (module docstring).

    Parameters
    ----------
    center_rc : (n, 2) float or int, grasp centres (row v, column u), pixels.
    angle : (n,) float, jaw-axis angles, radians (from +u towards +v).
    depth : (n,) float, camera z of the grasp centres, metres.
    K : (3, 3) float, intrinsics.
    table_normal : (3,) float, optional, the table's unit normal in the camera frame (pointing up, away from the
        table); when given the jaw axis is put in the table plane.

    Returns
    -------
    T_camera_grasp : (n, 4, 4) float64, metres.
    """
    center_rc = np.asarray(center_rc, dtype=np.float64).reshape(-1, 2)
    angle = np.asarray(angle, dtype=np.float64).reshape(-1)
    z = np.asarray(depth, dtype=np.float64).reshape(-1)
    n = len(z)
    K = np.asarray(K, dtype=np.float64)
    centers = np.stack(
        [(center_rc[:, 1] - K[0, 2]) * z / K[0, 0], (center_rc[:, 0] - K[1, 2]) * z / K[1, 1], z], axis=1
    )
    in_image = np.stack([np.cos(angle), np.sin(angle), np.zeros(n)], axis=1)
    optical = np.array([0.0, 0.0, 1.0])
    if table_normal is None:
        jaw = in_image
        approach = np.tile(optical, (n, 1))
    else:
        normal = np.asarray(table_normal, dtype=np.float64)
        normal = normal / np.linalg.norm(normal)
        if abs(normal[2]) < 1e-9:
            raise ValueError("the table normal is perpendicular to the optical axis: image grasps have no table axis")
        # In span{in-image direction d, optical axis} and perpendicular to the normal: n_z d − (n·d) e_z, whose
        # camera-xy part is n_z d; the sign of n_z keeps it pointing along the angle, not against it.
        jaw = np.sign(normal[2]) * (normal[2] * in_image - (in_image @ normal)[:, None] * optical)
        jaw /= np.linalg.norm(jaw, axis=1, keepdims=True)
        approach = np.tile(-normal, (n, 1))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 0] = approach
    T[:, :3, 1] = jaw
    T[:, :3, 2] = np.cross(approach, jaw)
    T[:, :3, 3] = centers
    return T
