"""Grasp planning: the antipodal image sampler, the image → 3-D map, the candidates' grasp images, greedy and CEM, the
GQ-CNN as a quality function, and `factory plan`; checked against values derived from the geometry of the inputs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from factory.cli import cli
from factory.core.errors import EXIT_BAD_INPUT, EXIT_NOT_FOUND
from factory.core.gripper_spec import GripperSpec
from factory.core.spec import NoiseSpec, PatchSpec
from factory.training import run_files as rf
from factory.training.checkpoint import save_checkpoint
from factory.training.spec import default_train_spec
from workers.images.camera import Camera, look_at_poses, shifted_intrinsics
from workers.images.patches import grasp_images
from workers.images.projection import project_grasps
from workers.learning.gqcnn import GQCNN
from workers.learning.precision import native_bf16
from workers.planning.candidates import candidate_inputs
from workers.planning.image_sampler import (
    ImageGraspCandidates,
    SamplerParams,
    find_edges,
    image_grasp_distance,
    pair_friction_angles,
    sample_image_grasps,
    window_depth,
)
from workers.planning.mapping import camera_grasp_poses, table_normal_in_camera
from workers.planning.policies import (
    CEMParams,
    GQCNNQuality,
    cross_entropy_method,
    from_grasp_vectors,
    grasp_vectors,
    greedy,
    plan_cem,
    plan_greedy,
)

F = 525.0
TABLE_M, TOP_M = 0.70, 0.66
# A 20 × 60 px box seen from above: columns 90..109, rows 70..129. At 0.66 m the 5 cm opening is 39.8 px, so the
# box can only be grasped across its width, between the edges at columns 90 and 109.
BOX_ROWS, BOX_COLS = (70, 130), (90, 110)


def box_scene(size: int = 200) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth (size, size) metres of the box on the table, its mask, and intrinsics with the centre at the middle."""
    depth = np.full((size, size), TABLE_M)
    depth[slice(*BOX_ROWS), slice(*BOX_COLS)] = TOP_M
    mask = depth < TABLE_M
    K = np.array([[F, 0.0, (size - 1) / 2], [0.0, F, (size - 1) / 2], [0.0, 0.0, 1.0]])
    return depth, mask, K


def box_params(**overrides) -> SamplerParams:
    """The replication settings with the border margin of a 200-px image (45 px would still fit the box)."""
    return SamplerParams(**{"min_dist_from_boundary_px": 20, **overrides})


def depth_preferring_model(pose_mean: float = 0.68, pose_std: float = 0.01) -> GQCNN:
    """A GQ-CNN with fixed weights whose p(robust) is sigmoid(relu(−z)), z the normalised grasp depth: it ignores
    the image and prefers shallow grasps. All weights are 0 except pc1[0, 0] = −1, fc4_pose[0, 0] = 1, fc5[1, 0] = 1,
    so pc1₀ = relu(−z), fc4₀ = relu(pc1₀), logits = (0, fc4₀)."""
    model = GQCNN()
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        model.pc1.weight[0, 0] = -1.0
        model.fc4_pose.weight[0, 0] = 1.0
        model.fc5.weight[1, 0] = 1.0
    model.set_normalization(0.7, 0.03, np.array([pose_mean]), np.array([pose_std]))
    return model.eval()


def expected_quality(depth: np.ndarray, pose_mean: float = 0.68, pose_std: float = 0.01) -> np.ndarray:
    r = np.maximum(-(np.asarray(depth) - pose_mean) / pose_std, 0.0)
    return 1.0 / (1.0 + np.exp(-r))


