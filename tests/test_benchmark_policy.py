"""`factory benchmark`: policies scored with the factory's own label on held-out objects, the statistics, the scene
noise, reproducibility and the command; checked against the generation's labels, textbook intervals and the
properties any correct benchmark has (the oracle is never beaten from the same candidates)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from test_planning import depth_preferring_model, expected_quality, write_fixed_run

from factory.cli import cli
from factory.core.errors import EXIT_REFUSED, CorruptDataError, NotFound
from factory.core.formats import DamagedRecord, ObjectManifest, dump, read_file, write_record
from factory.core.gripper_spec import GripperSpec
from factory.core.layout import OBJECTS_DIR, record_paths
from factory.core.run_records import POLICY_NAMES, BenchmarkRecord, CandidateFigures, PolicyFigures
from factory.core.spec import NoiseSpec, PatchSpec, parse_spec
from factory.core.storage import OutputStore
from factory.generation.objects import object_sources, prepare_object
from factory.generation.records import encode_record, record_checksum
from factory.planning.benchmark import (
    BenchmarkSettings,
    _candidate_metrics,
    difference_interval,
    failure_causes,
    job_output_objects,
    run_benchmark,
    scene_noise,
    wilson_interval,
)
from factory.planning.model import Planner
from factory.planning.report import format_table
from workers.grasps.analysis import analyse_object
from workers.grasps.collision import GraspCollisionChecker
from workers.images.camera import sample_cameras
from workers.images.projection import project_grasps
from workers.planning.labels import label_grasps
from workers.planning.mapping import camera_grasp_poses, table_normal_in_camera
from workers.planning.policies import CEMParams

HELD_OUT = {
    "name": "held-out-test",
    "seed": 41,
    "objects": {"source": "procedural", "count": 1, "families": ["bottle"]},
    "quality": {"num_quality_samples": 5},
    "camera": {"radius_m": [0.65, 0.75], "polar_rad": [0.057, 0.17]},
}


def fixed_planner() -> Planner:
    return Planner(depth_preferring_model(), torch.device("cpu"), PatchSpec(), GripperSpec(), {"run": "fixed"})


def without_times(summary: dict) -> dict:
    """The summary minus wall-clock figures, which no seed fixes."""
    out = json.loads(json.dumps(summary))
    for policy in out["policies"].values():
        policy.pop("planning_time_s")
    return out


def test_wilson_and_newcombe_intervals_match_published_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    # Newcombe (1998), Statistics in Medicine 17:873, example (a), method 10: 56/70 − 48/80.
    gap = difference_interval((56, 70), (48, 80))
    assert gap["difference"] == pytest.approx(0.2) and gap["ci95"] == pytest.approx([0.0524, 0.3339], abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_scene_noise_scales_the_image_and_keeps_missing_pixels():
    depth = np.full((50, 50), 0.7, dtype=np.float32)
    depth[:5] = 0.0
    gamma_only = scene_noise(depth, NoiseSpec(gp_rate=0.0), PatchSpec(), np.random.default_rng(0))
    ratio = gamma_only[5:] / depth[5:]
    assert gamma_only.shape == depth.shape and np.all(gamma_only[:5] == 0)
    assert np.allclose(ratio, ratio[0, 0]) and abs(ratio[0, 0] - 1) < 0.15
    noisy = scene_noise(depth, NoiseSpec(gp_rate=1.0), PatchSpec(), np.random.default_rng(0))
    field = noisy[5:] - ratio[0, 0] * depth[5:]
    assert np.all(noisy[:5] == 0) and field.std() > 1e-4
    # The grid is 4 × 96/32 = 12 px: neighbouring pixels are far more alike than pixels a grid step apart.
    assert np.abs(np.diff(field, axis=1)).mean() < 0.5 * np.abs(field[:, 12:] - field[:, :-12]).mean()


def test_mapped_generation_grasps_keep_their_labels():
    """Grasps the job labelled, projected into a camera the benchmark would draw and mapped back, land where they
    were (to a pixel) and get the same label from the benchmark's labeller for most of them."""
    spec = parse_spec(HELD_OUT, "test")
    prepared, poses = prepare_object(object_sources(spec)[0], spec)
    analysis = analyse_object(prepared.mesh, spec, np.random.default_rng(0), poses=poses)
    checker = GraspCollisionChecker(prepared.mesh, spec.gripper, spec.collision)
    agree, total = 0, 0
    for k in range(len(poses)):
        pc = analysis.per_pose[k]
        aligned = np.flatnonzero(pc.aligned)
        camera = sample_cameras(spec.camera, 1, np.random.default_rng(k))[0]
        seen = project_grasps(pc.T_table_grasp[aligned], camera, spec.gripper.max_width_m)
        T = camera_grasp_poses(
            seen.center_rc, seen.angle, seen.depth, camera.K, table_normal_in_camera(camera.T_table_camera)
        )
        T_table = camera.T_table_camera[None] @ T
        pixel_m = seen.depth.max() / camera.K[0, 0]
        assert np.linalg.norm(T_table[:, :3, 3] - pc.T_table_grasp[aligned, :3, 3], axis=1).max() < pixel_m
        cos = np.abs(np.einsum("ij,ij->i", T_table[:, :3, 1], pc.T_table_grasp[aligned, :3, 1]))
        assert cos.min() > np.cos(np.radians(spec.collision.max_approach_table_angle_deg + 0.5))
        labels = label_grasps(prepared.mesh, poses.transforms[k], T_table, checker, spec, np.random.default_rng(1))
        agree += int((labels.success == analysis.labels(k, spec.quality.label_threshold)[aligned]).sum())
        total += len(aligned)
    assert total > 10 and agree / total > 0.75


