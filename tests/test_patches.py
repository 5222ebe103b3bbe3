"""Grasp projection and grasp images against hand-derived values."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from workers.images.camera import Camera, look_at_poses
from workers.images.patches import bilinear_weights, crop_margin, crop_window, grasp_images, nearest_indices
from workers.images.projection import project_grasps

K = np.array([[525.0, 0, 299.5], [0, 525.0, 299.5], [0, 0, 1]])


def _down(height: float = 0.6) -> Camera:
    T = look_at_poses(np.array([height]), np.array([0.0]), np.array([0.0]), np.array([0.0]), np.zeros((1, 2)))
    return Camera(T[0], K, 600, 600)


def _grasp_pose(center, jaw) -> np.ndarray:
    """(1, 4, 4) grasp pose with the approach straight down and the given horizontal jaw axis."""
    y = np.asarray(jaw, float) / np.linalg.norm(jaw)
    x = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, np.cross(x, y), center
    return T[None]


def test_projection_hand_pose_of_a_known_grasp() -> None:
    cam = _down(0.6)
    # Straight down at azimuth 0, camera x = table +y and camera y = table +x.
    seen = project_grasps(_grasp_pose([0.01, 0.02, 0.015], [0.0, 1.0, 0.0]), cam, 0.05)
    z = 0.6 - 0.015
    u, v = 299.5 + 525 * 0.02 / z, 299.5 + 525 * 0.01 / z
    assert seen.in_image.all()
    assert tuple(seen.center_rc[0]) == (round(v), round(u))
    assert seen.depth[0] == pytest.approx(z)
    assert seen.angle[0] == pytest.approx(0.0)  # jaw along table +y = image +u
    assert seen.width_px[0] == pytest.approx(525 * 0.05 / z)
    hp = seen.hand_poses(cam.K)[0]
    np.testing.assert_allclose(
        hp, [round(v), round(u), z, 0.0, round(v) - 299.5, round(u) - 299.5, 525 * 0.05 / z], rtol=1e-6
    )
    # jaw along table +x is image +v: a quarter turn
    assert project_grasps(_grasp_pose([0, 0, 0.01], [1.0, 0, 0]), cam, 0.05).angle[0] == pytest.approx(np.pi / 2)
    assert project_grasps(_grasp_pose([0, 0, 0.01], [-1.0, 0, 0]), cam, 0.05).angle[0] == pytest.approx(1.5 * np.pi)


def test_grasp_behind_or_outside_the_view_is_flagged() -> None:
    seen = project_grasps(_grasp_pose([3.0, 0, 0], [0, 1.0, 0]), _down(0.6), 0.05)
    assert not seen.in_image[0]


def test_bilinear_weights_match_pil() -> None:
    rng = np.random.default_rng(0)
    crop = rng.random((96, 96)).astype(np.float32)
    W = bilinear_weights(96, 32)
    ours = W @ crop @ W.T
    pil = np.asarray(Image.fromarray(crop, mode="F").resize((32, 32), Image.Resampling.BILINEAR))
    np.testing.assert_allclose(ours, pil, atol=1e-5)
    mask = (rng.random((96, 96)) > 0.5).astype(np.uint8) * 255
    pick = nearest_indices(96, 32)
    pil_mask = np.asarray(Image.fromarray(mask).resize((32, 32), Image.Resampling.NEAREST))
    np.testing.assert_array_equal(mask[pick][:, pick], pil_mask)


def test_angle_zero_at_the_image_centre_is_a_plain_crop_and_resize() -> None:
    rng = np.random.default_rng(1)
    depth = rng.random((600, 600)).astype(np.float32)
    mask = depth > 0.5
    d, m = grasp_images(depth, mask, np.array([[300, 300]]), np.array([0.0]))
    W = bilinear_weights(96, 32)
    np.testing.assert_allclose(d[0, :, :, 0], W @ depth[252:348, 252:348] @ W.T, atol=1e-6)
    pick = nearest_indices(96, 32)
    np.testing.assert_array_equal(m[0, :, :, 0], mask[252:348, 252:348][pick][:, pick] * 255)


def test_grasp_centre_moves_to_the_patch_centre_and_axis_to_the_middle_row() -> None:
    """A bright bar along the jaw axis through the grasp centre ends up along the patch's middle row."""
    for angle in np.linspace(0, 2 * np.pi, 13)[:-1]:
        depth = np.full((600, 600), 0.7, dtype=np.float32)
        centre = np.array([280, 331])
        t = np.linspace(-40, 40, 800)
        rows = np.round(centre[0] + t * np.sin(angle)).astype(int)
        cols = np.round(centre[1] + t * np.cos(angle)).astype(int)
        depth[rows, cols] = 0.5
        d, _ = grasp_images(depth, depth < 0.6, centre[None], np.array([angle]))
        patch = d[0, :, :, 0]
        profile = patch.mean(axis=1)
        row = int(np.argmin(profile))
        assert abs(row - 16) <= 1, angle  # the bar is on the middle row
        assert patch[row, 4:28].max() < 0.68  # all along it
        np.testing.assert_allclose(patch[:10], 0.7, atol=1e-6)  # and nowhere else
        np.testing.assert_allclose(patch[23:], 0.7, atol=1e-6)


