"""Grasp-frame convention and gripper collision boxes, against hand-derived geometry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from factory.spec import GripperSpec
from workers.gripper import grasp_frames, gripper_boxes

S2 = np.sqrt(0.5)


def test_frames_are_proper_rotations_with_the_jaw_axis_as_y() -> None:
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(200, 3)) * rng.uniform(0.1, 5.0, size=(200, 1))
    frames = grasp_frames(axes, rng.uniform(-7.0, 7.0, size=200))
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", frames, frames), np.broadcast_to(np.eye(3), frames.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    np.testing.assert_allclose(frames[:, :, 1], axes / np.linalg.norm(axes, axis=1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(np.cross(frames[:, :, 0], frames[:, :, 1]), frames[:, :, 2], atol=1e-12)


@pytest.mark.parametrize(
    ("axis", "x0", "z0"),
    [
        # x0 = [y1, -y0, 0] normalised, z0 = x0 × y, worked by hand
        ([1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([S2, 0.0, S2], [0.0, -1.0, 0.0], [-S2, 0.0, S2]),
        ([0.0, -3.0, 4.0], [-1.0, 0.0, 0.0], [0.0, 0.8, 0.6]),
        # jaw axis parallel to z: x0 falls back to [1, 0, 0]
        ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]),
        ([0.0, 0.0, -2.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
    ],
)
def test_unrotated_frame_follows_the_x0_rule(axis: list[float], x0: list[float], z0: list[float]) -> None:
    frame = grasp_frames(np.array([axis]), np.zeros(1))[0]
    np.testing.assert_allclose(frame[:, 0], x0, atol=1e-12)
    np.testing.assert_allclose(frame[:, 2], z0, atol=1e-12)


def test_approach_angle_rotates_about_the_jaw_axis_by_the_right_hand_rule() -> None:
    rng = np.random.default_rng(4)
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(-np.pi, np.pi, size=50)
    unrotated = grasp_frames(axes, np.zeros(50))
    expected = Rotation.from_rotvec(axes * angles[:, None]).as_matrix() @ unrotated
    np.testing.assert_allclose(grasp_frames(axes, angles), expected, atol=1e-12)
    # y = e_x at θ = π/2: x0 = −e_y turns to −e_z, so the approach points straight down
    np.testing.assert_allclose(
        grasp_frames(np.array([[1.0, 0, 0]]), np.array([np.pi / 2]))[0, :, 0], [0, 0, -1], atol=1e-12
    )


@pytest.mark.parametrize(
    ("axes", "angles"),
    [(np.zeros((1, 3)), np.zeros(1)), (np.ones((2, 2)), np.zeros(2)), (np.ones((2, 3)), np.zeros(3))],
)
def test_frames_refuse_bad_input(axes: np.ndarray, angles: np.ndarray) -> None:
    with pytest.raises(ValueError):
        grasp_frames(axes, angles)


def test_default_boxes_span_the_yumi_bounding_box() -> None:
    centers, half = gripper_boxes(GripperSpec())
    low, high = (centers - half).min(axis=0), (centers + half).max(axis=0)
    # YuMi mesh box ±9.04 (approach) × ±4.52 (jaw) × ±3.75 (thickness) cm
    np.testing.assert_allclose(high - low, [0.1808, 0.0904, 0.075], atol=1e-12)
    # fingertips 1 cm (half the 2 cm finger thickness) past the grasp centre; the palm ends 18.08 cm behind them
    np.testing.assert_allclose([low[0], high[0]], [0.01 - 0.1808, 0.01], atol=1e-12)
    np.testing.assert_allclose([low[1:], high[1:]], [[-0.0452, -0.0375], [0.0452, 0.0375]], atol=1e-12)


def test_fingers_are_the_opening_apart_and_meet_the_palm() -> None:
    spec = GripperSpec()
    for width in (None, 0.03, 0.0):
        (plus, minus, palm), (h_plus, h_minus, h_palm) = gripper_boxes(spec, width)
        opening = spec.max_width_m if width is None else width
        np.testing.assert_allclose((plus[1] - h_plus[1]) - (minus[1] + h_minus[1]), opening, atol=1e-12)
        np.testing.assert_allclose(plus[1], -minus[1], atol=1e-12)
        np.testing.assert_allclose(plus[0] + h_plus[0], 0.01, atol=1e-12)
        np.testing.assert_allclose(plus[0] - h_plus[0], palm[0] + h_palm[0], atol=1e-12)
        np.testing.assert_allclose(palm[1:], 0.0, atol=0)


def test_boxes_refuse_an_opening_outside_the_gripper_range() -> None:
    with pytest.raises(ValueError, match="outside"):
        gripper_boxes(GripperSpec(), 0.06)
