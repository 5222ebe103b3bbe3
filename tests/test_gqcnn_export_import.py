"""gqcnn tensor layout: export of our datasets, import of gqcnn and legacy flat layouts, round trips."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import zarr
from click.testing import CliRunner

from factory.cli import cli
from factory.core.errors import EXIT_BAD_INPUT, EXIT_REFUSED
from factory.core.hashing import array_digest
from factory.datasets.dataset import DatasetError, open_dataset
from factory.datasets.gqcnn.export import export_gqcnn
from factory.datasets.gqcnn.importer import import_gqcnn
from factory.datasets.gqcnn.layout import GqcnnFormatError

SPLIT_FILES = {"train_indices.npz", "val_indices.npz", "metadata.json"}
# Our field name → the released Dex-Net 2.0 name an export writes (dexnet2-facts.md §5.2); all others are equal.
RELEASED = {"obj_masks": "binary_ims_tf", "obj_labels": "object_labels"}


def released_arrays(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """A released-style datapoint set: binary_ims_tf, object_labels, 7-column hand_poses; no grasp_ids, cameras."""
    rng = np.random.default_rng(seed)
    obj = np.repeat(np.arange(7, dtype=np.uint32), -(-n // 7))[:n]
    pose = np.sort(obj * 3 + rng.integers(0, 3, n)).astype(np.uint32)  # runs within each object, in order
    depth = (0.7 + 0.01 * rng.standard_normal((n, 32, 32, 1))).astype(np.float32)
    free = rng.integers(0, 2, n).astype(np.uint32)
    return {
        "depth_ims_tf_table": depth,
        "binary_ims_tf": (rng.random((n, 32, 32, 1)) < 0.3).astype(np.uint8) * 255,
        "hand_poses": rng.random((n, 7)).astype(np.float32),
        "robust_ferrari_canny": (rng.exponential(0.002, n) * free).astype(np.float32),
        "collision_free": free,
        "object_labels": obj,
        "pose_labels": pose,
        "image_labels": (pose * 4 + rng.integers(0, 4, n)).astype(np.uint32),
    }


def write_layout(root: Path, arrays: dict[str, np.ndarray], per_file: int, legacy: bool = True) -> Path:
    """Write ``arrays`` as a gqcnn layout: flat legacy files, or config.json + tensors/."""
    folder = root if legacy else root / "tensors"
    folder.mkdir(parents=True, exist_ok=True)
    n = len(next(iter(arrays.values())))
    for name, a in arrays.items():
        for i, start in enumerate(range(0, n, per_file)):
            np.savez_compressed(folder / f"{name}_{i:05d}.npz", a[start : start + per_file])
    if not legacy:
        fields = {}
        for name, a in arrays.items():
            fields[name] = {
                "dtype": a.dtype.name,
                **dict(zip(("height", "width", "channels"), a.shape[1:], strict=False)),
            }
        (root / "config.json").write_text(json.dumps({"datapoints_per_file": per_file, "fields": fields}))
    return root


def assert_same_dataset(a: Path, b: Path, splits: bool = True) -> None:
    da, db = open_dataset(a), open_dataset(b)
    assert da.num_datapoints == db.num_datapoints
    assert set(da.fields) == set(db.fields)
    for name in da.fields:
        x, y = da.read(name), db.read(name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    if splits:
        assert da.split_names() == db.split_names()
        for name in da.split_names():
            for x, y in zip(da.split(name), db.split(name), strict=True):
                assert x.dtype == y.dtype == np.int64 and np.array_equal(x, y)


def to_old_style(export: Path) -> Path:
    """Turn an export into what exports wrote before they used the released names: obj_masks and obj_labels in
    config.json, tensors/ and the object-wise split's metadata; metadata.json without "renamed"."""
    back = {theirs: ours for ours, theirs in RELEASED.items()}
    config = json.loads((export / "config.json").read_text())
    config["fields"] = {back.get(k, k): v for k, v in config["fields"].items()}
    (export / "config.json").write_text(json.dumps(config))
    for path in (export / "tensors").iterdir():
        field, index = path.name.rsplit("_", 1)
        if field in back:
            path.rename(path.with_name(f"{back[field]}_{index}"))
    for path in (export / "splits").glob("*/metadata.json"):
        meta = json.loads(path.read_text())
        meta["field_name"] = back.get(meta["field_name"], meta["field_name"])
        path.write_text(json.dumps(meta))
    meta = json.loads((export / "metadata.json").read_text())
    del meta["renamed"]
    (export / "metadata.json").write_text(json.dumps(meta))
    return export


