"""Ferrari–Canny ε and force closure against hand-derived wrenches and invariances."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.optimize import linprog, minimize
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from factory.core.spec import QualitySpec
from workers.grasps.quality import (
    WrenchModel,
    cone_tangents,
    dexnet_object_draw,
    ferrari_canny_l1,
    force_closure,
    grasp_matrices,
    robust_ferrari_canny,
    sample_perturbations,
)

H = 0.02  # half side of a 4 cm cube, metres
CUBE = dict(
    points=np.array([[-H, 0, 0], [H, 0, 0]]),
    normals=np.array([[-1.0, 0, 0], [1.0, 0, 0]]),
    jaw_dirs=np.array([[1.0, 0, 0], [-1.0, 0, 0]]),
    com=np.zeros(3),
)


def _cube_wrenches(mu: float, r: float, scale: float, k: int = 8) -> np.ndarray:
    """The cube grasp's 20 wrenches, written out by hand (rows are wrenches, (20, 6)).

    Contact 0 at (−h,0,0) has inward normal +x; x is parallel to it, so t1 = y and t2 = n × t1 = z:
    cone edge j is f = (1, µ cos a, µ sin a) and its torque (−h,0,0) × f = (0, h µ sin a, −h µ cos a).
    Contact 1 at (+h,0,0): inward −x, t1 = y, t2 = (−x) × y = −z: f = (−1, µ cos a, −µ sin a), torque
    (h,0,0) × f = (0, h µ sin a, h µ cos a). Both normal force magnitudes are 1. Soft fingers add the
    torsions ±π r² µ (±x) with zero force.
    """
    rows = []
    for j in range(k):
        a = 2 * np.pi * j / k
        c, s = np.cos(a), np.sin(a)
        rows.append([1, mu * c, mu * s, 0, scale * H * mu * s, -scale * H * mu * c])
    for j in range(k):
        a = 2 * np.pi * j / k
        c, s = np.cos(a), np.sin(a)
        rows.append([-1, mu * c, -mu * s, 0, scale * H * mu * s, scale * H * mu * c])
    tau = scale * np.pi * r**2 * mu
    rows += [[0, 0, 0, tau, 0, 0], [0, 0, 0, -tau, 0, 0], [0, 0, 0, -tau, 0, 0], [0, 0, 0, tau, 0, 0]]
    return np.array(rows, dtype=np.float64)


def _epsilon_by_facet_qp(W: np.ndarray) -> float:
    """Dex-Net's own procedure: is the origin in the hull (LP), then the min-norm point of every facet."""
    n = len(W)
    inside = linprog(np.zeros(n), A_eq=np.vstack([W.T, np.ones(n)]), b_eq=np.r_[np.zeros(6), 1], bounds=(0, None))
    if inside.status != 0:
        return 0.0
    best = np.inf
    for simplex in ConvexHull(W).simplices:
        V = W[simplex]
        m = len(V)
        res = minimize(
            lambda a, V=V: float(np.sum((a @ V) ** 2)),
            np.full(m, 1.0 / m),
            jac=lambda a, V=V: 2 * V @ (a @ V),
            bounds=[(0, 1)] * m,
            constraints=[{"type": "eq", "fun": lambda a: a.sum() - 1}],
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 200},
        )
        best = min(best, float(np.sqrt(res.fun)))
    return best


def test_cube_wrenches_match_hand_derivation() -> None:
    G, in_cone = grasp_matrices(
        CUBE["points"][None],
        CUBE["normals"][None],
        CUBE["jaw_dirs"][None],
        CUBE["com"][None],
        np.array([0.5]),
        WrenchModel(cone_faces=8, soft_fingers=True, finger_radius=0.01, torque_scaling=1000.0),
    )
    assert in_cone.all()
    np.testing.assert_allclose(G[0].T, _cube_wrenches(0.5, 0.01, 1000.0), atol=1e-12)


