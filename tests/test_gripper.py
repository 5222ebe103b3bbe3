"""Grasp-frame convention and the gripper's collision pieces, against hand-derived geometry."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from factory.core.gripper_spec import GripperBox, GripperHull, GripperSpec
from factory.generation.gripper_figure import piece_outlines
from workers.grasps.gripper import grasp_frames, gripper_boxes, gripper_hulls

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
    ("axes", "angles", "reason"),
    [
        (np.zeros((1, 3)), np.zeros(1), "every jaw axis must be finite and non-zero"),
        (np.ones((2, 2)), np.zeros(2), r"axes must be \(n, 3\) and approach_angles \(n,\), got \(2, 2\) and \(2,\)"),
        (np.ones((2, 3)), np.zeros(3), r"axes must be \(n, 3\) and approach_angles \(n,\), got \(2, 3\) and \(3,\)"),
    ],
)
def test_frames_refuse_bad_input(axes: np.ndarray, angles: np.ndarray, reason: str) -> None:
    with pytest.raises(ValueError, match=reason):
        grasp_frames(axes, angles)


def all_points(spec: GripperSpec, width: float | None = None) -> tuple[np.ndarray, int]:
    """Every box corner and hull point of the gripper at ``width``, and the number of box corners first."""
    centers, half = gripper_boxes(spec, width)
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    boxes = (centers[:, None] + corners[None] * half[:, None]).reshape(-1, 3)
    return np.concatenate([boxes, *gripper_hulls(spec, width)]), len(boxes)


def test_default_pieces_are_the_yumi_mesh_pieces() -> None:
    """Against the measurements of gripper.obj in dexnet2-facts.md §1.1a, which give 0.1 mm."""
    spec = GripperSpec()
    points, _ = all_points(spec)
    # the whole model spans the YuMi mesh's box: ±4.52 (jaw) × ±3.75 (thickness) cm, 18.08 cm of approach
    # ending at the fingertips 1.22 cm past the centre (mesh z 0.0904 − T_mesh_gripper's 0.0782)
    np.testing.assert_allclose(points.min(axis=0), [0.0122 - 0.1808, -0.0452, -0.0375], atol=1e-4)
    np.testing.assert_allclose(points.max(axis=0), [0.0122, 0.0452, 0.0375], atol=1e-4)
    # the tip pad, the first finger hull: x −0.0182 to 0.0121, y 0.0256 to 0.0380, 2.21 cm thick (±0.011)
    pad = np.array(spec.finger_hulls[0].vertices_m)
    np.testing.assert_allclose(pad.min(axis=0), [-0.0182, 0.0256, -0.011], atol=1e-4)
    np.testing.assert_allclose(pad.max(axis=0), [0.0121, 0.0380, 0.011], atol=1e-4)
    # the root: its boxes span x −0.0819 to −0.0571 and y 0.0022 to 0.0339 along the jaw axis
    low = np.array([[b.x_m[0], b.y_m[0], b.z_m[0]] for b in spec.finger_boxes]).min(axis=0)
    high = np.array([[b.x_m[1], b.y_m[1], b.z_m[1]] for b in spec.finger_boxes]).max(axis=0)
    np.testing.assert_allclose([low[0], high[0], low[1], high[1]], [-0.0819, -0.0571, 0.0022, 0.0339], atol=1e-4)


def test_default_fingers_are_one_part_turned_about_the_approach_axis() -> None:
    # The root's cross-member (the box reaching the jaw axis) is half the finger thick: on +z for the +y finger,
    # so on −z for the −y finger, as in gripper.obj.
    spec = GripperSpec()
    centers, half = gripper_boxes(spec)
    k = len(spec.finger_boxes)
    bridge = int(np.argmin(centers[:k, 1] - half[:k, 1]))
    assert centers[bridge, 2] - half[bridge, 2] >= 0.0 and centers[k + bridge, 2] + half[k + bridge, 2] <= 0.0


@pytest.mark.parametrize(("opposite", "flip"), [("turned", [1, -1, -1]), ("mirrored", [1, -1, 1])])
def test_the_opposite_finger_is_the_image_of_the_first_and_both_close_with_the_opening(
    opposite: str, flip: list[int]
) -> None:
    # A finger not symmetric in z, one box and one hull (a tetrahedron), and a palm box that stays put.
    box = GripperBox(x_m=(-0.05, 0.01), y_m=(0.026, 0.036), z_m=(0.0, 0.01))
    tetra = GripperHull(vertices_m=((0.0, 0.026, 0.0), (0.01, 0.026, 0.0), (0.0, 0.03, 0.0), (0.0, 0.026, 0.008)))
    palm = GripperBox(x_m=(-0.15, -0.06), y_m=(-0.04, 0.04), z_m=(-0.03, 0.03))
    spec = GripperSpec(finger_boxes=(box,), finger_hulls=(tetra,), palm_boxes=(palm,), opposite_finger=opposite)
    for width in (None, 0.03, 0.0):
        opening = spec.max_width_m if width is None else width
        shift = np.array([0.0, (spec.max_width_m - opening) / 2.0, 0.0])
        centers, half = gripper_boxes(spec, width)
        np.testing.assert_allclose(
            centers,
            [[-0.02, 0.031, 0.005] - shift, flip * ([-0.02, 0.031, 0.005] - shift), [-0.105, 0.0, 0.0]],
            atol=1e-12,
        )
        np.testing.assert_allclose(half, [[0.03, 0.005, 0.005]] * 2 + [[0.045, 0.04, 0.03]], atol=1e-12)
        plus, minus = gripper_hulls(spec, width)
        np.testing.assert_allclose(plus, np.array(tetra.vertices_m) - shift, atol=1e-12)
        np.testing.assert_allclose(minus, flip * (np.array(tetra.vertices_m) - shift), atol=1e-12)
        # the contact faces: the opening plus 2 × 1 mm apart, whatever the opening
        assert plus[:, 1].min() - minus[:, 1].max() == pytest.approx(opening + 0.002, abs=1e-12)


def test_the_default_pads_contact_faces_are_the_opening_plus_their_offset_apart() -> None:
    spec = GripperSpec()
    offset = 2 * np.array(spec.finger_hulls[0].vertices_m)[:, 1].min() - spec.max_width_m
    for width in (None, 0.03, 0.0):
        plus, minus = gripper_hulls(spec, width)[0], gripper_hulls(spec, width)[len(spec.finger_hulls)]
        opening = spec.max_width_m if width is None else width
        assert plus[:, 1].min() - minus[:, 1].max() == pytest.approx(opening + offset, abs=1e-12)
    assert offset == pytest.approx(0.0012, abs=2e-4)  # facts §1.1a: the pads' inner faces 5.12 cm apart


@pytest.mark.parametrize("width", [0.06, -0.01])
def test_pieces_refuse_an_opening_outside_the_gripper_range(width: float) -> None:
    with pytest.raises(ValueError, match="outside"):
        gripper_boxes(GripperSpec(), width)
    with pytest.raises(ValueError, match="outside"):
        gripper_hulls(GripperSpec(), width)


def test_the_gripper_figure_outlines_are_the_pieces_projections() -> None:
    box = GripperBox(x_m=(-0.05, 0.01), y_m=(0.026, 0.036), z_m=(-0.01, 0.01))
    tetra = GripperHull(vertices_m=((-0.2, -0.01, 0.0), (-0.1, -0.01, 0.0), (-0.2, 0.01, 0.0), (-0.2, -0.01, 0.02)))
    spec = GripperSpec(finger_boxes=(box,), finger_hulls=(), palm_hulls=(tetra,))
    top = piece_outlines(spec, (0, 1))  # approach x across, jaw axis y up
    assert [part for part, _ in top] == ["finger", "finger", "palm"]
    rectangle = {(-0.05, 0.026), (0.01, 0.026), (0.01, 0.036), (-0.05, 0.036)}
    assert {tuple(np.round(p, 12)) for p in top[0][1]} == rectangle
    assert {tuple(np.round(p, 12)) for p in top[1][1]} == {(x, -y) for x, y in rectangle}
    assert {tuple(np.round(p, 12)) for p in top[2][1]} == {(-0.2, -0.01), (-0.1, -0.01), (-0.2, 0.01)}
    # seen head-on, the tetrahedron's base is a segment and its apex a point above it: a triangle
    head_on = piece_outlines(spec, (1, 2))[2][1]
    assert {tuple(np.round(p, 12)) for p in head_on} == {(-0.01, 0.0), (0.01, 0.0), (-0.01, 0.02)}
    # a collision mesh is drawn triangle by triangle
    cube = trimesh.creation.box((0.02, 0.04, 0.06))
    triangles = piece_outlines(spec, (0, 2), mesh=cube)
    assert len(triangles) == 12 and all(part == "mesh" and p.shape == (3, 2) for part, p in triangles)
    np.testing.assert_allclose(np.concatenate([p for _, p in triangles]).max(axis=0), [0.01, 0.03])


def test_validate_draws_the_gripper_into_a_png(tmp_path) -> None:
    from click.testing import CliRunner
    from PIL import Image

    from factory.cli import cli

    out = tmp_path / "gripper.png"
    result = CliRunner().invoke(cli, ["validate", "smoke", "--gripper-png", str(out)])
    assert result.exit_code == 0, result.output
    assert f"gripper      {out}" in result.output
    with Image.open(out) as image:
        assert image.format == "PNG" and image.size == (1500, 500)
        # the fingers' blue is there: tab:blue is (31, 119, 180), drawn at 35 % over white
        pixels = np.asarray(image.convert("RGB")).reshape(-1, 3).astype(int)
        assert (np.abs(pixels - [166, 196, 218]).sum(axis=1) < 12).any()
    both = CliRunner().invoke(cli, ["validate", "smoke", "dexnet2", "--gripper-png", str(tmp_path / "two.png")])
    assert both.exit_code == 2 and "draws one job's gripper" in both.output and not (tmp_path / "two.png").exists()