def test_rotating_the_image_by_a_quarter_turn_with_the_grasp_gives_the_same_patch() -> None:
    rng = np.random.default_rng(2)
    depth = rng.random((600, 600)).astype(np.float32)
    mask = depth > 0.3
    # np.rot90 turns the image counter-clockwise as displayed: pixel (r, c) goes to (599 − c, r); a
    # direction at angle a (from +col towards +row) goes to a − π/2.
    centre = np.array([[250, 340]])
    angle = np.array([0.7])
    d0, m0 = grasp_images(depth, mask, centre, angle)
    turned_centre = np.array([[599 - 340, 250]])
    d1, m1 = grasp_images(np.rot90(depth).copy(), np.rot90(mask).copy(), turned_centre, angle - np.pi / 2)
    # Identical but for nearest-neighbour ties (source coordinates exactly half-way between pixels round
    # the same way in both frames only when they are not mirrored).
    assert (np.abs(d0 - d1) < 1e-6).mean() > 0.95
    assert np.abs(d0 - d1).mean() < 0.002
    assert (m0 == m1).mean() > 0.99


def test_outside_the_image_reads_zero_and_centres_must_be_inside() -> None:
    depth = np.ones((600, 600), dtype=np.float32)
    d, _ = grasp_images(depth, depth > 0, np.array([[0, 0]]), np.array([0.0]))
    assert d[0, 0, 0, 0] == 0.0 and d[0, -1, -1, 0] == 1.0
    with pytest.raises(ValueError, match="inside the image"):
        grasp_images(depth, depth > 0, np.array([[600, 10]]), np.array([0.0]))


def test_empty_batch() -> None:
    d, m = grasp_images(np.ones((600, 600), np.float32), np.ones((600, 600), bool), np.zeros((0, 2), int), np.zeros(0))
    assert d.shape == (0, 32, 32, 1) and m.shape == (0, 32, 32, 1)


def test_a_block_of_the_image_cuts_what_the_whole_image_cuts() -> None:
    """grasp_images on crop_window's block, with its origin, equals grasp_images on the whole image, byte for
    byte, for centres in the middle and at every edge (where crops reach outside the image: zeros)."""
    rng = np.random.default_rng(5)
    depth = rng.random((600, 600)).astype(np.float32)
    mask = depth > 0.5
    for centers in (
        np.array([[300, 310], [280, 350], [330, 290]]),
        np.array([[0, 0], [5, 590]]),
        np.array([[599, 599], [590, 3]]),
    ):
        angles = rng.uniform(0, 2 * np.pi, len(centers))
        whole_d, whole_m = grasp_images(depth, mask, centers, angles)
        rows, cols = crop_window(centers, 96, 600, 600)
        assert rows.start == max(centers[:, 0].min() - crop_margin(96), 0)
        assert cols.stop == min(centers[:, 1].max() + crop_margin(96) + 1, 600)
        block_d, block_m = grasp_images(
            depth[rows, cols], mask[rows, cols], centers, angles, 96, 32, (rows.start, cols.start)
        )
        assert block_d.tobytes() == whole_d.tobytes() and block_m.tobytes() == whole_m.tobytes()
    with pytest.raises(ValueError, match="inside the image"):
        grasp_images(
            depth[100:200, 100:200], mask[100:200, 100:200], np.array([[50, 50]]), np.zeros(1), origin=(100, 100)
        )