@pytest.mark.parametrize("mu", [0.3, 0.5, 0.8])
def test_cube_epsilon_equals_independent_value(mu: float) -> None:
    expected = _epsilon_by_facet_qp(_cube_wrenches(mu, 0.01, 1000.0))
    assert expected > 0
    got = ferrari_canny_l1(**CUBE, friction=mu)
    assert got == pytest.approx(expected, rel=1e-5)


def test_jaw_outside_friction_cone_gives_zero() -> None:
    mu = 0.5
    tilt = np.arctan(mu) + 0.05  # just outside the cone
    d0 = np.array([np.cos(tilt), np.sin(tilt), 0.0])
    jaw = np.array([d0, -d0])
    assert ferrari_canny_l1(CUBE["points"], CUBE["normals"], jaw, CUBE["com"], friction=mu) == 0.0
    inside = np.arctan(mu) - 0.05
    d1 = np.array([np.cos(inside), np.sin(inside), 0.0])
    assert ferrari_canny_l1(CUBE["points"], CUBE["normals"], np.array([d1, -d1]), CUBE["com"], friction=mu) > 0


def test_degenerate_wrenches_give_zero_not_an_exception() -> None:
    # Without soft fingers and with µ = 0 every wrench lies on the x axis: a flat hull.
    assert ferrari_canny_l1(**CUBE, friction=0.0, soft_fingers=False) == 0.0
    # Both contacts at the centre of mass: no moment arm, so torques span only the torsion axis (rank-deficient).
    same_point = dict(CUBE, points=np.zeros((2, 3)))
    assert ferrari_canny_l1(**same_point) == 0.0
    nan = dict(CUBE, points=np.full((2, 3), np.nan))
    assert ferrari_canny_l1(**nan) == 0.0


def _random_grasp(rng: np.random.Generator) -> dict:
    n0 = np.array([-1.0, 0, 0]) + 0.15 * rng.normal(size=3)
    n1 = np.array([1.0, 0, 0]) + 0.15 * rng.normal(size=3)
    return dict(
        points=np.array([[-H, 0, 0], [H, 0, 0]]) + 0.003 * rng.normal(size=(2, 3)),
        normals=np.array([n0 / np.linalg.norm(n0), n1 / np.linalg.norm(n1)]),
        jaw_dirs=np.array([[1.0, 0, 0], [-1.0, 0, 0]]),
        com=0.004 * rng.normal(size=3),
    )


def test_swapping_contacts_leaves_epsilon_unchanged() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        g = _random_grasp(rng)
        swapped = {k: (v[::-1] if k != "com" else v) for k, v in g.items()}
        assert ferrari_canny_l1(**swapped) == pytest.approx(ferrari_canny_l1(**g), rel=1e-9, abs=1e-12)


def test_translation_leaves_epsilon_unchanged_and_rotation_up_to_the_tangent_grid() -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        g = _random_grasp(rng)
        t = rng.normal(size=3)
        shifted = dict(g, points=g["points"] + t, com=g["com"] + t)
        assert ferrari_canny_l1(**shifted) == pytest.approx(ferrari_canny_l1(**g), rel=1e-9, abs=1e-12)
        R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        moved = dict(
            points=g["points"] @ R.T + t,
            normals=g["normals"] @ R.T,
            jaw_dirs=g["jaw_dirs"] @ R.T,
            com=R @ g["com"] + t,
        )
        # The cone's first tangent follows the object's x axis, which moves with the object, but it is the best
        # of 1,000 angles measured from an SVD basis that does not rotate with it: t1 turns by up to 0.36°,
        # and these near-antipodal 8-face cones are that sensitive (Dex-Net's ε is no more invariant).
        assert ferrari_canny_l1(**moved, object_x=R[:, 0]) == pytest.approx(ferrari_canny_l1(**g), rel=5e-2)


