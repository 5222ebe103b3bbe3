"""`factory export --format parquet`: one split's parts as Parquet files in the Hugging Face layout, read back by
pyarrow and by the real `datasets` package, against the dataset's own arrays."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from factory.cli import cli
from factory.datasets.dataset import Dataset
from factory.datasets.parquet_export import INDEX_COLUMN, ParquetTargetExists, column, export_parquet


def test_columns_keep_each_rows_shape() -> None:
    rows = np.arange(24, dtype=np.float32).reshape(2, 3, 4, 1)
    values = column(rows)
    assert len(values) == 2 and np.asarray(values.to_pylist(), dtype=np.float32).tolist() == rows.tolist()
    assert column(np.array([3, 4], dtype=np.uint32)).to_pylist() == [3, 4]


@pytest.fixture(scope="module")
def exported(tiny_dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("parquet") / "export"
    result = CliRunner().invoke(
        cli,
        ["export", str(tiny_dataset), str(out), "--format", "parquet", "--split", "object_wise"]
        + ["--datapoints-per-file", "100", "--no-progress", "--json"],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    train, val = Dataset(tiny_dataset).split("object_wise")
    assert summary["rows"] == {"train": len(train), "validation": len(val)}
    return out


def test_the_files_hold_each_part_in_storage_order_with_every_field(tiny_dataset, exported) -> None:
    ds = Dataset(tiny_dataset)
    train, val = ds.split("object_wise")
    for name, idx in (("train", train), ("validation", val)):
        files = sorted((exported / "data").glob(f"{name}-*.parquet"))
        count = -(-len(idx) // 100)
        assert [f.name for f in files] == [f"{name}-{i:05d}-of-{count:05d}.parquet" for i in range(count)]
        got = [pq.read_table(f) for f in files]
        assert [t.num_rows for t in got[:-1]] == [100] * (count - 1)
        index = np.concatenate([t.column(INDEX_COLUMN).to_numpy() for t in got])
        assert np.array_equal(index, idx)
        for field, spec in ds.fields.items():
            values = np.concatenate(
                [np.asarray(t.column(field).to_pylist(), dtype=spec["dtype"]).reshape(-1, *spec["shape"]) for t in got]
            )
            assert np.array_equal(values, ds.read(field)[idx]), (name, field)
    described = json.loads(pq.read_schema(files[0]).metadata[b"grasp_factory"])
    assert described["version_id"] == ds.version and described["split"] == "object_wise"
    assert described["fields"]["depth_ims_tf_table"] == {"dtype": "float32", "shape": [32, 32, 1]}
    assert json.loads((exported / "metadata.json").read_text())["exported_from"]["version_id"] == ds.version


def test_hugging_face_datasets_loads_it_both_ways(tiny_dataset, exported, tmp_path, monkeypatch) -> None:
    """The real `datasets` package, offline: load_dataset("parquet", data_files=…) and load_dataset(folder), whose
    card names the splits, give the dataset's images, labels and indices."""
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    datasets = pytest.importorskip("datasets")

    ds = Dataset(tiny_dataset)
    train, val = ds.split("object_wise")
    files = {name: str(exported / "data" / f"{name}-*.parquet") for name in ("train", "validation")}
    by_files = datasets.load_dataset("parquet", data_files=files, cache_dir=str(tmp_path / "a"))
    by_card = datasets.load_dataset(str(exported), cache_dir=str(tmp_path / "b"))
    for loaded in (by_files, by_card):
        assert set(loaded) == {"train", "validation"}
        for name, idx in (("train", train), ("validation", val)):
            rows = loaded[name].with_format("numpy")[:]
            assert np.array_equal(rows[INDEX_COLUMN], idx)
            images = np.asarray(rows["depth_ims_tf_table"])
            assert images.shape == (len(idx), 32, 32, 1) and images.dtype == np.float32
            assert np.array_equal(images, ds.read("depth_ims_tf_table")[idx])
            assert np.array_equal(rows["robust_ferrari_canny"], ds.read("robust_ferrari_canny")[idx])


def test_refusals_leave_nothing_behind(tiny_dataset, exported, tmp_path, monkeypatch) -> None:
    import factory.datasets.parquet_export as parquet

    with pytest.raises(ParquetTargetExists, match="already exists"):
        export_parquet(tiny_dataset, exported, progress=False)
    runner = CliRunner()
    base = ["export", str(tiny_dataset), str(tmp_path / "x")]
    wrong = runner.invoke(cli, [*base, "--format", "parquet", "--compression", "none"])
    assert wrong.exit_code == 2 and "Parquet files are zstd-compressed" in wrong.output
    wrong = runner.invoke(cli, [*base, "--format", "gqcnn", "--split", "image_wise"])
    assert wrong.exit_code == 2 and "--split is for --format parquet" in wrong.output

    def fail(self) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(parquet._PartFiles, "flush", fail)
    with pytest.raises(OSError, match="No space left"):
        export_parquet(tiny_dataset, tmp_path / "full", datapoints_per_file=10, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no target, no partial folder, no lock
