"""Table alignment and approach collision checking, against analytic geometry and a pose-by-pose reference."""

from __future__ import annotations

import fcl
import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from factory.core.gripper_spec import GripperHull, GripperSpec
from factory.core.spec import CollisionSpec
from workers.grasps.collision import GraspCollisionChecker, PoseCollision
from workers.grasps.gripper import grasp_frames, gripper_boxes, gripper_hulls

GRIPPER = GripperSpec()
COLLISION = CollisionSpec()
DOWN = np.array([0.0, 0.0, -1.0])
# The default 5 mm steps, where each box is swept into one, and 6 cm steps longer than the fingers' boxes.
BOTH_PATHS = pytest.mark.parametrize(
    "collision", [COLLISION, CollisionSpec(delta_approach_m=0.06, approach_dist_m=0.12)], ids=["swept", "stepped"]
)


def resting(mesh: trimesh.Trimesh) -> np.ndarray:
    """T_table_obj that sets the mesh, unrotated, on z = 0."""
    T = np.eye(4)
    T[2, 3] = -mesh.bounds[0, 2]
    return T


def check_one(mesh: trimesh.Trimesh, center_table: list[float], axis: list[float]) -> PoseCollision:
    """Check one grasp given in table coordinates on a mesh resting unrotated on the table."""
    T = resting(mesh)
    center = np.array([center_table]) - T[:3, 3]
    return GraspCollisionChecker(mesh, GRIPPER, COLLISION).check(T, center, np.array([axis]))


def bvh(mesh: trimesh.Trimesh) -> fcl.CollisionObject:
    model = fcl.BVHModel()
    model.beginModel(len(mesh.vertices), len(mesh.faces))
    model.addSubModel(mesh.vertices, mesh.faces)
    model.endModel()
    return fcl.CollisionObject(model, fcl.Transform())


def fcl_hits(pieces: list[tuple[fcl.CollisionObject, np.ndarray, np.ndarray]], target: fcl.CollisionObject) -> bool:
    """Raw fcl: does any placed piece touch the target?"""
    return any(fcl.collide(piece, target, fcl.CollisionRequest(), fcl.CollisionResult()) for piece, _, _ in pieces)


def path_pieces(
    rotation: np.ndarray, center: np.ndarray, steps: np.ndarray, gripper: GripperSpec = GRIPPER
) -> list[tuple[fcl.CollisionObject, np.ndarray, np.ndarray]]:
    """Every gripper box and hull at every step back along −x, placed by ``rotation`` and ``center``: each as
    (fcl object, its corners or hull points, a point inside it), in the object frame."""
    centers, half = gripper_boxes(gripper)
    corners = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    placed = []
    for s in steps:
        back = np.array([s, 0.0, 0.0])
        for c, h in zip(centers, half, strict=True):
            position = center + rotation @ (c - back)
            box = fcl.CollisionObject(fcl.Box(*(2 * h)), fcl.Transform(rotation, position))
            placed.append((box, position + (corners * h) @ rotation.T, position))
        for points in gripper_hulls(gripper):
            moved = center + (points - back) @ rotation.T
            faces = ConvexHull(moved).simplices
            convex = fcl.Convex(moved, len(faces), np.hstack([np.full((len(faces), 1), 3), faces]).ravel())
            placed.append((fcl.CollisionObject(convex, fcl.Transform()), moved, moved.mean(axis=0)))
    return placed


def test_top_grasp_on_a_tall_thin_box_is_aligned_and_free() -> None:
    bar = trimesh.creation.box((0.02, 0.02, 0.10))
    for axis in ([1.0, 0, 0], [0, 1.0, 0], [-0.6, 0.8, 0]):
        # 1 cm below the top: the 4 cm of finger in front of the palm reach past it
        result = check_one(bar, [0, 0, 0.09], axis)
        assert result.aligned[0] and result.collision_free[0]
        assert result.psi[0] == pytest.approx(0.0, abs=1e-12)
        pose = result.T_table_grasp[0]
        np.testing.assert_allclose(pose[:3, 0], DOWN, atol=1e-12)
        np.testing.assert_allclose(pose[:3, 1], axis, atol=1e-12)
        np.testing.assert_allclose(pose[:3, 3], [0, 0, 0.09], atol=1e-12)