def write_fixed_run(root: Path) -> Path:
    """A run folder holding :func:`depth_preferring_model` as its best checkpoint; its dataset is gone, its record
    keeps the default patch and gripper (as a run on an import records them) and Dex-Net's noise model as its
    training images' (added in training)."""
    run = root / "run"
    (run / rf.CHECKPOINTS).mkdir(parents=True)
    record = {
        "format_version": rf.FORMAT_VERSION,
        "spec": default_train_spec(name="fixed").model_dump(mode="json"),
        "dataset": {
            "path": str(root / "no-dataset"),
            "version_id": "fixed",
            "split": "image_wise",
            "train": 1,
            "val": 1,
            "threshold": 0.002,
        },
        # The model's own (depth_preferring_model): a record train.json would hold for it.
        "normalization": {"im_mean": 0.7, "im_std": 0.03, "pose_mean": [0.68], "pose_std": [0.01]},
        "planning": {
            "patch": PatchSpec().model_dump(mode="json"),
            "gripper": GripperSpec().model_dump(mode="json"),
            "camera": {"radius_m": [0.65, 0.75], "focal_px": [520, 530]},
        },
        "images_noise": {"model": NoiseSpec().model_dump(mode="json"), "added": "training"},
    }
    (run / rf.TRAIN_FILE).write_text(json.dumps(record))
    save_checkpoint(rf.best_checkpoint(run), depth_preferring_model(), {"variant": "2017", "step": 0})
    return run


def test_a_run_keeps_the_patch_and_gripper_it_learned_and_plans_without_its_dataset(tiny_dataset, tmp_path):
    from factory.core.spec import parse_spec
    from factory.datasets.dataset import Dataset
    from factory.planning.model import load_planner, planning_specs
    from factory.training.record import planning_geometry

    job = parse_spec(Dataset(tiny_dataset).meta["config"])
    geometry = planning_geometry(Dataset(tiny_dataset))
    assert geometry["patch"] == job.patch.model_dump(mode="json")
    assert geometry["source"] == "the dataset's job (patch, gripper)"
    assert geometry["gripper"] == job.gripper.model_dump(mode="json")
    run = write_fixed_run(tmp_path)  # its dataset path does not exist
    record = json.loads((run / rf.TRAIN_FILE).read_text())
    record["planning"]["patch"]["crop_px"] = 64
    (run / rf.TRAIN_FILE).write_text(json.dumps(record))
    assert load_planner(run).patch.crop_px == 64  # what the run recorded, not a default
    del record["planning"]  # a run from before the record: only its dataset can say, and it is gone
    with pytest.raises(rf.RunError, match="records no patch and gripper .* cannot be read"):
        planning_specs(run, record)
    record["dataset"] = {"path": str(tiny_dataset), "version_id": "0123456789abcdef"}
    with pytest.raises(rf.RunError, match="not the 0123456789abcdef the run trained on"):
        planning_specs(run, record)
    record["dataset"]["version_id"] = Dataset(tiny_dataset).version
    assert planning_specs(run, record) == (job.patch, job.gripper)


# -- the sampler -----------------------------------------------------------------------------------------------


def test_friction_schedule_is_supplement_algorithm_1():
    assert np.allclose(SamplerParams().friction_schedule(), [0.4, 0.6, 0.8, 1.0])


def test_pair_friction_angle_is_the_widest_of_the_three_cone_tests():
    edges = np.array([[10, 0], [10, 20], [10, 60]])
    tilt = math.radians(30)
    # Edge 0 faces −column (outward, away from edge 1), edge 1 faces +column, rotated by 30° towards +row.
    normals = np.array([[0.0, -1.0], [math.sin(tilt), math.cos(tilt)], [0.0, 1.0]])
    i, j, needed = pair_friction_angles(edges, normals, max_width_px=25.0)
    assert (i.tolist(), j.tolist()) == ([0], [1])  # edge 2 is 40 and 60 px away
    # n0·n1 = −cos 30°, so the opposition test needs 30°; the contact angles are 0° and 30°.
    assert needed[0] == pytest.approx(tilt, abs=1e-12)


def test_image_distance_ignores_the_jaw_direction():
    c = np.array([5.0, 5.0])
    assert image_grasp_distance(c, 0.3, c, 0.3 + math.pi, 5.0) == pytest.approx(0.0, abs=1e-7)
    assert image_grasp_distance(c, 0.0, c + [3.0, 4.0], math.pi / 4, 2.0) == pytest.approx(5.0 + 2.0 * math.pi / 4)


