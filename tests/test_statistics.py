"""Label statistics, plots, gallery and dataset card (factory.datasets.statistics) and the `factory stats` command.

The synthetic dataset below is written by hand (dataset.json + data.zarr or data.h5) with known ε and
collision-free values, so every expected number here is counted from the literal lists, not recomputed.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import zarr
from click.testing import CliRunner
from conftest import seal_dataset
from PIL import Image

from factory.cli import cli
from factory.core.errors import EXIT_NOT_FOUND
from factory.core.formats import RendererRecord, ShardLabels, ShardManifest, StablePoseRecord, write_file
from factory.datasets.dataset import Dataset, open_dataset
from factory.datasets.report.gallery import gallery_indices
from factory.datasets.report.writer import write_report
from factory.datasets.statistics import check_band, compute_stats, compute_with_blocks, histogram_edges

# (object_id, family, pose_label, robust ε per row, collision_free per row); ε is 0 wherever collision_free is 0.
SHARDS = [
    ("o1", "bottle", 0, [0, 0, 5e-4, 3e-3, 1e-2, 5e-2, 2.1e-3, 2e-3, 0, 2e-1], [0, 1, 1, 1, 1, 1, 1, 1, 0, 1]),
    ("o1", "bottle", 1, [1e-4, 0, 4e-3, 0, 0, 7e-7], [1, 0, 1, 0, 1, 1]),
    ("o2", "mug", 2, [3e-3, 3e-3, 3e-3, 3e-3, 0, 0, 1e-3, 1.5], [1, 1, 1, 1, 0, 0, 1, 1]),
    ("o3", "mug", 3, [], []),
    ("o4", "can", 4, [0, 0, 0, 1e-3], [0, 0, 1, 1]),
]
N = 28
POSITIVES = 11  # ε > 0.002: A 3e-3 1e-2 5e-2 2.1e-3 2e-1 (2e-3 is not > δ), B 4e-3, C 4 × 3e-3 and 1.5
COLLISION_FREE = 20
CHUNK = 5  # does not divide N nor align with shards: blocks straddle shard boundaries


def make_dataset(
    root: Path, fmt: str = "zarr", threshold: float = 0.002, px: int = 32, shards=SHARDS, **meta_extra
) -> Path:
    """A minimal dataset folder in the merged layout, with the SHARDS above (or others)."""
    root.mkdir(parents=True)
    eps = np.array([v for s in shards for v in s[3]], dtype=np.float32)
    cf = np.array([v for s in shards for v in s[4]], dtype=np.uint32)
    n = len(eps)
    yy, xx = np.mgrid[0:px, 0:px].astype(np.float32)
    i = np.arange(n, dtype=np.float32)[:, None, None]
    depth = (0.7 - 0.001 * (xx * (i % 3) + yy * (i % 5)))[..., None]
    if n > 5:
        depth[5] = 0.7  # a constant image: normalisation must not divide by zero
    arrays = {"robust_ferrari_canny": eps, "collision_free": cf, "depth_ims_tf_table": depth.astype(np.float32)}
    if fmt == "zarr":
        group = zarr.open_group(str(root / "data.zarr"), mode="w")
        for name, a in arrays.items():
            group.create_array(name, shape=a.shape, dtype=a.dtype, chunks=(CHUNK, *a.shape[1:]))[:] = a
    else:
        with h5py.File(root / "data.h5", "w") as f:
            for name, a in arrays.items():
                f.create_dataset(name, data=a, chunks=(CHUNK, *a.shape[1:]))
    rows, start = [], 0
    for i, (oid, fam, pose, e, _) in enumerate(shards):
        rows.append(
            {
                "shard_id": f"s{i}",
                "object_id": oid,
                "object_label": int(oid[1:]) - 1,
                "family": fam,
                "pose_index": 0,
                "pose_label": pose,
                "start": start,
                "count": len(e),
                "arrays": {},
            }
        )
        start += len(e)
    meta = {
        "format_version": 1,
        "version_id": "(set by seal_dataset)",
        "name": "synthetic",
        "source": {
            "job": "synthetic",
            "output_uri": "file:///tmp/synthetic-out",
            "config_hash": "ab" * 32,
            "plan_verified": True,
        },
        "parent_version": None,
        "config": {"name": "synthetic", "seed": 3, "quality": {"label_threshold": threshold}},
        "num_datapoints": n,
        "fields": {k: {"dtype": str(a.dtype), "shape": list(a.shape[1:])} for k, a in arrays.items()},
        "storage": {"format": fmt, "path": "data.zarr" if fmt == "zarr" else "data.h5", "chunk": CHUNK},
        "shards": rows,
        "splits": {"object_wise": {"train": 20, "val": 8, "train_pct": 0.8, "unit": "object", "sha256": "0" * 128}},
        "missing": [],
        "quarantined": [],
        "merged_with": {"code_version": {"package": "0.1.0", "git_commit": "c" * 40, "git_dirty": False}},
        **meta_extra,
    }
    meta = seal_dataset(root, meta)
    (root / "manifests").mkdir()
    first = shards[0]
    manifest = ShardManifest(
        shard_id="s0",
        path="shards/s0.zarr",
        format="zarr",
        job="synthetic",
        config_hash=meta["source"]["config_hash"],
        config=meta["config"],
        code_version={"package": "0.1.0", "git_commit": "d" * 40},
        packages={"numpy": "9.9.9"},
        renderer=RendererRecord(backend="cpu", vendor=None),
        seed=0,
        object_id=first[0],
        object_label=int(first[0][1:]) - 1,
        family=first[1],
        content_hash="c" * 64,
        stable_pose=StablePoseRecord(index=0, probability=1.0, transform=np.eye(4).tolist()),
        datapoints=len(first[3]),
        arrays={},
        labels=ShardLabels(positive=0, collision_free=0, threshold=threshold),
        timings_s={},
        attempt=1,
        node={},
        ray_job_id=None,
    )
    write_file(root / "manifests" / "s0.json", manifest)
    return root


@pytest.fixture
def synthetic(tmp_path) -> Path:
    return make_dataset(tmp_path / "ds")


@pytest.mark.parametrize("fmt", ["zarr", "hdf5"])
def test_counts_fractions_families_objects_and_poses(tmp_path, fmt) -> None:
    with open_dataset(make_dataset(tmp_path / "ds", fmt)) as ds:
        s = compute_stats(ds)
    assert (s["num_datapoints"], s["num_shards"], s["num_objects"], s["num_stable_poses"]) == (N, 5, 4, 5)
    assert s["threshold"] == 0.002 and s["dexnet2_reported"] == 0.212
    assert s["positives"] == POSITIVES and s["positive_fraction"] == pytest.approx(11 / 28)
    assert s["collision_free"] == COLLISION_FREE and s["collision_free_rate"] == pytest.approx(20 / 28)
    fam = s["families"]
    assert list(fam) == ["bottle", "can", "mug"]
    assert {k: (v["datapoints"], v["positives"], v["objects"], v["stable_poses"]) for k, v in fam.items()} == {
        "bottle": (16, 6, 1, 2),
        "can": (4, 0, 1, 1),
        "mug": (8, 5, 2, 2),
    }
    assert fam["bottle"]["positive_fraction"] == pytest.approx(6 / 16)
    assert fam["mug"]["positive_fraction"] == pytest.approx(5 / 8)
    assert fam["can"]["positive_fraction"] == 0.0
    assert fam["bottle"]["collision_free_rate"] == pytest.approx(12 / 16)
    objs = s["objects"]
    assert {k: (v["datapoints"], v["positives"], v["stable_poses"]) for k, v in objs.items()} == {
        "o1": (16, 6, 2),
        "o2": (8, 5, 1),
        "o3": (0, 0, 1),
        "o4": (4, 0, 1),
    }
    assert objs["o3"]["positive_fraction"] is None and objs["o2"]["family"] == "mug"
    poses = s["stable_poses"]
    assert {k: (v["datapoints"], v["positives"]) for k, v in poses.items()} == {
        "0": (10, 5),
        "1": (6, 1),
        "2": (8, 5),
        "3": (0, 0),
        "4": (4, 0),
    }
    assert poses["1"]["positive_fraction"] == pytest.approx(1 / 6) and poses["3"]["positive_fraction"] is None
    assert s["datapoints_per_object"] == {"min": 0, "median": 6.0, "mean": 7.0, "max": 16}
    assert s["robust_epsilon"]["max"] == pytest.approx(1.5)
    json.dumps(s, allow_nan=False)  # serialisable as is


def test_histogram_has_a_zero_bin_and_fixed_log_bins(synthetic) -> None:
    with open_dataset(synthetic) as ds:
        h = compute_stats(ds)["robust_epsilon"]["histogram"]
    assert h["edges"] == pytest.approx(list(histogram_edges()))
    assert h["edges"][0] == pytest.approx(1e-6) and h["edges"][-1] == 1.0 and len(h["counts"]) == 24
    assert h["zero"] == 11  # 3 + 3 + 2 + 3 exact zeros
    assert h["below_first_edge"] == 1  # 7e-7
    assert h["above_last_edge"] == 1  # 1.5
    assert h["invalid"] == 0
    # bin i is [10^((i-24)/4), 10^((i-23)/4)); keys are the left edge's exponent × 4, counted from SHARDS by hand.
    expected = {-16: 1, -14: 1, -12: 2, -11: 7, -10: 1, -8: 1, -6: 1, -3: 1}  # 1e-4, 5e-4, 1e-3, …
    assert {i - 24: c for i, c in enumerate(h["counts"]) if c} == expected
    assert h["zero"] + h["below_first_edge"] + sum(h["counts"]) + h["above_last_edge"] == N


def test_threshold_default_comes_from_the_config_and_can_be_overridden(tmp_path, synthetic) -> None:
    with open_dataset(make_dataset(tmp_path / "strict", threshold=0.02)) as ds:
        assert compute_stats(ds)["positives"] == 3  # 5e-2, 2e-1, 1.5
    with open_dataset(synthetic) as ds:
        assert compute_stats(ds, threshold=0.0)["positives"] == 17  # every non-zero ε
        assert compute_stats(ds, threshold=0.1)["positives"] == 2
        # adds 2e-3; the two stored 1e-3 are not above δ = 1e-3 (labels compare at the stored float32 precision,
        # as the shard manifests count them)
        assert compute_stats(ds, threshold=1e-3)["positives"] == 12


def test_reads_only_whole_blocks(synthetic, monkeypatch) -> None:
    calls = []
    original = Dataset.read

    def spy(self, field, start=0, stop=None):
        calls.append((field, start, stop))
        return original(self, field, start, stop)

    monkeypatch.setattr(Dataset, "read", spy)
    with open_dataset(synthetic) as ds:
        compute_stats(ds)
    assert calls
    for _, start, stop in calls:
        assert start % CHUNK == 0 and stop == min(start + CHUNK, N)
    assert {f for f, *_ in calls} == {"robust_ferrari_canny", "collision_free"}


@pytest.mark.parametrize(
    ("fraction", "expected"),
    [(0.05, "below"), (0.0999, "below"), (0.10, None), (0.212, None), (0.35, None), (0.351, "above"), (0.9, "above")],
)
def test_band_warning(fraction, expected) -> None:
    warning = check_band({"positive_fraction": fraction, "threshold": 0.002})
    if expected is None:
        assert warning is None
    else:
        assert expected in warning and "21.2%" in warning
    assert check_band({"positive_fraction": 0.5, "threshold": 0.002}, low=0.4, high=0.6) is None
    assert "no datapoints" in check_band({"positive_fraction": None, "threshold": 0.002})


def test_gallery_indices_are_deterministic_and_correctly_labelled(synthetic) -> None:
    positive_rows = {3, 4, 5, 6, 9, 12, 16, 17, 18, 19, 23}
    with open_dataset(synthetic) as ds:
        pos, neg = gallery_indices(ds, 0.002, per_class=4)
        again = gallery_indices(ds, 0.002, per_class=4)
        all_pos, all_neg = gallery_indices(ds, 0.002, per_class=100)
    assert len(pos) == len(neg) == 4
    assert np.array_equal(pos, again[0]) and np.array_equal(neg, again[1])
    assert set(pos) <= positive_rows and not set(neg) & positive_rows
    with open_dataset(synthetic) as ds:  # given the positives per block from the stats pass: the same picks
        given = gallery_indices(ds, 0.002, per_class=4, block_positives=compute_with_blocks(ds, None)[1])
    assert np.array_equal(given[0], pos) and np.array_equal(given[1], neg)
    assert list(pos) == sorted(pos) and list(neg) == sorted(neg)
    assert set(all_pos) == positive_rows and set(all_neg) == set(range(N)) - positive_rows


def test_write_report_writes_every_file_and_leaves_dataset_json_alone(tmp_path) -> None:
    root = make_dataset(
        tmp_path / "ds",
        missing=["shard abc (object o9, pose 1)"],
        quarantined=["o7"],
        parent_version="0123456789abcdef",
    )
    before = (root / "dataset.json").read_bytes()
    stats = write_report(root)
    assert (root / "dataset.json").read_bytes() == before
    assert json.loads((root / "stats.json").read_text()) == json.loads(json.dumps(stats))
    assert stats["positives"] == POSITIVES
    assert "above" in stats["band"]["warning"]  # 39.3 % > 35 %
    for name in ("robust_epsilon_hist", "positive_fraction_by_family", "datapoints_per_object"):
        with Image.open(root / "plots" / f"{name}.png") as im:
            assert im.format == "PNG" and im.width >= 400 and im.height >= 300
    with Image.open(root / "gallery.png") as im:
        assert im.format == "PNG" and im.width >= 8 * 96
        # 11 positives (2 rows of 8) and 17 negatives (3 rows) of 96 px tiles
        assert im.height >= 5 * 96
    card = (root / "README.md").read_text()
    version = json.loads(before)["version_id"]
    # Front matter a dataset hub reads; the citation; no path of the machine that made it.
    assert card.startswith('---\npretty_name: "synthetic"\nlicense: unknown\n'), card[:200]
    assert "@inproceedings{mahler2017dexnet2" in card and "/tmp/synthetic-out" not in card
    for text in (version, "39.3%", "21.2%", "0123456789abcdef", "o7", "shard abc", "plots/robust_epsilon_hist.png"):
        assert text in card, text
    assert "| bottle | 1 | 2 | 16 | 6 | 37.5% |" in card
    assert "| numpy | 9.9.9 |" in card and "object_wise" in card
    assert not list(root.glob("*partial*")) and not list((root / "plots").glob("*partial*"))
    # deterministic: a second report on a copy is byte-identical
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    write_report(copy)
    for name in ("stats.json", "gallery.png", "README.md"):
        assert (copy / name).read_bytes() == (root / name).read_bytes(), name


def test_a_dataset_without_datapoints_reports_undefined_fractions(tmp_path) -> None:
    root = make_dataset(tmp_path / "empty", shards=[("o1", None, 0, [], [])])
    stats = write_report(root)
    assert stats["num_datapoints"] == 0 and stats["positive_fraction"] is None
    assert stats["families"]["(imported)"]["datapoints"] == 0
    assert "no datapoints" in stats["band"]["warning"]
    assert (root / "gallery.png").is_file() and "n/a" in (root / "README.md").read_text()


def test_cli_prints_the_summary_json_and_band_warning(synthetic) -> None:
    runner = CliRunner()
    result = runner.invoke(cli, ["stats", str(synthetic)])
    assert result.exit_code == 0, result.output
    assert "39.3%" in result.stdout and "21.2%" in result.stdout
    assert "bottle" in result.stdout and "median 6.0" in result.stdout
    assert "above the expected band" in result.stderr
    inside = runner.invoke(cli, ["stats", str(synthetic), "--band", "0.3", "0.5"])
    assert inside.exit_code == 0 and inside.stderr == ""
    as_json = runner.invoke(cli, ["stats", str(synthetic), "--json", "--threshold", "0.1"])
    assert as_json.exit_code == 0
    data = json.loads(as_json.stdout)
    assert data["positives"] == 2 and data["threshold"] == 0.1
    assert "below" in as_json.stderr  # 2 / 28 = 7.1 %


def test_cli_refuses_a_folder_that_is_not_a_dataset(tmp_path) -> None:
    result = CliRunner().invoke(cli, ["stats", str(tmp_path)])
    assert result.exit_code == EXIT_NOT_FOUND
    assert "no dataset.json" in result.stderr


def test_stats_of_a_merged_dataset_are_consistent(tiny_dataset) -> None:
    with open_dataset(tiny_dataset) as ds:
        s = compute_stats(ds)
        shards = ds.meta["shards"]
    assert 0 <= s["positives"] <= s["num_datapoints"] == sum(r["count"] for r in shards)
    assert sum(f["datapoints"] for f in s["families"].values()) == s["num_datapoints"]
    assert sum(o["datapoints"] for o in s["objects"].values()) == s["num_datapoints"]
    assert set(s["families"]) == {"can", "bottle", "mug"}
    for group in (*s["families"].values(), *s["objects"].values(), *s["stable_poses"].values()):
        assert 0 <= group["positives"] <= group["datapoints"]
        assert group["positive_fraction"] is None or 0.0 <= group["positive_fraction"] <= 1.0
    # the shard tasks counted positives and collision-free grasps in their manifests: the same numbers
    manifests = [json.loads(p.read_text()) for p in (tiny_dataset / "manifests").glob("*.json")]
    assert s["positives"] == sum(m["labels"]["positive"] for m in manifests)
    assert s["collision_free"] == sum(m["labels"]["collision_free"] for m in manifests)
    h = s["robust_epsilon"]["histogram"]
    assert h["zero"] + h["below_first_edge"] + sum(h["counts"]) + h["above_last_edge"] == s["num_datapoints"]
    # merge wrote the report into the folder before renaming it into place
    written = json.loads((tiny_dataset / "stats.json").read_text())
    assert written["format_version"] == 1
    assert {k: v for k, v in written.items() if k not in ("band", "format_version")} == json.loads(json.dumps(s))
    assert (tiny_dataset / "gallery.png").is_file() and len(list((tiny_dataset / "plots").glob("*.png"))) == 3
    assert s["version_id"] in (tiny_dataset / "README.md").read_text()


def test_mesh_repairs_reach_the_dataset_its_statistics_and_card(ray_session, tmp_path) -> None:
    import trimesh

    from factory.core.spec import parse_spec
    from factory.datasets.audit import audit_dataset
    from factory.datasets.merge import merge_job
    from factory.generation.scheduler import run_job

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    # A tube without its end caps: the rims are too large to fill, so it is remeshed (recorded with its distance).
    cylinder = trimesh.creation.cylinder(radius=0.02, height=0.06, sections=48)
    cylinder.update_faces(np.abs(cylinder.face_normals[:, 2]) < 0.5)
    cylinder.remove_unreferenced_vertices()
    cylinder.export(meshes / "tube.obj")
    trimesh.creation.box((0.03, 0.04, 0.05)).export(meshes / "box.stl")
    spec = parse_spec(
        {
            "name": "repairs",
            "seed": 2,
            "objects": {"source": "directory", "path": str(meshes), "repair_cells": 32},
            "stable_poses": {"max_per_object": 3},
            "grasps": {"target_num_grasps": 60, "num_candidates": 300},
            "camera": {"images_per_stable_pose": 2},
        }
    )
    assert run_job(spec, str(tmp_path / "job"), progress=False).ok
    merge_job(str(tmp_path / "job"), tmp_path / "ds", progress=False)
    meta = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert meta["num_datapoints"] > 0, meta["shards"]
    tube = meta["repaired"]["tube.obj"]
    assert tube["repairs"][0].startswith("remeshed the mesh watertight")
    assert tube["repair_hausdorff_m"] == pytest.approx(0.02 * 0.04 / 0.04, rel=0.5)  # about a radius, scaled
    stats = json.loads((tmp_path / "ds" / "stats.json").read_text())
    assert stats["repairs"]["remeshed"] == 1 and stats["repairs"]["hulled"] == 0
    assert stats["families"]["(imported)"]["remeshed"] == 1
    card = (tmp_path / "ds" / "README.md").read_text()
    assert "1 object(s) remeshed watertight" in card and "`tube.obj`" in card
    report = audit_dataset(tmp_path / "ds")
    assert report.ok, report.render()
    # A repair claimed for an object the dataset does not hold is named by audit.
    meta["repaired"]["ghost.obj"] = dict(tube)
    (tmp_path / "ds" / "dataset.json").write_text(json.dumps(meta))
    problems = audit_dataset(tmp_path / "ds").checks["statistics"]
    assert any("repairs of objects it does not hold: ghost.obj" in p for p in problems)


def test_a_dataset_without_datapoints_merges_and_audits_clean(ray_session, tmp_path) -> None:
    import trimesh

    from factory.core.spec import parse_spec
    from factory.datasets.audit import audit_dataset
    from factory.datasets.merge import merge_job
    from factory.generation.scheduler import run_job

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box((0.2, 0.2, 0.2)).export(meshes / "crate.stl")  # unscaled: wider than any opening
    spec = parse_spec(
        {
            "name": "empty",
            "seed": 2,
            "objects": {"source": "directory", "path": str(meshes), "scaling_mode": "none"},
            "grasps": {"target_num_grasps": 10, "num_candidates": 100, "max_sampling_iters": 2},
            "camera": {"images_per_stable_pose": 2},
        }
    )
    assert run_job(spec, str(tmp_path / "job"), progress=False).ok
    merge_job(str(tmp_path / "job"), tmp_path / "ds", progress=False)
    assert json.loads((tmp_path / "ds" / "dataset.json").read_text())["num_datapoints"] == 0
    report = audit_dataset(tmp_path / "ds")
    assert report.ok, report.render()


def test_repairs_count_only_objects_of_the_shard_table_under_its_family() -> None:
    from factory.core.formats import RepairRecord
    from factory.datasets.statistics import repair_counts

    repaired = {
        "a": RepairRecord(family="claimed", repairs=("remeshed the mesh watertight …",), repair_hausdorff_m=0.003),
        "b": RepairRecord(
            family="bottle", repairs=("convex hull fallback for piece 1 of 2 …",), repair_hausdorff_m=0.02
        ),
        "c": RepairRecord(family="mug", repairs=("merged 3 duplicate vertices",), repair_hausdorff_m=None),
    }
    counts = repair_counts(repaired, {"a": "can", "c": "mug"})  # b is not in the dataset (a partial merge)
    assert (counts["remeshed"], counts["hulled"], counts["cleaned"]) == (1, 0, 1)
    assert counts["families"] == {
        "can": {"remeshed": 1, "hulled": 0, "cleaned": 0},
        "mug": {"remeshed": 0, "hulled": 0, "cleaned": 1},
    }
    assert counts["max_hausdorff_m"] == 0.003