def write_job_output(root: Path, spec) -> Path:
    """A job output folder holding the object records of ``spec``'s objects, as object tasks write them."""
    (root / OBJECTS_DIR).mkdir(parents=True)
    for source in object_sources(spec):
        prepared, poses = prepare_object(source, spec)
        analysis = analyse_object(prepared.mesh, spec, np.random.default_rng(0), poses=poses)
        data = encode_record(prepared.mesh, analysis)
        data_path, manifest = record_paths(source.object_id)
        (root / data_path).write_bytes(data)
        meta = ObjectManifest(
            format_version=1,
            object_id=source.object_id,
            family=source.family,
            source_path=None,
            content_hash=prepared.content_hash,
            repairs=tuple(prepared.repairs),
            repair_hausdorff_m=prepared.repair_hausdorff_m,
            config_hash=spec.config_hash(),
            sha256=record_checksum(data),
            shards=(),
            summary={},
            timings_s={},
            code_version={},
            node={},
        )
        write_record(OutputStore(str(root)), manifest, meta)
    return root


def test_job_output_objects_are_checked_against_their_manifests(tmp_path):
    spec = parse_spec(HELD_OUT, "test")
    root = write_job_output(tmp_path / "job", spec)
    [(object_id, load)] = job_output_objects(str(root))
    item = load()
    prepared, poses = prepare_object(object_sources(spec)[0], spec)
    assert object_id == "p00000" and item.content_hash == prepared.content_hash and item.family == "bottle"
    assert np.allclose(item.poses.transforms, poses.transforms)
    data_path, manifest_file = record_paths(object_id)
    record = (root / data_path).read_bytes()
    (root / data_path).write_bytes(record[:-1] + b"x")
    with pytest.raises(CorruptDataError, match="does not match its manifest"):
        load()
    # A manifest that is not one the factory writes is refused, naming the field.
    (root / data_path).write_bytes(record)
    (root / manifest_file).write_text(json.dumps({"sha256": record_checksum(record), "content_hash": "x"}))
    with pytest.raises(CorruptDataError, match=r"object_id: Field required"):
        load()
    with pytest.raises(NotFound, match="no object records"):
        job_output_objects(str(tmp_path))