def test_sampler_finds_the_pair_across_the_box():
    depth, mask, K = box_scene()
    params = box_params()
    found = sample_image_grasps(depth, K, params, np.random.default_rng(0))
    assert 0 < len(found) <= params.num_samples
    left, right = sorted(found.contacts_rc[:, :, 1].min(axis=1)), sorted(found.contacts_rc[:, :, 1].max(axis=1))
    # Edges lie within the smoothing/downsampling band (±4 px) of the box's sides at columns 89.5 and 109.5.
    assert min(left) >= 86 and max(left) <= 93 and min(right) >= 106 and max(right) <= 113
    rows = found.contacts_rc[:, :, 0]
    assert rows.min() >= BOX_ROWS[0] - 4 and rows.max() <= BOX_ROWS[1] + 3
    # Across the width: the jaw axis is within the widest cone (µ = 1, 45°) of the column axis.
    assert np.all(np.abs(np.cos(found.angle)) >= math.cos(math.radians(45)) - 1e-9)
    # Centres midway between the sides; one depth per pair, drawn 0.5-4 cm below the top (gqcnn's replication yaml).
    assert np.all(np.abs(found.center_rc[:, 1] - 99.5) <= 4)
    assert np.all((found.depth >= TOP_M + 0.005) & (found.depth <= TOP_M + 0.04))
    assert len(np.unique(np.column_stack([found.center_rc, found.angle]), axis=0)) == len(found)
    assert np.ptp(found.depth) > 0.02  # spread over the range, not stepped at its top
    assert np.all(np.diff(found.friction) >= 0)  # accepted µ by µ


def test_the_depth_range_starts_at_the_nearest_surface_of_the_window():
    """gqcnn's window: rows and columns centre − 1 and centre; a hole anywhere in it means no depth."""
    depth = np.arange(1.0, 26.0).reshape(5, 5)
    depth[0, 0] = 0.0
    depth[3, 4] = np.nan
    centers = np.array([[2, 2], [1, 1], [4, 4], [3, 1]])
    assert window_depth(depth, centers, 1).tolist() == [7.0, 0.0, 0.0, 11.0]
    assert window_depth(depth, centers[:1], 2).tolist() == [0.0]  # rows 0-3, columns 0-3 hold the hole
    assert window_depth(depth, centers[:0], 1).shape == (0,)  # no centre: no depth, not an error


def test_an_image_where_no_pair_passes_gives_no_candidates():
    """The box's only antipodal pairs are centred at rows 70-129, which a 101-px border margin of a 200-px image
    excludes: the sampler offers nothing (a benchmark trial then has no candidates) rather than failing."""
    depth, mask, K = box_scene()
    found = sample_image_grasps(depth, K, box_params(min_dist_from_boundary_px=101), np.random.default_rng(0), mask)
    assert len(found) == 0 and found.center_rc.shape == (0, 2)


def test_sampler_keeps_grasps_apart_and_is_seeded():
    depth, _, K = box_scene()
    params = box_params()
    a = sample_image_grasps(depth, K, params, np.random.default_rng(7))
    b = sample_image_grasps(depth, K, params, np.random.default_rng(7))
    assert np.array_equal(a.center_rc, b.center_rc) and np.array_equal(a.depth, b.depth)
    pairs = np.unique(np.column_stack([a.center_rc, a.angle]), axis=0)
    gap = image_grasp_distance(pairs[:, None, :2], pairs[:, None, 2], pairs[None, :, :2], pairs[None, :, 2], 5.0)
    np.fill_diagonal(gap, np.inf)
    assert gap.min() > params.min_grasp_dist


def test_edges_within_a_mask_are_those_of_the_whole_image():
    """With a mask only its bounding box is filtered; the edges and normals are those the whole image has there."""
    depth, mask, _ = box_scene()
    depth = depth + np.random.default_rng(0).normal(0.0, 0.001, depth.shape)
    params = box_params()
    edges, normals = find_edges(depth, params, mask)
    full, full_normals = find_edges(depth, params)
    on_mask = mask[full[:, 0], full[:, 1]]
    assert len(edges) > 20 and np.array_equal(edges, full[on_mask]) and np.array_equal(normals, full_normals[on_mask])