def npz_keys(path: Path) -> list[str]:
    with np.load(path, allow_pickle=False) as z:
        return list(z.files)


@pytest.fixture(scope="module")
def legacy_dataset(tmp_path_factory) -> tuple[Path, Path, dict[str, np.ndarray]]:
    """A legacy flat layout of 2345 released-style datapoints in files of 500, and its import."""
    root = tmp_path_factory.mktemp("gqcnn")
    arrays = released_arrays(2345)
    src = write_layout(root / "legacy", arrays, per_file=500)
    ds = import_gqcnn(src, root / "ds", progress=False, seed=3)
    return src, ds, arrays


@pytest.mark.parametrize("per_file", [1000, 64])
def test_round_trip_is_byte_identical(tiny_dataset: Path, tmp_path: Path, per_file: int) -> None:
    out = export_gqcnn(tiny_dataset, tmp_path / "gqcnn", datapoints_per_file=per_file, progress=False)
    back = import_gqcnn(out, tmp_path / "back", progress=False)
    assert_same_dataset(tiny_dataset, back)
    original, imported = open_dataset(tiny_dataset), open_dataset(back)
    assert imported.meta["source"]["format"] == "gqcnn" and imported.meta["source"]["layout"] == "tensor"
    assert imported.meta["parent_version"] == original.version
    assert imported.meta["fields"] == original.meta["fields"]
    assert imported.meta["source"]["renamed"] == {theirs: ours for ours, theirs in RELEASED.items()}
    assert imported.meta["config"] is None
    assert (back / "manifests").is_dir() and not any((back / "manifests").iterdir())
    # One pseudo-shard per (object, pose) run: the original's non-empty shards, object ids and families kept.
    kept = ("object_id", "object_label", "family", "pose_index", "pose_label", "start", "count")
    want = [{k: r[k] for k in kept} for r in original.meta["shards"] if r["count"]]
    assert [{k: r[k] for k in kept} for r in imported.meta["shards"]] == want
    for mine, theirs in zip(imported.meta["shards"], [r for r in original.meta["shards"] if r["count"]], strict=True):
        assert mine["pseudo"] is True and set(mine["arrays"]) == set(imported.fields)
        for name, digest in theirs["arrays"].items():  # merge renumbers the two label counters
            if name not in ("pose_labels", "image_labels"):
                assert mine["arrays"][name] == digest, name
    stats = json.loads((back / "stats.json").read_text())
    assert stats["num_datapoints"] == original.num_datapoints and (back / "README.md").is_file()
    assert imported.chunk == per_file
    for name, split in original.meta["splits"].items():
        assert {k: imported.meta["splits"][name][k] for k in split} == split
    sums = json.loads((back / "checksums.json").read_text())
    assert sums["block_rows"] == per_file
    for name in imported.fields:
        assert sums["blocks"][name] == [array_digest(rows) for _, rows in imported.blocks(name)]
    # The same content gives the same version; the export's own version id is kept as the parent.
    again = import_gqcnn(out, tmp_path / "again", progress=False, report=False)
    assert open_dataset(again).version == imported.version