BRIDGE = -0.076423  # the roots' cross-members' front face, grasp x (yumi_gripper.py, measured from gripper.obj)
NOSE = 0.0109 - 0.078237  # the palm's front, grasp x: mesh z 0.0109 less T_mesh_gripper's 0.078237 (facts §1.1a)
STRAIGHT = CollisionSpec(num_approach_offset_samples=1)  # one approach, straight down: no offset tilts the palm


@pytest.mark.parametrize(
    ("thickness", "height", "free"),
    [
        # a bar 2 cm thick fits the fingers' 2.2 cm slot and passes the palm's nose: its 10 cm top reaches the
        # cross-members (from y ±0.22 cm, over the bar) when the centre is below 10 − 7.64 = 2.36 cm
        (0.02, 0.021, False),
        (0.02, 0.1 + BRIDGE - 1e-4, False),
        (0.02, 0.1 + BRIDGE + 1e-4, True),
        (0.02, 0.05, True),
        # a bar 3 cm thick does not fit the slot: the palm's nose stops it first, 6.73 cm behind the centre
        (0.03, 0.1 + NOSE - 1e-4, False),
        (0.03, 0.1 + NOSE + 1e-4, True),
    ],
)
def test_a_grasp_low_on_a_tall_bar_hits_the_finger_roots_or_the_palm(
    thickness: float, height: float, free: bool
) -> None:
    # the jaw axis along table x is the bar's 2 cm side; the bar's other side lies along the fingers' thickness
    bar = trimesh.creation.box((0.02, thickness, 0.10))
    T = resting(bar)
    checker = GraspCollisionChecker(bar, GRIPPER, STRAIGHT)
    result = checker.check(T, np.array([[0, 0, height]]) - T[:3, 3], np.array([[1.0, 0, 0]]))
    assert result.aligned[0] and result.collision_free[0] == free


@pytest.mark.parametrize("axis", [[0, 0, 1.0], [0, 0, -1.0]])
def test_jaw_axis_along_the_table_normal_is_not_aligned(axis: list[float]) -> None:
    result = check_one(trimesh.creation.box((0.02, 0.02, 0.10)), [0, 0, 0.05], axis)
    assert not result.aligned[0] and not result.collision_free[0]
    assert result.psi[0] == pytest.approx(np.pi / 2, abs=1e-12)


@pytest.mark.parametrize(
    ("tilt_deg", "aligned"), [(0.0, True), (4.0, True), (6.0, False), (30.0, False), (90.0, False)]
)
def test_alignment_keeps_jaw_axes_within_5_degrees_of_the_table(tilt_deg: float, aligned: bool) -> None:
    tilt = np.radians(tilt_deg)
    result = check_one(trimesh.creation.box((0.02, 0.02, 0.10)), [0, 0, 0.09], [np.cos(tilt), 0, np.sin(tilt)])
    # object frame parallel to the table: the sampled θ = π/2 is exactly optimal, and ψ equals the tilt
    assert result.psi[0] == pytest.approx(tilt, abs=1e-9)
    assert result.aligned[0] == aligned


def test_psi_is_the_jaw_elevation_up_to_the_angle_sampling() -> None:
    rng = np.random.default_rng(5)
    mesh = trimesh.creation.box((0.03, 0.04, 0.05))
    axes = rng.normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    T = np.eye(4)
    T[:3, :3] = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
    result = GraspCollisionChecker(mesh, GRIPPER, COLLISION).check(T, np.zeros((300, 3)), axes)
    # x ⟂ y, so ψ ≥ the jaw axis's elevation ε above the table plane; the nearest of 64 samples is within
    # δ = π/64 of the best θ, and there x · −n = cos δ cos ε
    elevation = np.arcsin(np.abs(axes @ T[2, :3]))
    assert np.all(result.psi >= elevation - 1e-9)
    assert np.all(result.psi <= np.arccos(np.cos(np.pi / 64) * np.cos(elevation)) + 1e-9)
    approach = result.T_table_grasp[:, :3, 0]
    np.testing.assert_allclose(np.arccos(np.abs(approach[:, 2])), result.psi, atol=1e-7)
    assert np.all(approach[:, 2] <= 1e-12)


