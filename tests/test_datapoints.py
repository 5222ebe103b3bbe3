"""Datapoints of one stable pose: patches agree with the render, rotate with the world, reproduce from the seed."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from factory.core.spec import parse_spec
from workers.grasps.analysis import analyse_object
from workers.images.datapoints import field_specs, pose_datapoints
from workers.images.rendering import EmbreeRenderer, make_renderer

SPEC = parse_spec(
    {
        "name": "t",
        "seed": 0,
        "camera": {"images_per_stable_pose": 4, "polar_rad": [0.0, 0.0], "object_offset_m": [0.0, 0.0]},
        "grasps": {"target_num_grasps": 40},
    }
)


@pytest.fixture(scope="module")
def analysis():
    box = trimesh.creation.box((0.03, 0.045, 0.07))
    return box, analyse_object(box, SPEC, np.random.default_rng(0))


def _pose_with_most_aligned(a) -> int:
    return int(np.argmax([p.aligned.sum() for p in a.per_pose]))


def test_fields_shapes_and_metric_products(analysis) -> None:
    mesh, a = analysis
    k = _pose_with_most_aligned(a)
    r = EmbreeRenderer(600, 600, 0.05, 100.0)
    r.set_object(mesh, a.poses.transforms[k])
    d = pose_datapoints(a, k, 7, SPEC, r, np.random.default_rng(1))
    n = len(d)
    assert n == 4 * a.per_pose[k].aligned.sum()  # every aligned grasp is seen in every view
    for name, (dtype, shape) in field_specs(32).items():
        assert d.arrays[name].dtype == dtype and d.arrays[name].shape == (n, *shape), name
    g = d.arrays["grasp_ids"]
    cf = a.per_pose[k].collision_free[g]
    np.testing.assert_array_equal(d.arrays["collision_free"], cf)
    np.testing.assert_allclose(d.arrays["robust_ferrari_canny"], cf * a.robust_ferrari_canny[g].astype(np.float32))
    assert (d.arrays["obj_labels"] == 7).all() and (d.arrays["pose_labels"] == k).all()
    assert sorted(set(d.arrays["image_labels"])) == [0, 1, 2, 3]
    # camera intrinsics row: fx = fy in [520, 530], principal point as sampled
    intr = d.arrays["camera_intrs"]
    assert (intr[:, 0] == intr[:, 1]).all() and intr[:, 0].min() >= 520 and intr[:, 0].max() <= 530


def test_patch_centre_equals_rendered_depth_at_the_grasp(analysis) -> None:
    mesh, a = analysis
    k = _pose_with_most_aligned(a)
    r = EmbreeRenderer(600, 600, 0.05, 100.0)
    r.set_object(mesh, a.poses.transforms[k])
    d = pose_datapoints(a, k, 0, SPEC, r, np.random.default_rng(2), keep_renders=True)
    hp = d.arrays["hand_poses"]
    checked = 0
    for i in range(len(d)):
        v, u = int(hp[i, 0]), int(hp[i, 1])
        render = d.renders_depth[d.arrays["image_labels"][i]]
        window = render[v - 3 : v + 4, u - 3 : u + 4]
        if np.ptp(window) > 1e-4:  # near an edge the 5×5 average differs from the centre pixel
            continue
        assert d.arrays["depth_ims_tf_table"][i, 16, 16, 0] == pytest.approx(render[v, u], abs=1e-5)
        # the stored grasp depth is the grasp centre, inside the object: deeper than the surface seen
        assert hp[i, 2] > render[v, u]
        checked += 1
    assert checked > 10


def test_rotating_the_world_rotates_the_grasp_images(analysis) -> None:
    mesh, a = analysis
    k = _pose_with_most_aligned(a)
    theta = 0.4
    rot = trimesh.transformations.rotation_matrix(theta, [0, 0, 1])
    r = EmbreeRenderer(600, 600, 0.05, 100.0)
    r.set_object(mesh, a.poses.transforms[k])
    d0 = pose_datapoints(a, k, 0, SPEC, r, np.random.default_rng(3))
    # the same grasps on the object turned by θ about the table normal
    turned = type(a.per_pose[k])(
        aligned=a.per_pose[k].aligned,
        collision_free=a.per_pose[k].collision_free,
        approach_angles=a.per_pose[k].approach_angles,
        psi=a.per_pose[k].psi,
        T_table_grasp=rot[None] @ a.per_pose[k].T_table_grasp,
    )
    a_turned = type(a)(**{**a.__dict__, "per_pose": tuple(turned if i == k else p for i, p in enumerate(a.per_pose))})
    r.set_object(mesh, rot @ a.poses.transforms[k])
    d1 = pose_datapoints(a_turned, k, 0, SPEC, r, np.random.default_rng(3))
    # Looking straight down at azimuth 0, image u runs along table +y and v along table +x: a turn by θ
    # from +x towards +y moves every direction from +v towards +u, so each grasp angle (from +u towards +v)
    # loses θ, and the image content turns with it.
    dangle = np.mod(d1.arrays["hand_poses"][:, 3] - d0.arrays["hand_poses"][:, 3] + np.pi, 2 * np.pi) - np.pi
    np.testing.assert_allclose(dangle, -theta, atol=1e-5)
    diff = np.abs(d1.arrays["depth_ims_tf_table"] - d0.arrays["depth_ims_tf_table"])
    assert np.median(diff) < 1e-5 and diff.mean() < 1e-3


def test_reproducible_from_the_seed_with_either_backend(analysis) -> None:
    mesh, a = analysis
    k = _pose_with_most_aligned(a)
    for backend in ("embree", "osmesa"):
        r = make_renderer(backend, 600, 600, 0.05, 100.0)
        r.set_object(mesh, a.poses.transforms[k])
        x = pose_datapoints(a, k, 0, SPEC, r, np.random.default_rng(9))
        y = pose_datapoints(a, k, 0, SPEC, r, np.random.default_rng(9))
        # keeping the renders renders and cuts from whole frames instead of the crops' windows: same bytes
        z = pose_datapoints(a, k, 0, SPEC, r, np.random.default_rng(9), keep_renders=True)
        for name in x.arrays:
            assert x.arrays[name].tobytes() == y.arrays[name].tobytes(), (backend, name)
            assert x.arrays[name].tobytes() == z.arrays[name].tobytes(), (backend, name)
        r.close()


def test_noise_at_generation_is_opt_in_and_seeded(analysis) -> None:
    mesh, a = analysis
    k = _pose_with_most_aligned(a)
    noisy_spec = SPEC.model_copy(update={"noise": SPEC.noise.model_copy(update={"at_generation": True})})
    r = EmbreeRenderer(600, 600, 0.05, 100.0)
    r.set_object(mesh, a.poses.transforms[k])
    clean = pose_datapoints(a, k, 0, SPEC, r, np.random.default_rng(4)).arrays["depth_ims_tf_table"]
    noisy = pose_datapoints(a, k, 0, noisy_spec, r, np.random.default_rng(4)).arrays["depth_ims_tf_table"]
    again = pose_datapoints(a, k, 0, noisy_spec, r, np.random.default_rng(4)).arrays["depth_ims_tf_table"]
    assert noisy.tobytes() == again.tobytes() and not np.array_equal(noisy, clean)
    assert ((clean == 0) == (noisy == 0)).all()  # nothing where nothing was seen
    ratio = noisy[clean > 0] / clean[clean > 0]
    assert abs(np.median(ratio) - 1.0) < 0.1  # a multiplicative factor near 1 (Gamma mean 1), plus small noise