@pytest.mark.slow
def test_benchmark_policies_oracle_and_reproducibility(tmp_path):
    spec = parse_spec(HELD_OUT, "test")
    settings = BenchmarkSettings(
        trials=2,
        num_candidates=40,
        max_poses=1,
        cem=CEMParams(num_seed_samples=40, num_gmm_samples=20),
        gallery=2,
        noise=spec.noise,
        bf16=False,  # the expected qualities are float32's; auto would take bf16 on a CPU with native bf16
    )
    result = run_benchmark(fixed_planner(), spec, settings)
    summary = result.summary
    assert summary["trials"] == len(result.trials) == 2 and set(summary["policies"]) == set(POLICY_NAMES)
    for trial in result.trials:
        p = trial["policies"]
        assert trial["candidates"] > 0
        # Greedy and random choose among the candidates, and the oracle takes a success whenever there is one.
        assert p["oracle"]["success"] == (trial["pool_success_rate"] > 0)
        assert (
            p["oracle"]["success"] >= p["gqcnn_greedy"]["success"] and p["oracle"]["success"] >= p["random"]["success"]
        )
        assert p["gqcnn_greedy"]["predicted_quality"] >= p["random"]["predicted_quality"]
        assert p["gqcnn_greedy"]["predicted_quality"] == pytest.approx(
            float(expected_quality(p["gqcnn_greedy"]["depth_m"])), abs=1e-6
        )
        for choice in p.values():
            # Success is the factory's label, both ways: collision-free and robust ε above the threshold.
            label = choice["collision_free"] and choice["robust_ferrari_canny"] > spec.quality.label_threshold
            assert choice["success"] == label
        # The pool's per-candidate labels are those of the choices made from it: greedy's is the best-scored one.
        best = int(np.argmax(trial["pool_quality"]))
        assert len(trial["pool_collision_free"]) == trial["candidates"]
        assert bool(trial["pool_collision_free"][best]) == p["gqcnn_greedy"]["collision_free"]
        assert bool(trial["pool_success"][best]) == p["gqcnn_greedy"]["success"]
    for name, policy in summary["policies"].items():
        wins = sum(t["policies"][name]["success"] for t in result.trials)
        assert policy["success_rate"] == wins / 2 and policy["ci95"] == list(wilson_interval(wins, 2))
        assert sum(policy["failures"].values()) == 2 - wins
        assert policy["failures"]["no_grasp"] == 0  # every trial offered candidates (above)
        assert policy["planning_time_s"]["median"] > 0
    # Greedy's failures by cause, from the pool's own per-candidate flags at its best-scored candidate.
    collided = sum(not t["pool_collision_free"][int(np.argmax(t["pool_quality"]))] for t in result.trials)
    assert summary["policies"]["gqcnn_greedy"]["failures"]["collision"] == collided
    oracle = summary["policies"]["oracle"]["success_rate"]
    for name in ("gqcnn_greedy", "gqcnn_cem"):  # the headline ratio, from the counts themselves
        rate = summary["policies"][name]["success_rate"]
        assert summary["of_oracle"][name] == (rate / oracle if oracle else None)
    assert len(result.tiles) == 1  # one per (object, pose)
    # Again, with the same objects read from a job output's records: the trials are keyed by the objects' content,
    # so the results are the same.
    objects = job_output_objects(str(write_job_output(tmp_path / "job", spec)))
    again = run_benchmark(fixed_planner(), spec, settings, objects=objects)
    assert without_times(again.summary) == without_times(summary)
    # Without the scene noise: the same cameras, and the plans made on the clean render, whose depths are on the
    # object's surface or the table's (the noise moves the image by a few percent of the depth).
    clean = run_benchmark(fixed_planner(), spec, replace(settings, noise=None))
    for noisy, plain in zip(result.trials, clean.trials, strict=True):
        assert plain["camera"] == noisy["camera"]
    assert [t["pool_quality"] for t in clean.trials] != [t["pool_quality"] for t in result.trials]


def _choice(success: bool, collision_free: bool, offered: bool = True) -> dict:
    return {"success": success, "collision_free": collision_free, "center_rc": [1, 2] if offered else None}