@pytest.mark.parametrize(("width", "free"), [(0.02, True), (0.048, True), (0.10, False)])
def test_fingers_clear_a_narrow_object_and_hit_a_wide_one(width: float, free: bool) -> None:
    # 1 cm below the top face; the fingers' inner faces are 5 cm apart
    block = trimesh.creation.box((width, width, 0.05))
    result = check_one(block, [0, 0, 0.04], [1.0, 0, 0])
    assert result.aligned[0] and result.collision_free[0] == free


@pytest.mark.parametrize(("height", "free"), [(0.001, False), (0.0070, False), (0.0074, True), (0.008, True)])
def test_fingertips_may_dip_only_table_offset_below_the_support_plane(height: float, free: bool) -> None:
    # YuMi's fingertips reach 1.22 cm past a downward grasp's centre; the table top is 5 mm below z = 0, so
    # the centre may go down to 7.2 mm
    slab = trimesh.creation.box((0.03, 0.03, 0.012))
    result = check_one(slab, [0, 0, height], [1.0, 0, 0])
    assert result.aligned[0] and result.collision_free[0] == free


def test_a_gripper_wholly_inside_the_object_collides_though_fcl_sees_no_contact() -> None:
    crate = trimesh.creation.box((1.0, 1.0, 1.0))
    T = resting(crate)
    result = GraspCollisionChecker(crate, GRIPPER, COLLISION).check(T, np.zeros((1, 3)), np.array([[1.0, 0, 0]]))
    rotation = grasp_frames(np.array([[1.0, 0, 0]]), result.approach_angles)[0]
    steps = np.linspace(0.0, COLLISION.approach_dist_m, 21)
    assert not fcl_hits(path_pieces(rotation, np.zeros(3), steps), bvh(crate))
    assert result.aligned[0] and not result.collision_free[0]


def test_an_object_wholly_inside_a_finger_collides() -> None:
    # a 5 mm ball in the +y finger's tip pad (3.51 cm along the jaw axis), tips 4.2 mm below z = 0
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.005)
    result = check_one(ball, [-0.0351, 0, 0.008], [1.0, 0, 0])
    assert result.aligned[0] and not result.collision_free[0]
    assert check_one(ball, [-0.0351, 0.03, 0.008], [1.0, 0, 0]).collision_free[0]


def lying_capsule() -> tuple[trimesh.Trimesh, np.ndarray]:
    capsule = trimesh.creation.capsule(height=0.05, radius=0.015, count=[16, 16])
    transforms, _ = trimesh.poses.compute_stable_poses(capsule)
    return capsule, transforms[0]


