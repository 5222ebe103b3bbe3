"""The shard layout of a dataset (format 3): the same data as the concatenated layout, placed by hard link or copy,
verified as it is read."""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from factory.cli import cli
from factory.datasets.audit import audit_dataset
from factory.datasets.dataset import DamagedData, open_dataset
from factory.datasets.merge import MergeError, merge_job
from factory.datasets.shard_layout import _link


def _files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file())


def test_both_layouts_hold_the_same_data_and_version(tiny_dataset, tiny_dataset_concatenated) -> None:
    a, b = open_dataset(tiny_dataset), open_dataset(tiny_dataset_concatenated)
    assert (a.layout, b.layout) == ("shards", "concatenated")
    assert a.version == b.version and a.record.format_version == b.record.format_version == 3
    # A range that starts and ends inside shards and crosses several boundaries.
    starts = [s.start for s in a.record.shards if s.count]
    lo, hi = starts[1] - 7, starts[-1] + 5
    for name in a.fields:
        whole_a, whole_b = a.read(name), b.read(name)
        assert whole_a.dtype == whole_b.dtype and whole_a.shape == whole_b.shape == (
            a.num_datapoints,
            *a.fields[name]["shape"],
        )
        assert whole_a.tobytes() == whole_b.tobytes(), name
        assert a.read(name, lo, hi).tobytes() == b.read(name, lo, hi).tobytes(), name
    assert audit_dataset(tiny_dataset).ok
    assert audit_dataset(tiny_dataset_concatenated).ok


def test_shards_are_hard_links_to_the_job_files_unless_copied(tiny_job, tiny_dataset, tmp_path) -> None:
    rows = open_dataset(tiny_dataset).record.shards
    for row in rows:
        placed = tiny_dataset / "data.zarr" / "shards" / row.shard_id
        source = tiny_job / "shards" / f"{row.shard_id}.zarr"
        assert [p.relative_to(placed) for p in _files(placed)] == [p.relative_to(source) for p in _files(source)]
        assert all(os.path.samefile(p, source / p.relative_to(placed)) for p in _files(placed))
    copied = merge_job(str(tiny_job), tmp_path / "copied", progress=False, links=False)
    assert copied.layout == "shards" and copied.version_id == open_dataset(tiny_dataset).version
    for row in rows:
        placed = tmp_path / "copied" / "data.zarr" / "shards" / row.shard_id
        source = tiny_job / "shards" / f"{row.shard_id}.zarr"
        for p in _files(placed):
            assert not os.path.samefile(p, source / p.relative_to(placed))
            assert p.read_bytes() == (source / p.relative_to(placed)).read_bytes()


def test_files_are_written_where_links_cannot_be_made(tiny_job, tmp_path, monkeypatch) -> None:
    real_link = os.link

    def cross_device(src, dst, *args, **kwargs):  # as if the job output were on another file system
        if "/data.zarr/shards/" in str(dst):
            raise OSError(errno.EXDEV, "Invalid cross-device link")
        return real_link(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "link", cross_device)
    result = merge_job(str(tiny_job), tmp_path / "ds", progress=False)
    assert result.layout == "shards"
    for p in _files(tmp_path / "ds" / "data.zarr" / "shards"):
        assert os.stat(p).st_nlink == 1
    assert audit_dataset(tmp_path / "ds").ok


def test_a_link_to_a_file_replaced_since_it_was_read_is_refused(tmp_path) -> None:
    source, target = tmp_path / "chunk", tmp_path / "placed"
    source.write_bytes(b"verified bytes")
    st = os.stat(source)
    replacement = tmp_path / "new"
    replacement.write_bytes(b"other bytes")
    os.replace(replacement, source)  # a new file under the old name, as a rewrite would leave it
    with pytest.raises(ValueError, match="was replaced while the merge read it"):
        _link(str(source), str(target), (st.st_dev, st.st_ino))
    assert not target.exists()


def _flip_a_hand_poses_byte(ds_dir: Path):
    """Flip one bit in the stored hand_poses chunk of the first non-empty shard of ``ds_dir``; return its row."""
    row = next(r for r in open_dataset(ds_dir).record.shards if r.count)
    chunk = next(
        p for p in _files(ds_dir / "data.zarr" / "shards" / row.shard_id / "hand_poses") if p.name != "zarr.json"
    )
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0x01
    chunk.write_bytes(bytes(data))
    return row