def test_failures_are_counted_by_cause_and_checked_in_the_record():
    rows = [_choice(True, True), _choice(False, False), _choice(False, False), _choice(False, True)]
    rows.append(_choice(False, False, offered=False))
    assert failure_causes(rows) == {"collision": 2, "low_quality": 1, "no_grasp": 1}
    figures = {
        "trials": 5,
        "successes": 1,
        "success_rate": 0.2,
        "ci95": list(wilson_interval(1, 5)),
        "precision": None,
        "predicted_positive": 0,
        "planning_time_s": {"median": 0.1, "p90": 0.2},
    }
    PolicyFigures.model_validate({**figures, "failures": failure_causes(rows)})
    PolicyFigures.model_validate(figures)  # a record from before the causes were counted
    with pytest.raises(ValueError, match="are not the 4 trials without a success"):
        PolicyFigures.model_validate({**figures, "failures": {"collision": 2, "low_quality": 1, "no_grasp": 0}})


def test_the_candidates_are_also_ranked_among_the_collision_free_ones():
    # The network tells successes from collision-free failures perfectly, but scores every collision highest:
    # overall AUC below 1, among the collision-free candidates exactly 1.
    trial = {
        "pool_success": [1, 1, 0, 0, 0, 0],
        "pool_quality": [0.8, 0.7, 0.2, 0.1, 0.9, 0.95],
        "pool_collision_free": [1, 1, 1, 1, 0, 0],
    }
    m = _candidate_metrics([trial])
    assert m["count"] == 6 and m["collision_free"] == 4
    assert m["collision_free_auc"] == 1.0 and m["auc"] == pytest.approx(0.5)  # 4 of the 8 pairs ordered
    CandidateFigures.model_validate(m)
    # Collision-free candidates all of one label rank nothing: no AUC among them.
    same = _candidate_metrics([{**trial, "pool_collision_free": [1, 1, 0, 0, 0, 0]}])
    assert same["collision_free"] == 2 and same["collision_free_auc"] is None
    with pytest.raises(ValueError, match="7 collision-free of 6 candidates"):
        CandidateFigures.model_validate({**m, "collision_free": 7})
    table = format_table(
        {
            "trials": 0,
            "objects": 0,
            "pool_success_rate": None,
            "candidates": m,
            "policies": {name: _empty_policy() for name in POLICY_NAMES},
            "per_family": {},
            "gap_greedy_vs_random": {"difference": 0.0, "ci95": [0.0, 0.0]},
            "gap_cem_vs_random": {"difference": 0.0, "ci95": [0.0, 0.0]},
        }
    )
    assert "On the 4 collision-free ones alone: ROC AUC 1.000." in table
    assert "| oracle | – (0/0) | 0.0 % – 100.0 % | – (0) | – |" in table  # no failures counted: a dash


def _empty_policy() -> dict:
    return {
        "trials": 0,
        "successes": 0,
        "success_rate": None,
        "ci95": [0.0, 1.0],
        "precision": None,
        "predicted_positive": 0,
        "planning_time_s": {"median": None, "p90": None},
    }