def test_export_layout_matches_the_spec(tiny_dataset: Path, tmp_path: Path) -> None:
    ds = open_dataset(tiny_dataset)
    n = ds.num_datapoints
    out = export_gqcnn(tiny_dataset, tmp_path / "gqcnn", datapoints_per_file=100, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "metadata.json", "splits", "tensors"]
    config = json.loads((out / "config.json").read_text())
    assert config["datapoints_per_file"] == 100
    fields = config["fields"]
    # The released Dex-Net 2.0 names, which gqcnn's cfg/train_dex-net_2.0.yaml and the released data use.
    assert fields["depth_ims_tf_table"] == {"dtype": "float32", "height": 32, "width": 32, "channels": 1}
    assert fields["binary_ims_tf"] == {"dtype": "uint8", "height": 32, "width": 32, "channels": 1}
    assert fields["hand_poses"] == {"dtype": "float32", "height": 7}
    assert fields["camera_intrs"] == {"dtype": "float32", "height": 4}
    assert fields["camera_poses"] == {"dtype": "float32", "height": 7}
    for scalar in ("robust_ferrari_canny", "ferrari_canny", "force_closure"):
        assert fields[scalar] == {"dtype": "float32"}
    for label in ("collision_free", "object_labels", "pose_labels", "image_labels", "grasp_ids"):
        assert fields[label] == {"dtype": "uint32"}
    assert set(fields) == {RELEASED.get(k, k) for k in ds.fields}
    assert not {"obj_masks", "obj_labels"} & set(fields)
    files = -(-n // 100)
    want = {f"{name}_{i:05d}.npz" for name in fields for i in range(files)}
    tensors = {p.name for p in (out / "tensors").iterdir()}
    assert tensors == want
    assert {"binary_ims_tf_00000.npz", "object_labels_00000.npz"} <= tensors
    assert not [t for t in tensors if t.startswith(("obj_masks_", "obj_labels_"))]
    ours = {theirs: mine for mine, theirs in RELEASED.items()}
    for name, spec in fields.items():
        shape = tuple(spec[k] for k in ("height", "width", "channels") if k in spec)
        for i in range(files):
            path = out / "tensors" / f"{name}_{i:05d}.npz"
            assert zipfile.is_zipfile(path) and npz_keys(path) == ["arr_0"]
            with np.load(path, allow_pickle=False) as z:
                a = z["arr_0"]
            assert a.dtype == np.dtype(spec["dtype"]) and a.shape == (min(100, n - 100 * i), *shape)
            assert np.array_equal(a, ds.read(ours.get(name, name), 100 * i, min(100 * (i + 1), n)))
    assert sorted(p.name for p in (out / "splits").iterdir()) == ["image_wise", "object_wise", "stable_pose_wise"]
    want_fields = {"image_wise": "index", "stable_pose_wise": "pose_labels", "object_wise": "object_labels"}
    for name, field_name in want_fields.items():
        folder = out / "splits" / name
        assert {p.name for p in folder.iterdir()} == SPLIT_FILES
        assert json.loads((folder / "metadata.json").read_text()) == {"field_name": field_name, "train_pct": 0.8}
        for part, want_idx in zip(("train", "val"), ds.split(name), strict=True):
            path = folder / f"{part}_indices.npz"
            assert npz_keys(path) == ["arr_0"]
            with np.load(path, allow_pickle=False) as z:
                idx = z["arr_0"]
            assert idx.dtype == np.int64 and np.all(np.diff(idx) > 0) and np.array_equal(idx, want_idx)
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["exported_from"]["version_id"] == ds.version
    assert meta["exported_from"]["source"] == ds.meta["source"]
    assert meta["renamed"] == RELEASED


def test_old_style_exports_with_our_names_still_import(tiny_dataset: Path, tmp_path: Path) -> None:
    new = export_gqcnn(tiny_dataset, tmp_path / "new", datapoints_per_file=64, progress=False)
    old = to_old_style(export_gqcnn(tiny_dataset, tmp_path / "old", datapoints_per_file=64, progress=False))
    assert {"obj_masks", "obj_labels"} <= set(json.loads((old / "config.json").read_text())["fields"])
    assert (old / "tensors" / "obj_masks_00000.npz").is_file()
    assert not list((old / "tensors").glob("binary_ims_tf_*")) and not list((old / "tensors").glob("object_labels_*"))
    from_old = import_gqcnn(old, tmp_path / "from_old", progress=False, report=False)
    from_new = import_gqcnn(new, tmp_path / "from_new", progress=False, report=False)
    assert_same_dataset(tiny_dataset, from_old)
    a, b = open_dataset(from_old), open_dataset(from_new)
    assert a.meta["source"]["renamed"] == {}
    assert a.meta["splits"]["object_wise"]["field_name"] == "obj_labels"
    assert a.meta["splits"] == b.meta["splits"]
    # Equal arrays under equal names and equal splits: the same version id, whichever names the export used.
    assert a.version == b.version and a.meta["parent_version"] == b.meta["parent_version"]


def test_a_dataset_holding_both_names_round_trips_with_both(tmp_path: Path) -> None:
    arrays = released_arrays(300)
    arrays["obj_masks"] = 255 - arrays["binary_ims_tf"]
    arrays["obj_labels"] = arrays["object_labels"] + 100
    src = write_layout(tmp_path / "src", arrays, per_file=128, legacy=False)
    folder = src / "splits" / "by_object"
    folder.mkdir(parents=True)
    in_val = arrays["object_labels"] >= 5
    np.savez_compressed(folder / "train_indices.npz", np.flatnonzero(~in_val))
    np.savez_compressed(folder / "val_indices.npz", np.flatnonzero(in_val))
    (folder / "metadata.json").write_text(json.dumps({"field_name": "object_labels", "train_pct": 0.8}))
    ds_dir = import_gqcnn(src, tmp_path / "ds", progress=False, report=False)
    ds = open_dataset(ds_dir)
    assert set(ds.fields) == set(arrays) and ds.meta["source"]["renamed"] == {}
    # Nothing was renamed, so the split still groups by the field the source named.
    assert ds.meta["splits"]["by_object"]["field_name"] == "object_labels"
    out = export_gqcnn(ds_dir, tmp_path / "out", progress=False)
    assert set(json.loads((out / "config.json").read_text())["fields"]) == set(arrays)
    assert json.loads((out / "metadata.json").read_text())["renamed"] == {}
    split_meta = json.loads((out / "splits" / "by_object" / "metadata.json").read_text())
    assert split_meta["field_name"] == "object_labels"
    back = import_gqcnn(out, tmp_path / "back", progress=False, report=False)
    assert_same_dataset(ds_dir, back)
    assert open_dataset(back).meta["splits"]["by_object"]["field_name"] == "object_labels"


def test_default_export_has_1000_rows_per_file_and_rechunks(legacy_dataset, tmp_path: Path) -> None:
    _, ds_dir, arrays = legacy_dataset
    assert open_dataset(ds_dir).chunk == 500
    out = export_gqcnn(ds_dir, tmp_path / "gqcnn", progress=False, workers=2)
    assert json.loads((out / "config.json").read_text())["datapoints_per_file"] == 1000
    names = sorted(p.name for p in (out / "tensors").glob("depth_ims_tf_table_*.npz"))
    assert names == ["depth_ims_tf_table_00000.npz", "depth_ims_tf_table_00001.npz", "depth_ims_tf_table_00002.npz"]
    rows = []
    for name in names:
        with np.load(out / "tensors" / name, allow_pickle=False) as z:
            rows.append(z["arr_0"])
    assert [len(r) for r in rows] == [1000, 1000, 345]
    assert np.concatenate(rows).tobytes() == arrays["depth_ims_tf_table"].tobytes()
    assert_same_dataset(ds_dir, import_gqcnn(out, tmp_path / "back", progress=False, report=False))


def test_legacy_layout_with_released_names_imports(legacy_dataset) -> None:
    src, ds_dir, arrays = legacy_dataset
    ds = open_dataset(ds_dir)
    assert ds.num_datapoints == 2345 and ds.chunk == 500 and ds.format == "zarr"
    renamed = {"binary_ims_tf": "obj_masks", "object_labels": "obj_labels"}
    assert set(ds.fields) == {renamed.get(k, k) for k in arrays}
    assert ds.meta["source"] == {
        "format": "gqcnn",
        "path": str(src.resolve()),
        "layout": "legacy",
        "renamed": renamed,
        "split_seed": 3,
        "exported_from": None,
    }
    for name, a in arrays.items():
        got = ds.read(renamed.get(name, name))
        assert got.dtype == a.dtype and got.tobytes() == a.tobytes()
    assert ds.fields["hand_poses"] == {"dtype": "float32", "shape": [7]}
    for absent in ("grasp_ids", "camera_intrs", "camera_poses", "ferrari_canny"):
        with pytest.raises(DatasetError, match=absent):
            ds.array(absent)
    # No splits in the source: merge's seeded 80/20 splits, grouped by datapoint, (object, pose) and object.
    assert ds.split_names() == ["image_wise", "object_wise", "stable_pose_wise"]
    obj, pose = arrays["object_labels"], arrays["pose_labels"]
    for name, groups in (("image_wise", np.arange(2345)), ("stable_pose_wise", pose), ("object_wise", obj)):
        train, val = ds.split(name)
        assert len(train) + len(val) == 2345 and not np.intersect1d(train, val).size
        assert not np.intersect1d(groups[train], groups[val]).size
        assert ds.meta["splits"][name]["train_pct"] == 0.8
    assert len(np.unique(obj[ds.split("object_wise")[0]])) == int(0.8 * 7)
    shards = ds.meta["shards"]
    assert [r["start"] for r in shards] == np.flatnonzero(np.diff(pose, prepend=-1)).tolist()
    assert all(r["pseudo"] and r["family"] is None for r in shards)
    assert {r["object_id"] for r in shards} == {f"label-{i}" for i in range(7)}
    assert sum(r["count"] for r in shards) == 2345
    assert json.loads((ds_dir / "stats.json").read_text())["num_datapoints"] == 2345


def test_config_layout_without_pose_labels_gets_only_the_splits_it_can_have(tmp_path: Path) -> None:
    arrays = released_arrays(300)
    del arrays["pose_labels"]
    src = write_layout(tmp_path / "src", arrays, per_file=128, legacy=False)
    ds = open_dataset(import_gqcnn(src, tmp_path / "ds", progress=False, report=False))
    assert ds.meta["source"]["layout"] == "tensor"
    assert ds.split_names() == ["image_wise", "object_wise"]
    assert set(ds.meta["splits"]) == {"image_wise", "object_wise"}
    assert [r["pose_label"] for r in ds.meta["shards"]] == list(range(7))  # one row per object run


def test_import_without_metrics_skips_the_report(tmp_path: Path) -> None:
    arrays = released_arrays(120)
    del arrays["robust_ferrari_canny"], arrays["object_labels"], arrays["pose_labels"]
    ds = open_dataset(import_gqcnn(write_layout(tmp_path / "src", arrays, 50), tmp_path / "ds", progress=False))
    assert not (tmp_path / "ds" / "stats.json").exists()
    assert ds.split_names() == ["image_wise"]
    assert [(r["start"], r["count"], r["object_id"]) for r in ds.meta["shards"]] == [(0, 120, "unknown")]


def test_source_splits_are_imported(tmp_path: Path) -> None:
    arrays = released_arrays(250)
    src = write_layout(tmp_path / "src", arrays, per_file=100, legacy=False)
    folder = src / "splits" / "custom"
    folder.mkdir(parents=True)
    val = np.array([3, 1, 200], dtype=np.int64)
    np.savez_compressed(folder / "train_indices.npz", np.setdiff1d(np.arange(250), val))
    np.savez_compressed(folder / "val_indices.npz", val)
    (folder / "metadata.json").write_text(json.dumps({"field_name": "index", "train_pct": 0.99}))
    ds = open_dataset(import_gqcnn(src, tmp_path / "ds", progress=False, report=False))
    assert ds.split_names() == ["custom"]
    train, got_val = ds.split("custom")
    assert np.array_equal(got_val, [1, 3, 200]) and len(train) == 247
    assert ds.meta["splits"]["custom"]["train_pct"] == 0.99 and ds.meta["source"]["split_seed"] is None


def _rows_mismatch(src: Path) -> str:
    np.savez_compressed(src / "hand_poses_00001.npz", np.zeros((99, 7), np.float32))
    return "hand_poses_00001.npz"


def _dtype_mismatch(src: Path) -> str:
    np.savez_compressed(src / "collision_free_00002.npz", np.zeros(50, np.float64))
    return "collision_free_00002.npz"


def _shape_mismatch(src: Path) -> str:
    np.savez_compressed(src / "hand_poses_00002.npz", np.zeros((50, 6), np.float32))
    return "hand_poses_00002.npz"


def _missing_file(src: Path) -> str:
    (src / "pose_labels_00001.npz").unlink()
    return "pose_labels_00001.npz"


def _short_middle_file(src: Path) -> str:
    for name, a in released_arrays(99).items():
        np.savez_compressed(src / f"{name}_00001.npz", a)
    return "_00001.npz"


def _pickled_objects(src: Path) -> str:
    np.savez_compressed(src / "image_labels_00000.npz", np.array([{"a": 1}] * 100, dtype=object))
    return "image_labels_00000.npz"


def _wrong_key(src: Path) -> str:
    np.savez_compressed(src / "object_labels_00000.npz", labels=np.zeros(100, np.uint32))
    return "object_labels_00000.npz"


def _not_a_zip(src: Path) -> str:
    (src / "depth_ims_tf_table_00002.npz").write_bytes(b"not a zip file")
    return "depth_ims_tf_table_00002.npz"


def _interleaved_objects(src: Path) -> str:
    labels = np.load(src / "object_labels_00001.npz")["arr_0"]
    labels[10] = 0  # object 0 again, amid another object's rows
    np.savez_compressed(src / "object_labels_00001.npz", labels)
    return "object_labels_00001.npz: object_labels of row 10 of the file is 0, after"


def _negative_objects(src: Path) -> str:
    for i in range(3):
        labels = np.load(src / f"object_labels_{i:05d}.npz")["arr_0"].astype(np.int32)
        np.savez_compressed(src / f"object_labels_{i:05d}.npz", labels - (i == 0))
    return "object_labels_00000.npz: object_labels of row 0 of the file is -1; labels are non-negative"


def _huge_pose_labels(src: Path) -> str:
    labels = np.load(src / "pose_labels_00002.npz")["arr_0"]
    labels[-5:] = 10**9
    np.savez_compressed(src / "pose_labels_00002.npz", labels)
    return "pose_labels_00002.npz: pose_labels of row 45 of the file is 1000000000: the labels span"


def _linked_outside(src: Path) -> str:
    outside = src.parent / "elsewhere.npz"
    (src / "hand_poses_00001.npz").rename(outside)
    (src / "hand_poses_00001.npz").symlink_to(outside)
    return "hand_poses_00001.npz resolves to .*outside the source folder"


@pytest.mark.parametrize(
    "damage",
    [
        _interleaved_objects,
        _negative_objects,
        _huge_pose_labels,
        _linked_outside,
        _rows_mismatch,
        _dtype_mismatch,
        _shape_mismatch,
        _missing_file,
        _short_middle_file,
        _pickled_objects,
        _wrong_key,
        _not_a_zip,
    ],
)
def test_inconsistent_layout_is_refused_naming_the_file(tmp_path: Path, damage) -> None:
    src = write_layout(tmp_path / "src", released_arrays(250), per_file=100)
    name = damage(src)
    with pytest.raises(GqcnnFormatError, match=name):
        import_gqcnn(src, tmp_path / "ds", progress=False)
    assert not list(tmp_path.glob("*ds*")), "a refused import leaves nothing behind"


def test_an_import_of_images_without_labels_audits_ok_and_training_names_the_field(tmp_path: Path) -> None:
    """A config.json that leaves out robust_ferrari_canny: the import holds no labels, so no statistics are
    written, audit does not blame their absence, and training refuses naming the field."""
    from factory.datasets.audit import audit_dataset
    from factory.datasets.reader import GraspDataset

    arrays = released_arrays(120)
    del arrays["robust_ferrari_canny"], arrays["binary_ims_tf"]
    ds = import_gqcnn(write_layout(tmp_path / "src", arrays, 50, legacy=False), tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds" / "stats.json").exists()
    assert audit_dataset(ds).ok, audit_dataset(ds).render()
    with pytest.raises(DatasetError, match="no field 'robust_ferrari_canny'"):
        GraspDataset(ds)


def test_an_import_without_images_writes_a_report_without_a_gallery(tmp_path: Path) -> None:
    arrays = released_arrays(120)
    del arrays["depth_ims_tf_table"]
    ds = import_gqcnn(write_layout(tmp_path / "src", arrays, 50), tmp_path / "ds", progress=False)
    assert (ds / "stats.json").is_file() and not (ds / "gallery.png").exists()
    assert "No gallery: the dataset has no `depth_ims_tf_table` field." in (ds / "README.md").read_text()


def test_config_mismatch_and_non_layouts_are_refused(tmp_path: Path) -> None:
    src = write_layout(tmp_path / "src", released_arrays(150), per_file=100, legacy=False)
    config = json.loads((src / "config.json").read_text())
    config["fields"]["hand_poses"]["height"] = 6
    (src / "config.json").write_text(json.dumps(config))
    with pytest.raises(GqcnnFormatError, match="hand_poses_00000.npz"):
        import_gqcnn(src, tmp_path / "ds", progress=False)
    config["fields"]["grasp_ids"] = {"dtype": "uint32"}
    (src / "config.json").write_text(json.dumps(config))
    with pytest.raises(GqcnnFormatError, match="grasp_ids"):
        import_gqcnn(src, tmp_path / "ds", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(GqcnnFormatError, match="not a gqcnn dataset"):
        import_gqcnn(tmp_path / "empty", tmp_path / "ds", progress=False)


def test_existing_targets_are_refused(legacy_dataset, tmp_path: Path) -> None:
    src, ds_dir, _ = legacy_dataset
    target = tmp_path / "taken"
    target.mkdir()
    (target / "keep.txt").write_text("mine")
    with pytest.raises(GqcnnFormatError, match="already exists"):
        export_gqcnn(ds_dir, target, progress=False)
    with pytest.raises(GqcnnFormatError, match="already exists"):
        import_gqcnn(src, target, progress=False)
    assert [p.name for p in target.iterdir()] == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


def test_export_refuses_damaged_data(legacy_dataset, tmp_path: Path) -> None:
    import shutil

    _, ds_dir, _ = legacy_dataset
    copy = tmp_path / "copy"
    shutil.copytree(ds_dir, copy)
    poses = zarr.open_group(str(copy / "data.zarr"), mode="r+", use_consolidated=False)["hand_poses"]
    poses[1200] = np.asarray(poses[1200]) + np.float32(0.001)  # rows edited in place: a block of them no longer matches
    with pytest.raises(DatasetError, match="hand_poses.*rows 1000–1500"):
        export_gqcnn(copy, tmp_path / "out", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["copy"]
    with pytest.raises(DatasetError, match="no dataset.json"):
        export_gqcnn(tmp_path / "nothing", tmp_path / "out", progress=False)


def test_cli_export_and_import(legacy_dataset, tmp_path: Path) -> None:
    _, ds_dir, _ = legacy_dataset
    runner = CliRunner()
    out = tmp_path / "gqcnn"
    result = runner.invoke(cli, ["export", str(ds_dir), "--format", "gqcnn", str(out), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "2,345 datapoints" in result.output and "3 file(s) each of 1000" in result.output
    assert "binary_ims_tf" in result.output and "obj_masks" not in result.output
    result = runner.invoke(cli, ["import", str(out), "--format", "gqcnn", "--dataset", str(tmp_path / "ds")])
    assert result.exit_code == 0, result.output
    assert "2,345 datapoints" in result.output and "absent     ferrari_canny" in result.output
    assert "(imported)" in result.output
    assert_same_dataset(ds_dir, tmp_path / "ds")
    result = runner.invoke(cli, ["export", str(ds_dir), str(out)])
    assert result.exit_code == EXIT_REFUSED and "already exists" in result.output
    result = runner.invoke(cli, ["import", str(tmp_path), "--dataset", str(tmp_path / "ds2")])
    assert result.exit_code == EXIT_BAD_INPUT and "not a gqcnn dataset" in result.output
    result = runner.invoke(cli, ["export", str(ds_dir), "--format", "hdf5", str(tmp_path / "x")])
    assert result.exit_code == 2


def test_hdf5_dataset_exports_like_zarr(tiny_job: Path, tiny_dataset: Path, tmp_path: Path) -> None:
    from factory.datasets.merge import merge_job

    h5 = tmp_path / "h5"
    merge_job(str(tiny_job), h5, fmt="hdf5", progress=False)
    assert open_dataset(h5).format == "hdf5"
    out = export_gqcnn(h5, tmp_path / "gqcnn", progress=False)
    assert_same_dataset(tiny_dataset, import_gqcnn(out, tmp_path / "back", progress=False, report=False))


def tensor_files(export: Path, field: str) -> list[Path]:
    return sorted((export / "tensors").glob(f"{field}_*.npz"))


def zip_methods(export: Path, field: str) -> set[int]:
    """The zip compression methods of every tensor file of ``field``."""
    methods = set()
    for path in tensor_files(export, field):
        with zipfile.ZipFile(path) as z:
            assert z.namelist() == ["arr_0.npy"] and z.testzip() is None  # one member, its CRC correct
            methods |= {info.compress_type for info in z.infolist()}
    return methods


@pytest.mark.parametrize("compression", ["auto", "none", "deflate-1", "deflate-9"])
def test_every_compression_round_trips_and_numpy_reads_it(tiny_dataset: Path, tmp_path: Path, compression) -> None:
    out = export_gqcnn(
        tiny_dataset, tmp_path / "gqcnn", datapoints_per_file=64, progress=False, compression=compression
    )
    assert_same_dataset(tiny_dataset, import_gqcnn(out, tmp_path / "back", progress=False, report=False))
    original = open_dataset(tiny_dataset)
    for name in original.fields:
        released = RELEASED.get(name, name)
        # Plain numpy, none of our code: the files are ordinary .npz files of the dataset's rows.
        arrays = []
        for path in tensor_files(out, released):
            with np.load(path, allow_pickle=False) as npz:
                arrays.append(npz["arr_0"])
        assert np.concatenate(arrays).tobytes() == original.read(name).tobytes(), name
        methods = zip_methods(out, released)
        if compression == "none":
            assert methods == {zipfile.ZIP_STORED}
        elif compression.startswith("deflate"):
            assert methods == {zipfile.ZIP_DEFLATED}
        else:
            assert len(methods) == 1, name  # auto decides per field, not per file
    if compression == "none":  # stored: every member is exactly its .npy bytes
        for path in (out / "tensors").iterdir():
            with zipfile.ZipFile(path) as z:
                assert all(i.compress_size == i.file_size for i in z.infolist())


def test_auto_deflates_the_fields_it_halves_and_stores_noise(legacy_dataset, tmp_path: Path) -> None:
    _, ds_dir, arrays = legacy_dataset
    out = export_gqcnn(ds_dir, tmp_path / "gqcnn", progress=False)  # auto is the default
    # Uniform random float32 (hand_poses) and 1 % noise on a constant depth keep most of their bits; 0/255 masks at
    # p = 0.3 hold under 0.9 bits a byte and the label fields are long runs of equal values.
    for name in ("depth_ims_tf_table", "hand_poses"):
        assert zip_methods(out, name) == {zipfile.ZIP_STORED}, name
    for name in ("binary_ims_tf", "object_labels", "pose_labels", "collision_free"):
        assert zip_methods(out, name) == {zipfile.ZIP_DEFLATED}, name
    for name, a in arrays.items():
        with np.load(tensor_files(out, name)[-1], allow_pickle=False) as npz:
            assert np.array_equal(npz["arr_0"], a[2000:]), name


def test_unknown_compression_is_refused_naming_the_choices(legacy_dataset, tmp_path: Path) -> None:
    _, ds_dir, _ = legacy_dataset
    with pytest.raises(GqcnnFormatError, match=r"unknown compression 'zstd'; choose one of auto, none, deflate-1, .*"):
        export_gqcnn(ds_dir, tmp_path / "out", progress=False, compression="zstd")
    assert not (tmp_path / "out").exists()
    runner = CliRunner()
    result = runner.invoke(cli, ["export", str(ds_dir), str(tmp_path / "out"), "--compression", "zstd"])
    assert result.exit_code == 2 and "deflate-9" in result.output and "none" in result.output
    assert not (tmp_path / "out").exists()
    args = ["export", str(ds_dir), str(tmp_path / "out"), "--compression", "none", "--no-progress"]
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert zip_methods(tmp_path / "out", "depth_ims_tf_table") == {zipfile.ZIP_STORED}