def test_a_read_returns_only_verified_rows(tiny_dataset, tmp_path) -> None:
    ds_dir = tmp_path / "ds"
    shutil.copytree(tiny_dataset, ds_dir)  # real copies: the job's files stay intact
    row = _flip_a_hand_poses_byte(ds_dir)
    ds = open_dataset(ds_dir)
    with pytest.raises(DamagedData, match=rf"shard {row.shard_id} field 'hand_poses'"):
        ds.read("hand_poses")
    assert len(ds.read("depth_ims_tf_table", row.start, row.start + row.count)) == row.count  # other fields read
    report = audit_dataset(ds_dir)
    assert [p for p in report.checks["checksums"] if row.shard_id in p and "'hand_poses'" in p], report.render()


def test_the_shard_layout_is_refused_where_it_cannot_be_made(tiny_job, tmp_path) -> None:
    with pytest.raises(MergeError, match="cannot merge in the shard layout: the dataset format is hdf5, not zarr"):
        merge_job(str(tiny_job), tmp_path / "h5", fmt="hdf5", progress=False, layout="shards")
    assert merge_job(str(tiny_job), tmp_path / "h5auto", fmt="hdf5", progress=False).layout == "concatenated"
    with pytest.raises(MergeError, match="unknown layout 'sideways'; expected one of auto, shards, concatenated"):
        merge_job(str(tiny_job), tmp_path / "x", progress=False, layout="sideways")
    assert not (tmp_path / "x").exists()


def test_cli_merge_names_the_layout(tiny_job, tmp_path) -> None:
    out = tmp_path / "ds"
    result = CliRunner().invoke(
        cli, ["merge", str(tiny_job), "--dataset", str(out), "--layout", "concatenated", "--json", "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["layout"] == "concatenated" and summary["seconds"] > 0
    record = json.loads((out / "dataset.json").read_text())
    assert record["format_version"] == 3 and "layout" not in record["storage"]  # the default is left unwritten
    result = CliRunner().invoke(cli, ["merge", str(tiny_job), "--dataset", str(tmp_path / "ds2")])
    assert result.exit_code == 0 and "shards layout" in result.output
    assert json.loads((tmp_path / "ds2" / "dataset.json").read_text())["storage"]["layout"] == "shards"


def _edited(tiny_dataset: Path, folder: Path, edit) -> Path:
    shutil.copytree(tiny_dataset, folder)
    meta = json.loads((folder / "dataset.json").read_text())
    edit(meta)
    (folder / "dataset.json").write_text(json.dumps(meta))
    return folder


def test_a_shard_layout_record_needs_format_3_and_zarr(tiny_dataset, tmp_path) -> None:
    from factory.datasets.dataset import DatasetError

    older = _edited(tiny_dataset, tmp_path / "v2", lambda m: m.update(format_version=2))
    hdf5 = _edited(tiny_dataset, tmp_path / "h5", lambda m: m["storage"].update(format="hdf5"))
    for folder, said in ((older, "format 2, zarr"), (hdf5, "format 3, hdf5")):
        with pytest.raises(DatasetError, match=rf"layout 'shards' needs format_version 3 .*\(this one: {said}\)"):
            open_dataset(folder)


def test_shards_are_verified_even_without_checksums_json(tiny_dataset, tmp_path) -> None:
    """The shard digests are in dataset.json: a missing checksums.json is reported, and a damaged shard still is."""
    ds_dir = tmp_path / "ds"
    shutil.copytree(tiny_dataset, ds_dir)
    (ds_dir / "checksums.json").unlink()
    row = _flip_a_hand_poses_byte(ds_dir)
    problems = audit_dataset(ds_dir).checks["checksums"]
    assert "checksums.json missing" in " ".join(problems)
    assert [p for p in problems if row.shard_id in p and "'hand_poses'" in p], problems


def test_a_shard_replaced_during_the_merge_is_refused_naming_it(tiny_job, tmp_path, monkeypatch) -> None:
    import factory.datasets.shard_layout as layout

    real_link = os.link
    replaced = []

    def replace_then_link(src, dst, *args, **kwargs):  # another writer renames a new file over the source first
        if "/data.zarr/shards/" in str(dst) and not replaced:
            fresh = f"{src}.new"
            Path(fresh).write_bytes(Path(src).read_bytes())
            os.replace(fresh, src)
            replaced.append(src)
        return real_link(src, dst, *args, **kwargs)

    job = Path(shutil.copytree(tiny_job, tmp_path / "job"))
    monkeypatch.setattr(layout.os, "link", replace_then_link)
    with pytest.raises(MergeError, match=r"shards/\S+\.zarr: .* was replaced while the merge read it; merge again"):
        merge_job(str(job), tmp_path / "ds", progress=False)
    assert replaced and not (tmp_path / "ds").exists()