@pytest.mark.slow
def test_benchmark_command_writes_its_report(tmp_path):
    run = write_fixed_run(tmp_path)
    spec_file = tmp_path / "held-out.json"
    spec_file.write_text(json.dumps(HELD_OUT))  # JSON is YAML
    out = tmp_path / "report"
    args = ["benchmark", str(run), "--objects", str(spec_file), "--trials", "1", "--max-poses", "1"]
    args += ["--candidates", "30", "--device", "cpu", "--no-progress", "--out", str(out), "--json"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["trials"] == 1 and set(summary["policies"]) == set(POLICY_NAMES)
    for policy in summary["policies"].values():
        assert {"success_rate", "ci95", "precision", "planning_time_s"} <= set(policy)
        assert set(policy["planning_time_s"]) == {"median", "p90"}
    for name in ("benchmark.json", "trials.jsonl", "table.md", "gallery.png"):
        assert (out / name).is_file(), name
    record = read_file(BenchmarkRecord, out / "benchmark.json")  # the typed record, checked as it is read
    assert dump(record)["policies"] == summary["policies"] and record.trials == 1
    # A record whose figures disagree with its counts is refused, naming the field.
    doc = json.loads((out / "benchmark.json").read_text())
    doc["policies"]["random"]["success_rate"] = 0.5 if doc["policies"]["random"]["successes"] == 0 else 0.0
    (tmp_path / "tampered.json").write_text(json.dumps(doc))
    with pytest.raises(DamagedRecord, match=r"policies\.random: Value error, success_rate"):
        read_file(BenchmarkRecord, tmp_path / "tampered.json")
    f = summary["policies"]["gqcnn_greedy"]["failures"]
    assert f"| {f['collision']} / {f['low_quality']} / {f['no_grasp']} |" in (out / "table.md").read_text()
    # By default the scenes get the noise the run's training images carried (its record: Dex-Net's, in training).
    assert summary["noise"] == {
        "source": "run",
        "model": NoiseSpec().model_dump(mode="json"),
        "training_images": {"model": NoiseSpec().model_dump(mode="json"), "added": "training"},
        "as_trained": True,
    }
    assert "Scenes: renders with the run's noise model, as the run's training images." in (out / "table.md").read_text()
    # In its default folder, RUN/benchmarks/<job>, the benchmark is listed on the run's card.
    default = CliRunner().invoke(cli, args[: args.index("--out")] + ["--json"])
    assert default.exit_code == 0, default.output
    assert (run / "benchmarks" / HELD_OUT["name"] / "benchmark.json").is_file()
    card = (run / "README.md").read_text()
    greedy = summary["policies"]["gqcnn_greedy"]["success_rate"]
    assert "## Planning benchmarks" in card and f"| {HELD_OUT['name']} | " in card
    assert f"| {100 * greedy:.1f} % |" in card
    missing = CliRunner().invoke(cli, ["benchmark", str(tmp_path / "nope"), "--objects", str(spec_file)])
    assert missing.exit_code == 4 and "train.json" in missing.output


def test_the_scene_noise_is_the_training_images_unless_asked_otherwise(tmp_path):
    from factory.planning.benchmark import scene_noise_model
    from factory.planning.report import _noise_lines, _same_noise
    from factory.training.run_files import RunError

    spec = parse_spec(HELD_OUT)
    dexnet = NoiseSpec()
    other = NoiseSpec(gamma_shape=100.0)
    trained = replace(fixed_planner(), images_noise={"model": other.model_dump(mode="json"), "added": "training"})
    assert scene_noise_model("run", trained, spec) == other
    assert scene_noise_model("job", trained, spec) == spec.noise
    assert scene_noise_model("none", trained, spec) is None
    clean = replace(fixed_planner(), images_noise={"model": None, "added": None})
    assert scene_noise_model("run", clean, spec) is None  # a run trained on clean images is benchmarked on clean
    with pytest.raises(RunError, match="does not record the noise its training images carried"):
        scene_noise_model("run", fixed_planner(), spec)  # unknown: refused, not guessed
    # Where a model was added does not change what it does to an image.
    assert _same_noise(dexnet.model_dump(mode="json"), NoiseSpec(at_generation=True).model_dump(mode="json"))
    assert not _same_noise(dexnet.model_dump(mode="json"), other.model_dump(mode="json"))
    assert _same_noise(None, None) and not _same_noise(None, dexnet.model_dump(mode="json"))
    line = _noise_lines(
        {
            "source": "job",
            "model": dexnet.model_dump(mode="json"),
            "training_images": clean.images_noise,
            "as_trained": False,
        }
    )[0]
    assert line == "Scenes: renders with the job's noise model, NOT as the run's training images, which were clean."


def test_a_benchmark_of_a_run_whose_training_noise_is_unknown_is_refused_before_it_starts(tmp_path):
    run = write_fixed_run(tmp_path)
    record = json.loads((run / "train.json").read_text())
    del record["images_noise"]  # a run from before the record, its dataset gone
    (run / "train.json").write_text(json.dumps(record))
    spec_file = tmp_path / "held-out.json"
    spec_file.write_text(json.dumps(HELD_OUT))
    args = ["benchmark", str(run), "--objects", str(spec_file), "--no-progress", "--out", str(tmp_path / "out")]
    refused = CliRunner().invoke(cli, args)
    assert refused.exit_code == EXIT_REFUSED, refused.output
    assert "choose --noise job or none" in refused.output and not (tmp_path / "out").exists()