def _dexnet_tangents(inward: np.ndarray, target: np.ndarray, samples: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """Facts §2.3 (DN contacts.py ``tangents``) one contact at a time: SVD basis of the inward normal, made
    right-handed, then the first of ``samples`` angles (accumulated by repeated addition) whose direction has
    the largest positive component along ``target``."""
    U = np.linalg.svd(inward.reshape(3, 1))[0]
    x, y = U[:, 1], U[:, 2]
    if np.cross(x, y) @ inward < 0:
        y = -y
    best, best_theta, theta = 0.0, 0.0, 0.0
    for _ in range(samples):
        v = np.cos(theta) * x + np.sin(theta) * y
        if v @ target > best:
            best, best_theta = v @ target, theta
        theta += 2 * np.pi / samples
    t1 = np.cos(best_theta) * x + np.sin(best_theta) * y
    return t1, np.cross(inward, t1)


def test_cone_tangents_follow_dexnets_discrete_search() -> None:
    rng = np.random.default_rng(8)
    inward = rng.normal(size=(40, 3))
    inward /= np.linalg.norm(inward, axis=1, keepdims=True)
    target = Rotation.random(random_state=3).as_matrix()[:, 0]
    for axis in (np.array([1.0, 0, 0]), target):
        t1, t2 = cone_tangents(inward, axis)
        for i, n in enumerate(inward):
            r1, r2 = _dexnet_tangents(n, axis)
            np.testing.assert_allclose(t1[i], r1, atol=1e-12)
            np.testing.assert_allclose(t2[i], r2, atol=1e-12)
        # Geometry, independently: unit tangents of a right-handed frame (t1, t2, n), t1 within half a grid step
        # (π/1000) of the exact projection of the axis onto the tangent plane.
        np.testing.assert_allclose(np.linalg.norm(t1, axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(np.einsum("mi,mi->m", t1, inward), 0.0, atol=1e-12)
        np.testing.assert_allclose(np.cross(t1, t2), inward, atol=1e-12)
        exact = axis - (inward @ axis)[:, None] * inward
        exact /= np.linalg.norm(exact, axis=1, keepdims=True)
        assert np.all(np.arccos(np.clip(np.einsum("mi,mi->m", t1, exact), -1, 1)) <= np.pi / 1000 + 1e-9)


def test_cone_tangent_for_a_normal_along_x_is_the_first_basis_vector() -> None:
    # No tangent direction has a positive x component: Dex-Net keeps θ = 0, the SVD basis's first tangent.
    for n in (np.array([1.0, 0, 0]), np.array([-1.0, 0, 0])):
        t1, t2 = cone_tangents(n[None], np.array([1.0, 0, 0]))
        np.testing.assert_allclose(t1[0], np.linalg.svd(n.reshape(3, 1))[0][:, 1], atol=1e-15)
        assert abs(t1[0] @ n) < 1e-15 and abs(t2[0] @ n) < 1e-15


def test_force_closure_two_point_test() -> None:
    mu = 0.5
    assert force_closure(CUBE["points"], CUBE["normals"], mu)
    # normal tilted beyond arctan µ from the contact line
    tilt = np.arctan(mu) + 0.02
    bad = CUBE["normals"].copy()
    bad[1] = [np.cos(tilt), np.sin(tilt), 0.0]
    assert not force_closure(CUBE["points"], bad, mu)
    tilt = np.arctan(mu) - 0.02
    bad[1] = [np.cos(tilt), np.sin(tilt), 0.0]
    assert force_closure(CUBE["points"], bad, mu)
    # the normal's sign is ignored, as in Dex-Net
    assert force_closure(CUBE["points"], -CUBE["normals"], mu)


def _box_mesh() -> trimesh.Trimesh:
    return trimesh.creation.box((2 * H, 2 * H, 2 * H))


def test_robust_epsilon_without_uncertainty_is_the_deterministic_value() -> None:
    spec = QualitySpec(
        num_quality_samples=5,
        sigma_grasp_trans_m=0,
        sigma_grasp_rot_rad=0,
        sigma_obj_trans_m=0,
        sigma_obj_rot_rad=0,
        sigma_obj_com_m=0,
        sigma_gripper_width_m=0,
        friction_variance=0,
        torque_scaling_variance=0,
    )
    q = robust_ferrari_canny(
        _box_mesh(), np.zeros((1, 3)), np.array([[1.0, 0, 0]]), 0.05, spec, 0.01, np.random.default_rng(0)
    )
    assert q[0] == pytest.approx(ferrari_canny_l1(**CUBE, friction=0.5), rel=1e-9)


def test_robust_epsilon_reproducible_from_its_seed() -> None:
    spec = QualitySpec()
    centers = np.array([[0, 0, 0], [0, 0.01, 0.005]])
    axes = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    a = robust_ferrari_canny(_box_mesh(), centers, axes, 0.05, spec, 0.01, np.random.default_rng(11))
    b = robust_ferrari_canny(_box_mesh(), centers, axes, 0.05, spec, 0.01, np.random.default_rng(11))
    c = robust_ferrari_canny(_box_mesh(), centers, axes, 0.05, spec, 0.01, np.random.default_rng(12))
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)
    # uncertainty only lowers the centred cube grasp's quality on average
    assert 0 < a[0] < ferrari_canny_l1(**CUBE)


def test_robust_epsilon_zero_when_object_wider_than_the_opening() -> None:
    wide = trimesh.creation.box((0.08, 0.08, 0.08))
    q = robust_ferrari_canny(
        wide, np.zeros((1, 3)), np.array([[1.0, 0, 0]]), 0.05, QualitySpec(), 0.01, np.random.default_rng(0)
    )
    assert q[0] == 0.0


def test_torque_scaling_and_opening_are_perturbed_after_the_earlier_draws() -> None:
    n, spec = 400, QualitySpec(num_quality_samples=10)
    p = sample_perturbations(n, spec, 0.05, np.random.default_rng(5))
    # Variances, as the release yaml passes them: std √10 about 1000, and the opening's std 1e-4 m.
    assert p.torque_scaling.mean() == pytest.approx(1000.0, abs=0.5)
    assert p.torque_scaling.std() == pytest.approx(np.sqrt(10.0), rel=0.05)
    assert p.width.mean() == pytest.approx(0.05, abs=1e-5)
    assert p.width.std() == pytest.approx(1e-4, rel=0.05)
    # Turning them off leaves every earlier draw as it was.
    still = QualitySpec(num_quality_samples=10, torque_scaling_variance=0, sigma_gripper_width_m=0)
    q = sample_perturbations(n, still, 0.05, np.random.default_rng(5))
    for name in ("obj_rot", "obj_trans", "com_offset", "grasp_trans", "grasp_rot", "friction"):
        assert getattr(p, name).tobytes() == getattr(q, name).tobytes()
    assert np.all(q.torque_scaling == 1000.0) and np.all(q.width == 0.05)


def test_a_per_grasp_torque_scaling_is_the_models_for_that_grasp() -> None:
    g = {k: np.asarray(v, dtype=np.float64)[None] for k, v in CUBE.items()}
    model = WrenchModel(torque_scaling=1000.0)
    own, _ = grasp_matrices(
        g["points"], g["normals"], g["jaw_dirs"], g["com"], np.array([0.5]), model, torque_scaling=np.array([1234.0])
    )
    theirs, _ = grasp_matrices(
        g["points"], g["normals"], g["jaw_dirs"], g["com"], np.array([0.5]), WrenchModel(torque_scaling=1234.0)
    )
    np.testing.assert_allclose(own, theirs, rtol=0, atol=0)  # the torsion columns included


def test_the_robust_metric_uses_the_perturbed_opening() -> None:
    # A 4.8 cm cube fits the 5 cm opening; with the opening's std at 2 cm, most samples close from inside it
    # (jaws start within the object: no contact) and the robust ε falls well below the unperturbed one.
    cube = trimesh.creation.box((0.048, 0.048, 0.048))
    still = QualitySpec(
        num_quality_samples=40,
        **{
            f: 0
            for f in (
                "sigma_grasp_trans_m",
                "sigma_grasp_rot_rad",
                "sigma_obj_trans_m",
                "sigma_obj_rot_rad",
                "sigma_obj_com_m",
                "friction_variance",
                "torque_scaling_variance",
                "sigma_gripper_width_m",
            )
        },
    )
    wide = still.model_copy(update={"sigma_gripper_width_m": 0.02})
    args = (cube, np.zeros((1, 3)), np.array([[1.0, 0, 0]]), 0.05)
    fixed = robust_ferrari_canny(*args, still, 0.01, np.random.default_rng(0))[0]
    varied = robust_ferrari_canny(*args, wide, 0.01, np.random.default_rng(0))[0]
    assert fixed > 0 and varied < 0.7 * fixed


def test_dexnets_object_draw_moves_the_surface_by_the_inverse_pose_and_the_com_by_the_pose() -> None:
    # δ(x) = Rᵀx + t moves the mesh and the centre of mass; the surface touched moves by δ⁻¹(x) = R(x − t).
    # Worked by hand for R a quarter turn about z (R e_x = e_y), t = 1 mm along x, z = 1 cm along z.
    R = Rotation.from_rotvec([0.0, 0.0, np.pi / 2]).as_matrix()[None, None]
    t = np.array([[[0.001, 0.0, 0.0]]])
    z = np.array([[[0.0, 0.0, 0.01]]])
    surface, com = dexnet_object_draw(R, t, z)
    np.testing.assert_allclose(surface[0, 0], [0.0, -0.001, 0.0], atol=1e-15)  # −R t
    # the centre of mass δ(z) = (0.001, 0, 0.01) seen from the surface: R⁻¹(δ(z) − (−R t)) = Rᵀδ(z) + t
    np.testing.assert_allclose(com[0, 0], [0.001, -0.001, 0.01], atol=1e-15)
    # without rotation the centre of mass sits at z + 2t from the surface: the two moves add
    surface, com = dexnet_object_draw(np.eye(3)[None, None], t, z)
    np.testing.assert_allclose(surface[0, 0], -t[0, 0], atol=0)
    np.testing.assert_allclose(com[0, 0], z[0, 0] + 2 * t[0, 0], atol=1e-15)


def test_the_object_draws_are_shared_and_cycled_like_dexnets_preallocated_samples() -> None:
    n, s = 30, 25
    shared = sample_perturbations(n, QualitySpec(num_quality_samples=s), 0.05, np.random.default_rng(6))
    for name in ("obj_rot", "obj_trans", "com_offset"):
        draws = getattr(shared, name)
        assert np.array_equal(draws, np.broadcast_to(draws[:1], draws.shape))  # one set for every grasp
        np.testing.assert_array_equal(draws[:, 10:20], draws[:, :10])  # sample j uses draw j mod 10
        np.testing.assert_array_equal(draws[:, 20:], draws[:, :5])
        assert len({draws[0, j].tobytes() for j in range(10)}) == 10
    # the grasp's own draws stay one per grasp and sample
    assert len({shared.grasp_trans[i, 0].tobytes() for i in range(n)}) == n
    each = QualitySpec(num_quality_samples=s, obj_prealloc_samples=0)
    fresh = sample_perturbations(n, each, 0.05, np.random.default_rng(6))
    assert len({fresh.obj_trans[i, j].tobytes() for i in range(n) for j in range(s)}) == n * s


def test_the_earlier_robust_metric_draws_as_it_did() -> None:
    # 'rigid' with fresh draws is the metric before the two fields: the object draws are the first draws, and
    # nothing is derived from them.
    spec = QualitySpec(num_quality_samples=4, object_perturbation="rigid", obj_prealloc_samples=0)
    p = sample_perturbations(3, spec, 0.05, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    np.testing.assert_array_equal(
        p.obj_rot, Rotation.from_rotvec(rng.normal(0.0, 0.01, size=(12, 3))).as_matrix().reshape(3, 4, 3, 3)
    )
    np.testing.assert_array_equal(p.obj_trans, rng.normal(0.0, 0.005, size=(3, 4, 3)))
    np.testing.assert_array_equal(p.com_offset, rng.normal(0.0, 0.01, size=(3, 4, 3)))