def mixed_grasps(mesh: trimesh.Trimesh, T: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres in the bounding box; half the jaw axes horizontal on the table, half uniform."""
    rng = np.random.default_rng(seed)
    centers = rng.uniform(*mesh.bounds, size=(n, 3))
    axes = rng.normal(size=(n, 3))
    axes[: n // 2] = (axes[: n // 2] * [1, 1, 0]) @ T[:3, :3]
    return centers, axes / np.linalg.norm(axes, axis=1, keepdims=True)


def test_moving_the_object_in_the_table_plane_changes_nothing() -> None:
    capsule, T = lying_capsule()
    centers, axes = mixed_grasps(capsule, T, 120, seed=6)
    checker = GraspCollisionChecker(capsule, GRIPPER, COLLISION)
    base = checker.check(T, centers, axes)
    assert base.collision_free.any() and (base.aligned & ~base.collision_free).any() and not base.aligned.all()
    for angle, dx, dy in ((0.7, 0.1, -0.05), (-2.5, -0.3, 0.2)):
        move = np.eye(4)
        move[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
        move[:2, 3] = dx, dy
        moved = checker.check(move @ T, centers, axes)
        np.testing.assert_array_equal(moved.aligned, base.aligned)
        np.testing.assert_array_equal(moved.collision_free, base.collision_free)
        np.testing.assert_allclose(moved.approach_angles, base.approach_angles, atol=1e-12)
        np.testing.assert_allclose(moved.psi, base.psi, atol=1e-7)
        np.testing.assert_allclose(moved.T_table_grasp, move @ base.T_table_grasp, atol=1e-12)


def test_results_are_deterministic_and_read_only() -> None:
    capsule, T = lying_capsule()
    centers, axes = mixed_grasps(capsule, T, 60, seed=7)
    first = GraspCollisionChecker(capsule, GRIPPER, COLLISION).check(T, centers, axes)
    second = GraspCollisionChecker(capsule, GRIPPER, COLLISION).check(T, centers, axes)
    for name in ("aligned", "collision_free", "approach_angles", "psi", "T_table_grasp"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    with pytest.raises(ValueError, match="assignment destination is read-only"):
        first.collision_free[0] = True


def reference_free(
    mesh: trimesh.Trimesh, T: np.ndarray, center: np.ndarray, axis: np.ndarray, angle: float, collision: CollisionSpec
) -> bool:
    """The approach check pose by pose: every φ, every step, every box and hull, against the table and the object."""
    target = bvh(mesh)
    steps = np.arange(0.0, collision.approach_dist_m + 1e-9, collision.delta_approach_m)
    offsets = np.radians(
        np.linspace(
            -collision.max_approach_offset_deg, collision.max_approach_offset_deg, collision.num_approach_offset_samples
        )
    )
    for offset in offsets:
        rotation = grasp_frames(axis[None], np.array([angle + offset]))[0]
        pieces = path_pieces(rotation, center, steps)
        vertices = np.concatenate([points for _, points, _ in pieces])
        on_table = np.any(trimesh.transform_points(vertices, T)[:, 2] < -collision.table_offset_m)
        inside = mesh.contains(np.array([point for _, _, point in pieces])).any()
        if not on_table and not inside and not fcl_hits(pieces, target):
            return True
    return False


@BOTH_PATHS
def test_checker_matches_the_pose_by_pose_reference(collision: CollisionSpec) -> None:
    capsule, T = lying_capsule()
    centers, axes = mixed_grasps(capsule, T, 80, seed=8)
    result = GraspCollisionChecker(capsule, GRIPPER, collision).check(T, centers, axes)
    expected = [
        result.aligned[i] and reference_free(capsule, T, centers[i], axes[i], result.approach_angles[i], collision)
        for i in range(len(centers))
    ]
    np.testing.assert_array_equal(result.collision_free, expected)
    assert 0 < result.collision_free.sum() < result.aligned.sum()


def pieces_as_mesh(gripper: GripperSpec) -> trimesh.Trimesh:
    """The gripper's boxes and hulls as one triangle mesh in the grasp frame (closed pieces, some overlapping)."""
    centers, half = gripper_boxes(gripper)
    boxes = [
        trimesh.creation.box(2 * h, trimesh.transformations.translation_matrix(c))
        for c, h in zip(centers, half, strict=True)
    ]
    hulls = [trimesh.Trimesh(points, ConvexHull(points).simplices).convex_hull for points in gripper_hulls(gripper)]
    return trimesh.util.concatenate(boxes + hulls)


@BOTH_PATHS
def test_a_gripper_mesh_of_the_pieces_gives_the_pieces_result(collision: CollisionSpec) -> None:
    # Two implementations: swept solid boxes and hulls against a BVH of the same pieces checked step by step.
    capsule, T = lying_capsule()
    centers, axes = mixed_grasps(capsule, T, 80, seed=9)
    boxes = GraspCollisionChecker(capsule, GRIPPER, collision).check(T, centers, axes)
    mesh = GraspCollisionChecker(capsule, GRIPPER, collision, gripper_mesh=pieces_as_mesh(GRIPPER)).check(
        T, centers, axes
    )
    np.testing.assert_array_equal(mesh.collision_free, boxes.collision_free)
    assert 0 < boxes.collision_free.sum() < boxes.aligned.sum()


def test_a_gripper_mesh_collides_with_an_object_wholly_inside_it_or_enclosing_it() -> None:
    # A closed box around the grasp centre as the "gripper", long enough along the approach that the 5 mm ball
    # stays inside it over the whole 10 cm path back: no triangle ever touches the ball.
    cage = trimesh.creation.box((0.25, 0.1, 0.1), trimesh.transformations.translation_matrix([0.05, 0, 0]))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.005)
    T = resting(ball)
    T[2, 3] += 0.2  # lift the ball clear of the table: the table is not what this tests
    checker = GraspCollisionChecker(ball, GRIPPER, COLLISION, gripper_mesh=cage)
    inside = checker.check(T, np.zeros((1, 3)), np.array([[1.0, 0, 0]]))
    assert inside.aligned[0] and not inside.collision_free[0]
    # and a gripper mesh wholly inside a big object
    crate = trimesh.creation.box((1.0, 1.0, 1.0))
    small = trimesh.creation.box((0.01, 0.01, 0.01))
    within = GraspCollisionChecker(crate, GRIPPER, COLLISION, gripper_mesh=small).check(
        resting(crate), np.zeros((1, 3)), np.array([[1.0, 0, 0]])
    )
    assert within.aligned[0] and not within.collision_free[0]


