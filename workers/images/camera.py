"""Virtual cameras around an object resting on the table (Dex-Net's UniformPlanarWorksurfaceImageRandomVariable).

Frames. The table frame has +z along the table normal and the object's stable-pose origin at (0, 0, 0).
Cameras follow the OpenCV convention: x to the right of the image, y down, z along the optical axis, so a
point (X, Y, Z) in the camera frame projects to u = fx X / Z + cx (column), v = fy Y / Z + cy (row).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from factory.core.spec import CameraSpec


@dataclass(frozen=True)
class Cameras:
    """k sampled cameras.

    T_table_camera : (k, 4, 4) float64, camera pose in the table frame (OpenCV axes), metres.
    K : (k, 3, 3) float64, intrinsics with the principal point shifted so the object origin projects
        to (cx, cy) of the spec.
    radius_m, azimuth_rad, polar_rad, roll_rad, focal_px : (k,) float64, the draws.
    offset_m : (k, 2) float64, planar object offset (applied by moving the camera).
    width_px, height_px : image size.
    """

    T_table_camera: np.ndarray
    K: np.ndarray
    radius_m: np.ndarray
    azimuth_rad: np.ndarray
    polar_rad: np.ndarray
    roll_rad: np.ndarray
    focal_px: np.ndarray
    offset_m: np.ndarray
    width_px: int
    height_px: int

    def __len__(self) -> int:
        return len(self.focal_px)

    def __getitem__(self, i: int) -> Camera:
        return Camera(self.T_table_camera[i], self.K[i], self.width_px, self.height_px)


@dataclass(frozen=True)
class Camera:
    """One camera: pose (4, 4) in the table frame (OpenCV axes), intrinsics (3, 3), image size in pixels."""

    T_table_camera: np.ndarray
    K: np.ndarray
    width_px: int
    height_px: int


def look_at_poses(
    radius: np.ndarray, azimuth: np.ndarray, polar: np.ndarray, roll: np.ndarray, offset: np.ndarray
) -> np.ndarray:
    """Camera poses on a viewsphere around the table origin, shifted in the table plane.

    The camera sits at r (sin θ cos φ, sin θ sin φ, cos θ) + (ox, oy, 0) and looks along −(sin θ cos φ,
    sin θ sin φ, cos θ), so the shift moves the look-at point with it, as in Dex-Net. The image x axis is
    the azimuth tangent (−sin φ, cos φ, 0) rolled by ``roll`` about the optical axis: the object's in-plane
    rotation in the image comes from the azimuth alone.

    Parameters: (k,) arrays in metres and radians, offset (k, 2) metres. Returns (k, 4, 4) float64.
    """
    k = len(radius)
    st, ct = np.sin(polar), np.cos(polar)
    sp, cp = np.sin(azimuth), np.cos(azimuth)
    out = np.stack([st * cp, st * sp, ct], axis=1)  # from the look-at point to the camera
    z = -out
    x0 = np.stack([-sp, cp, np.zeros(k)], axis=1)
    y0 = np.cross(z, x0)
    cr, sr = np.cos(roll)[:, None], np.sin(roll)[:, None]
    x = cr * x0 + sr * y0
    y = np.cross(z, x)
    T = np.tile(np.eye(4), (k, 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = x, y, z
    T[:, :3, 3] = radius[:, None] * out
    T[:, :2, 3] += offset
    return T


def project(K: np.ndarray, points_camera: np.ndarray) -> np.ndarray:
    """Pinhole projection of (n, 3) camera-frame points (metres) with (3, 3) intrinsics: (n, 2) (u, v) pixels."""
    p = points_camera @ K.T
    return p[:, :2] / p[:, 2:3]


def shifted_intrinsics(focal: float, cx: float, cy: float, T_table_camera: np.ndarray) -> np.ndarray:
    """Dex-Net's shifted intrinsics: cx' = 2cx − u_obj, cy' = 2cy − v_obj, where (u_obj, v_obj) is the
    table origin projected with the unshifted intrinsics, so that the origin lands on (cx, cy). (3, 3)."""
    K = np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]])
    origin_cam = np.linalg.inv(T_table_camera)[:3, 3]
    u, v = project(K, origin_cam[None])[0]
    K[0, 2], K[1, 2] = 2 * cx - u, 2 * cy - v
    return K


def sample_cameras(spec: CameraSpec, count: int, rng: np.random.Generator) -> Cameras:
    """Draw ``count`` cameras from ``spec``: radius, azimuth, polar tilt, roll, planar offset and focal length,
    each uniform on its range, in that order (one vector per quantity)."""
    radius = rng.uniform(*spec.radius_m, size=count)
    azimuth = rng.uniform(*spec.azimuth_rad, size=count)
    polar = rng.uniform(*spec.polar_rad, size=count)
    roll = rng.uniform(*spec.roll_rad, size=count)
    offset = rng.uniform(*spec.object_offset_m, size=(count, 2))
    focal = rng.uniform(*spec.focal_px, size=count)
    T = look_at_poses(radius, azimuth, polar, roll, offset)
    K = np.stack([shifted_intrinsics(f, spec.cx_px, spec.cy_px, t) for f, t in zip(focal, T, strict=True)])
    return Cameras(T, K, radius, azimuth, polar, roll, focal, offset, spec.width_px, spec.height_px)