def test_segmask_drops_edges_off_the_object():
    depth, mask, K = box_scene()
    depth[20:40, 150:170] = TOP_M  # a second box, not in the mask
    found = sample_image_grasps(depth, K, box_params(), np.random.default_rng(0), segmask=mask)
    assert len(found) and np.all(found.contacts_rc[:, :, 1] < 120)
    assert not sample_image_grasps(np.zeros((50, 50)), K, box_params(), np.random.default_rng(0)).depth.size


# -- image → 3-D ---------------------------------------------------------------------------------------------


def tilted_camera(size: int = 200) -> Camera:
    T = look_at_poses(np.array([0.7]), np.array([0.4]), np.array([0.15]), np.array([0.0]), np.zeros((1, 2)))[0]
    return Camera(T, shifted_intrinsics(F, (size - 1) / 2, (size - 1) / 2, T), size, size)


def test_mapping_round_trips_a_table_aligned_grasp():
    camera = tilted_camera()
    K = camera.K
    # A grasp centre on the ray of pixel (row 93, col 112) at camera depth 0.66 m, jaw axis in the table plane.
    z = 0.66
    center_cam = z * np.linalg.inv(K) @ np.array([112.0, 93.0, 1.0])
    center_table = camera.T_table_camera[:3, :3] @ center_cam + camera.T_table_camera[:3, 3]
    jaw = np.array([math.cos(1.1), math.sin(1.1), 0.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = [0, 0, -1], jaw, np.cross([0, 0, -1], jaw), center_table
    seen = project_grasps(T[None], camera, 0.05)
    assert seen.center_rc[0].tolist() == [93, 112] and seen.depth[0] == pytest.approx(z)
    back = camera_grasp_poses(seen.center_rc, seen.angle, seen.depth, K, table_normal_in_camera(camera.T_table_camera))
    back_table = camera.T_table_camera @ back[0]
    assert np.allclose(back_table[:3, 3], center_table, atol=1e-12)
    assert np.allclose(back_table[:3, 1], jaw, atol=1e-12)  # same direction, not only the same line
    assert np.allclose(back_table[:3, 0], [0, 0, -1], atol=1e-12)  # approach down the table normal
    assert np.linalg.det(back_table[:3, :3]) == pytest.approx(1.0)


def test_planar_mapping_puts_the_axis_across_the_optical_axis():
    K = np.array([[500.0, 0, 100], [0, 500.0, 80], [0, 0, 1]])
    T = camera_grasp_poses(np.array([[80, 150]]), np.array([math.pi / 2]), np.array([0.5]), K)[0]
    assert np.allclose(T[:3, 3], [0.05, 0.0, 0.5])  # (150 − 100) · 0.5 / 500
    assert np.allclose(T[:3, 1], [0, 1, 0]) and np.allclose(T[:3, 0], [0, 0, 1])
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


# -- grasp images and quality ----------------------------------------------------------------------------------


def test_candidate_images_are_the_generation_transform():
    depth, mask, _ = box_scene()
    centers, angles = np.array([[100, 99], [90, 101]]), np.array([0.0, 2.5])
    images, poses = candidate_inputs(depth, centers, angles, np.array([0.67, 0.68]), PatchSpec())
    expected, _ = grasp_images(depth.astype(np.float32), mask, centers, angles, 96, 32)
    assert images.shape == (2, 1, 32, 32) and np.array_equal(images[:, 0], expected[..., 0])
    assert np.allclose(poses[:, 0], [0.67, 0.68])


def test_gqcnn_quality_matches_the_fixed_weights():
    depth, _, K = box_scene()
    found = sample_image_grasps(depth, K, box_params(num_samples=40), np.random.default_rng(0))
    scorer = GQCNNQuality(depth_preferring_model(), torch.device("cpu"), PatchSpec(), batch_size=7, bf16=False)
    scorer.set_image(depth)
    q = scorer(found.center_rc, found.angle, found.depth)
    assert np.allclose(q, expected_quality(found.depth), atol=1e-6)
    choice = plan_greedy(found, q)
    assert choice is not None and choice.index == int(np.argmin(found.depth)) and choice.depth == found.depth.min()
    fast = GQCNNQuality(depth_preferring_model(), torch.device("cpu"), PatchSpec(), bf16=True)
    fast.set_image(depth)
    # bf16 keeps 8 bits of mantissa: the normalised depth (a few units) is off by about 1 %, p by less.
    assert np.allclose(fast(found.center_rc, found.angle, found.depth), q, atol=0.02)


def test_gqcnn_quality_bf16_scores_a_converted_copy():
    model = depth_preferring_model()
    fast = GQCNNQuality(model, torch.device("cpu"), PatchSpec(), bf16=True)
    assert fast.model is not model and fast.model.fc3.weight.dtype == torch.bfloat16
    assert fast.model.conv1_2.weight.is_contiguous(memory_format=torch.channels_last)
    # The caller's model is untouched: float32, NCHW (factory evaluate and the fp32 scorer use it as it was).
    assert all(p.dtype == torch.float32 for p in model.parameters()) and model.conv1_2.weight.is_contiguous()
    plain = GQCNNQuality(model, torch.device("cpu"), PatchSpec(), bf16=False)
    assert plain.model is model and not plain.bf16 and plain.batch_size == 64
    # The default follows the CPU: bf16 where it computes bf16 natively (AMX, AVX512_BF16), float32 elsewhere.
    assert GQCNNQuality(model, torch.device("cpu"), PatchSpec()).bf16 == native_bf16()


# -- policies -------------------------------------------------------------------------------------------------


def test_greedy_picks_the_first_maximum():
    assert greedy(np.array([0.1, 0.9, 0.3, 0.9])) == 1
    assert greedy(np.zeros(0)) == -1


def test_grasp_vectors_round_trip():
    centers, angles, depths = np.array([[40, 60], [10, 15]]), np.array([0.2, 5.9]), np.array([0.6, 0.7])
    c, a, d = from_grasp_vectors(grasp_vectors(centers, angles, depths, 500.0, 0.05))
    assert np.allclose(c, centers) and np.allclose(a, angles) and np.allclose(d, depths)


def test_cem_converges_to_the_known_maximum():
    peak = np.array([1.2, -0.7])

    def score(x: np.ndarray) -> np.ndarray:
        return np.exp(-np.sum((x - peak) ** 2, axis=1) / (2 * 0.3**2))

    rng = np.random.default_rng(3)
    seeds = rng.uniform(-3, 3, size=(400, 2))
    result = cross_entropy_method(seeds, score, CEMParams(), rng)
    assert result.evaluated == 250 + 3 * 50
    assert np.linalg.norm(result.best - peak) < 0.15
    # Each refit keeps the best quarter, so the draws gather round the peak (gqcnn's mixtures stay close to their
    # elites: reg_covar 0.01 in z-scored units).
    assert result.score == pytest.approx(float(score(result.best[None])[0]))


@pytest.mark.parametrize("count", [1, 2, 3, 4])
def test_cem_from_a_handful_of_seeds_plans_without_a_crash(count):
    """One accepted pair gives 4 candidates: a quarter of them is one elite, too few for a mixture."""
    rng = np.random.default_rng(count)
    seeds = rng.uniform(-1, 1, size=(count, 2))

    def score(x: np.ndarray) -> np.ndarray:
        return -np.sum(x**2, axis=1)

    result = cross_entropy_method(seeds, score, CEMParams(), rng)
    assert np.isfinite(result.score)
    if count == 1:  # nothing to refine: the seed itself
        assert np.array_equal(result.best, seeds[0]) and result.evaluated == 1
    else:
        assert result.evaluated == count + 3 * 50


def test_cem_draws_only_on_the_mask_and_replaces_draws_off_it():
    """Mixture draws off the object's mask are drawn again, never scored: the chosen grasp is centred on the object
    even where the quality function would prefer the table next to it."""
    h, w = 60, 80
    mask = np.zeros((h, w), dtype=bool)
    mask[20:40, 20:40] = True
    scored: list[np.ndarray] = []

    def quality(rc: np.ndarray, angle: np.ndarray, depth: np.ndarray) -> np.ndarray:
        scored.append(rc.copy())
        return rc[:, 1].astype(np.float64)  # better ever further right: off the object, on the table

    rng = np.random.default_rng(4)
    rows, cols = rng.integers(20, 40, size=30), rng.integers(20, 40, size=30)
    cols[0] = 60  # a seed whose centre is off the object (the gap of a U, say): scored as the sampler made it
    seeds = ImageGraspCandidates(
        center_rc=np.stack([rows, cols], axis=1),
        angle=rng.uniform(0, np.pi, 30),
        depth=np.full(30, 0.6),
        contacts_rc=np.zeros((30, 2, 2), dtype=np.int64),
        friction=np.full(30, 0.5),
    )
    grasp = plan_cem(seeds, quality, (h, w), 500.0, 0.05, CEMParams(), np.random.default_rng(5), mask)
    assert grasp is not None and mask[grasp.center_rc[0], grasp.center_rc[1]]
    assert len(scored[0]) == 30 and scored[0][0].tolist() == [rows[0], 60]  # every seed scored, as gqcnn does
    drawn = np.concatenate(scored[1:])
    assert mask[drawn[:, 0], drawn[:, 1]].all()  # no draw off the mask was ever scored
    assert len(scored) == 4 and all(len(d) >= 50 for d in scored[1:])  # each iteration kept at least 50
    assert grasp.evaluated == 30 + sum(len(d) for d in scored[1:]) <= 30 + 3 * 100  # at most 100 draws each
    assert grasp.center_rc[1] >= 35  # it climbed to the mask's right edge


# -- factory plan ----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_plan_command_returns_the_grasp_and_a_picture(tmp_path):
    run = write_fixed_run(tmp_path)
    depth, mask, K = box_scene()
    np.save(tmp_path / "depth.npy", depth)
    np.save(tmp_path / "mask.npy", mask)
    (tmp_path / "camera.json").write_text(json.dumps({"fx": F, "fy": F, "cx": K[0, 2], "cy": K[1, 2]}))
    args = ["plan", str(run), "--depth", str(tmp_path / "depth.npy"), "--intrinsics", str(tmp_path / "camera.json")]
    args += ["--candidates", "40", "--precision", "fp32"]  # the expected quality is float32's, on any CPU
    out = CliRunner().invoke(cli, [*args, "--segmask", str(tmp_path / "mask.npy"), "--device", "cpu", "--json"])
    assert out.exit_code == 0, out.output
    result = json.loads(out.output)
    g = result["grasp"]
    assert result["candidates"] > 0 and Path(result["png"]).is_file()
    # The fixed network prefers shallow grasps: the shallowest of the drawn depths, within the sampler's range.
    assert TOP_M + 0.005 <= g["depth_m"] <= TOP_M + 0.04
    assert g["predicted_quality"] == pytest.approx(float(expected_quality(g["depth_m"])), abs=1e-6)
    row, col = g["center_rc"]
    assert BOX_ROWS[0] <= row < BOX_ROWS[1] and abs(col - 99.5) <= 4
    x, y, z = g["center_camera_m"]
    assert z == pytest.approx(g["depth_m"]) and x == pytest.approx((col - K[0, 2]) * z / F)
    cem = CliRunner().invoke(cli, [*args, "--policy", "cem", "--device", "cpu", "--png", str(tmp_path / "c.png")])
    assert cem.exit_code == 0, cem.output
    assert "predicted quality" in cem.output and (tmp_path / "c.png").is_file()


def test_plan_command_refuses_bad_inputs(tmp_path):
    run = write_fixed_run(tmp_path)
    np.save(tmp_path / "depth.npy", np.full((50, 50), 0.7))
    (tmp_path / "bad.json").write_text(json.dumps({"fx": -1, "fy": 500, "cx": 25, "cy": 25}))
    base = ["plan", str(run), "--depth", str(tmp_path / "depth.npy"), "--device", "cpu"]
    bad = CliRunner().invoke(cli, [*base, "--intrinsics", str(tmp_path / "bad.json")])
    assert bad.exit_code == EXIT_BAD_INPUT and "fx and fy must be positive" in bad.output
    missing = CliRunner().invoke(cli, [*base, "--intrinsics", str(tmp_path / "none.json")])
    assert missing.exit_code == EXIT_NOT_FOUND and "none.json" in missing.output
    # A depth image in millimetres is refused with the reason, not planned on as a scene 700 m away.
    np.save(tmp_path / "mm.npy", np.full((50, 50), 700.0))
    (tmp_path / "ok.json").write_text(json.dumps({"fx": 500, "fy": 500, "cx": 25, "cy": 25}))
    mm = ["plan", str(run), "--depth", str(tmp_path / "mm.npy"), "--intrinsics", str(tmp_path / "ok.json")]
    refused = CliRunner().invoke(cli, [*mm, "--device", "cpu"])
    assert refused.exit_code == EXIT_BAD_INPUT and "median depth is 700" in refused.output
    assert "millimetres" in refused.output


def test_plan_warns_when_the_camera_is_unlike_the_training_camera(tmp_path):
    run = write_fixed_run(tmp_path)
    (tmp_path / "camera.json").write_text(json.dumps({"fx": 525, "fy": 525, "cx": 25, "cy": 25}))
    (tmp_path / "wide.json").write_text(json.dumps({"fx": 250, "fy": 250, "cx": 25, "cy": 25}))
    for name, depth in (("near.npy", 0.7), ("far.npy", 2.0)):
        np.save(tmp_path / name, np.full((50, 50), depth))

    def plan(depth: str, intrinsics: str):
        args = ["plan", str(run), "--depth", str(tmp_path / depth), "--intrinsics", str(tmp_path / intrinsics)]
        return CliRunner().invoke(cli, [*args, "--device", "cpu", "--candidates", "10", "--json"])

    same = plan("near.npy", "camera.json")
    assert same.exit_code == 0 and "warning" not in same.stderr
    far = plan("far.npy", "camera.json")
    assert far.exit_code == 0 and "median depth is 2.00 m" in far.stderr and "0.65 to 0.75 m" in far.stderr
    assert len(json.loads(far.stdout)["warnings"]) == 1
    wide = plan("near.npy", "wide.json")
    assert "focal length is 250 px" in wide.stderr and "look smaller" in wide.stderr


def test_autolab_intrinsics_and_gqcnn_depth_files_are_read_as_they_are(tmp_path):
    """gqcnn's calibration file (autolab_core CameraIntrinsics: _fx ..., with the image size) and its (H, W, 1)
    float32 depth .npy, written as those tools write them."""
    from factory.planning.plan import PlanInputError, read_depth, read_intrinsics

    intr = {"_cy": 239.5, "_cx": 319.5, "_fy": 525.0, "_height": 480, "_fx": 525.0, "_width": 640, "_skew": 0.0}
    (tmp_path / "primesense.intr").write_text(json.dumps({**intr, "_K": 0, "_frame": "primesense_overhead"}))
    depth = np.full((480, 640, 1), 0.73, dtype=np.float32)
    np.save(tmp_path / "depth_0.npy", depth)
    assert read_depth(tmp_path / "depth_0.npy").shape == (480, 640)
    K = read_intrinsics(tmp_path / "primesense.intr", (480, 640))
    assert K.tolist() == [[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]]
    with pytest.raises(PlanInputError, match="intrinsics are of a 640×480 image, the depth image is 320×240"):
        read_intrinsics(tmp_path / "primesense.intr", (240, 320))


def test_a_depth_file_whose_header_claims_a_huge_array_is_refused_before_it_is_read(tmp_path):
    """A .npy header claiming (100000, 100000) float32 (37 GiB) over a few bytes of data: refused from the header,
    naming the file and the declared size, with nothing allocated."""
    from factory.planning.plan import PlanInputError, read_depth

    path = tmp_path / "huge.npy"
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False, "shape": (100_000, 100_000)})
        f.write(b"\0" * 64)
    with pytest.raises(PlanInputError, match=r"huge.npy.*header declares float32 \(100000, 100000\), 38,147 MiB"):
        read_depth(path)