def test_no_grasps_give_empty_results() -> None:
    capsule, T = lying_capsule()
    result = GraspCollisionChecker(capsule, GRIPPER, COLLISION).check(T, np.zeros((0, 3)), np.zeros((0, 3)))
    assert result.aligned.shape == result.collision_free.shape == result.psi.shape == (0,)
    assert result.T_table_grasp.shape == (0, 4, 4)


def test_open_meshes_are_refused() -> None:
    open_box = trimesh.creation.box((0.02, 0.02, 0.02))
    open_box.update_faces(np.arange(len(open_box.faces) - 1))
    with pytest.raises(ValueError, match="watertight"):
        GraspCollisionChecker(open_box, GRIPPER, COLLISION)


@pytest.mark.parametrize(("delta", "free"), [(0.06, True), (0.005, False)])
def test_a_hull_collides_only_where_one_of_its_poses_does(delta: float, free: bool) -> None:
    # A finger that is one 1 cm cube hull at the tip (x ±5 mm, y 3–4 cm) and no palm, and a 5 mm ball 3 cm
    # behind the tip on the finger's line. With 6 cm steps the poses sit at x 0 and −6 cm and miss the ball,
    # though the hull swept between them holds it; with 5 mm steps the pose at −3 cm holds it.
    cube = tuple((x, y, z) for x in (-0.005, 0.005) for y in (0.03, 0.04) for z in (-0.005, 0.005))
    gripper = GripperSpec(finger_hulls=(GripperHull(vertices_m=cube),), palm_hulls=())
    collision = CollisionSpec(delta_approach_m=delta, approach_dist_m=0.12, num_approach_offset_samples=1)
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.005)
    T = resting(ball)
    T[2, 3] += 0.3  # clear of the table: the table is not what this tests
    # jaw axis along table x, approach straight down: grasp (x, y, z) is table (y, 0, −x) + (0, −z, 0)
    center = np.array([[-0.035, 0.0, -0.03]])
    result = GraspCollisionChecker(ball, gripper, collision).check(T, center, np.array([[1.0, 0, 0]]))
    assert result.aligned[0] and result.collision_free[0] == free
