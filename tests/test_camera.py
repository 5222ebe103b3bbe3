"""Camera sampling and projection against hand-computed geometry."""

from __future__ import annotations

import numpy as np
import pytest

from factory.core.spec import CameraSpec
from workers.images.camera import Camera, look_at_poses, project, sample_cameras, shifted_intrinsics


def test_straight_down_camera_axes_and_position() -> None:
    T = look_at_poses(np.array([0.7]), np.array([0.0]), np.array([0.0]), np.array([0.0]), np.zeros((1, 2)))[0]
    np.testing.assert_allclose(T[:3, 3], [0, 0, 0.7], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-12)  # optical axis down
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-12)  # image x = azimuth tangent at φ = 0
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_tilted_camera_looks_at_the_shifted_point() -> None:
    r, phi, theta = 0.7, 1.1, 0.15
    off = np.array([[0.05, -0.03]])
    T = look_at_poses(np.array([r]), np.array([phi]), np.array([theta]), np.array([0.01]), off)[0]
    expected = r * np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    np.testing.assert_allclose(T[:3, 3], expected + [0.05, -0.03, 0], atol=1e-12)
    target = np.array([0.05, -0.03, 0.0])
    np.testing.assert_allclose(T[:3, 2], (target - T[:3, 3]) / r, atol=1e-12)
    # the polar angle is the optical axis's angle from the table normal
    assert np.arccos(-T[2, 2]) == pytest.approx(theta)


def test_known_point_projects_to_the_expected_pixel() -> None:
    T = look_at_poses(np.array([0.6]), np.array([0.0]), np.array([0.0]), np.array([0.0]), np.zeros((1, 2)))[0]
    K = np.array([[525.0, 0, 299.5], [0, 525.0, 299.5], [0, 0, 1]])
    # camera x = table +y, camera y = table +x (z down): a point 3 cm along table +y, 1 cm up
    p_table = np.array([0.0, 0.03, 0.01, 1.0])
    p_cam = (np.linalg.inv(T) @ p_table)[:3]
    np.testing.assert_allclose(p_cam, [0.03, 0.0, 0.59], atol=1e-12)
    u, v = project(K, p_cam[None])[0]
    assert (u, v) == (pytest.approx(299.5 + 525 * 0.03 / 0.59), pytest.approx(299.5))


def test_shifted_intrinsics_put_the_object_origin_at_the_centre() -> None:
    rng = np.random.default_rng(0)
    cams = sample_cameras(CameraSpec(), 50, rng)
    for i in range(len(cams)):
        c = cams[i]
        origin = (np.linalg.inv(c.T_table_camera) @ [0, 0, 0, 1])[:3]
        np.testing.assert_allclose(project(c.K, origin[None])[0], [299.5, 299.5], atol=1e-9)
    K = shifted_intrinsics(520.0, 299.5, 299.5, cams.T_table_camera[0])
    assert K[0, 0] == K[1, 1] == 520.0


def test_samples_within_ranges_and_reproducible() -> None:
    spec = CameraSpec()
    a = sample_cameras(spec, 500, np.random.default_rng(3))
    b = sample_cameras(spec, 500, np.random.default_rng(3))
    assert a.T_table_camera.tobytes() == b.T_table_camera.tobytes() and a.K.tobytes() == b.K.tobytes()
    for values, (lo, hi) in [
        (a.radius_m, spec.radius_m),
        (a.polar_rad, spec.polar_rad),
        (a.azimuth_rad, spec.azimuth_rad),
        (a.roll_rad, spec.roll_rad),
        (a.focal_px, spec.focal_px),
        (a.offset_m.ravel(), spec.object_offset_m),
    ]:
        assert values.min() >= lo and values.max() <= hi
    distance = np.linalg.norm(a.T_table_camera[:, :3, 3] - np.c_[a.offset_m, np.zeros(500)], axis=1)
    np.testing.assert_allclose(distance, a.radius_m)
    assert isinstance(a[0], Camera)
