"""Format-2 shard manifests: the sha256 of every stored file, so that merge and audit verify a shard by hashing its
bytes instead of decoding it, and ``audit --deep`` still decodes. The digests are checked here against hashlib
over the files on disk, not against the writer's own record."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from factory.cli import cli
from factory.core.formats import ShardManifest, parse
from factory.core.spec import StorageSpec
from factory.core.storage import DamagedFile, OutputStore
from factory.datasets.audit import audit_dataset
from factory.datasets.dataset import open_dataset
from factory.datasets.merge import merge_job
from factory.generation.shards import read_shard, verify_shard, write_shard


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _arrays(n: int = 250) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    depth = rng.random((n, 8, 8, 1), dtype=np.float32)
    depth[3, 0, 0, 0], depth[7, 1, 1, 0] = np.nan, np.inf
    return {"depth": depth, "label": np.arange(n, dtype=np.uint32), "empty_rows": np.zeros((n, 2), np.float64)}


def test_a_local_zarr_shard_records_every_stored_file(tmp_path) -> None:
    store = OutputStore(str(tmp_path / "out"))
    written = write_shard(store, "s", _arrays(), StorageSpec(datapoints_per_chunk=100), {"k": 1})
    assert written.stored is not None
    on_disk = _tree(tmp_path / "out" / "shards" / "s.zarr")
    # Every file, metadata included, and nothing else: 3 chunks of the two non-zero arrays (the all-zero array's
    # chunks are not stored) and four zarr.json.
    assert written.stored.files == {rel: hashlib.sha256(data).hexdigest() for rel, data in on_disk.items()}
    assert sum(rel.endswith("zarr.json") for rel in on_disk) == 4 and len(on_disk) == 4 + 2 * 3
    assert written.stored.nonfinite == {"depth": 2, "empty_rows": 0}  # the float arrays only
    assert verify_shard(store, "s", "zarr", written.arrays, written.stored) == []


@pytest.mark.parametrize("fmt", ["hdf5"])
def test_other_shards_record_no_stored_files(tmp_path, fmt) -> None:
    written = write_shard(OutputStore(str(tmp_path)), "s", _arrays(), StorageSpec(format=fmt), {})
    assert written.stored is None


def test_a_shard_with_stored_files_is_checked_file_by_file(tmp_path) -> None:
    store = OutputStore(str(tmp_path / "out"))
    written = write_shard(store, "s", _arrays(), StorageSpec(datapoints_per_chunk=100), {})
    folder = tmp_path / "out" / "shards" / "s.zarr"
    where = store.url("shards/s.zarr")

    def problems() -> list[str]:
        return verify_shard(store, "s", "zarr", written.arrays, written.stored)

    chunk = folder / "depth" / "c" / "1" / "0" / "0" / "0"
    original = chunk.read_bytes()
    chunk.write_bytes(original[:-1] + bytes([original[-1] ^ 1]))
    assert problems() == [
        f"{where}: array 'depth' file depth/c/1/0/0/0 does not match its sha256 in the manifest ({len(original)} bytes)"
    ]
    chunk.unlink()
    assert problems() == [f"{where}: array 'depth' file depth/c/1/0/0/0 missing"]
    chunk.write_bytes(original)
    (folder / "label" / "c" / "9").write_bytes(b"x")
    assert problems() == [f"{where}: array 'label' file label/c/9 was not written with the shard"]
    (folder / "label" / "c" / "9").unlink()
    assert problems() == []
    shutil.rmtree(folder)
    assert problems() == [f"{where}: shard missing"]


def test_the_manifest_format_says_whether_stored_files_are_recorded(tiny_job) -> None:
    path = next((tiny_job / "manifests").glob("*.json"))
    raw = json.loads(path.read_text())
    assert raw["version"] == 2 and set(raw["stored"]) == {"files", "nonfinite"}
    parse(ShardManifest, raw, "m")
    with pytest.raises(DamagedFile, match=r"stored: format 2 records it and format 1 does not \(this one: format 1"):
        parse(ShardManifest, {**raw, "version": 1}, "m")
    bare = {k: v for k, v in raw.items() if k != "stored"}
    with pytest.raises(DamagedFile, match=r"\(this one: format 2\)"):
        parse(ShardManifest, bare, "m")
    parse(ShardManifest, {**bare, "version": 1}, "m")


def _as_format_1(job: Path, target: Path) -> Path:
    """A copy of ``job`` whose manifests are format 1 (no stored files): what a job made before them holds."""
    shutil.copytree(job, target)
    for path in (target / "manifests").glob("*.json"):
        raw = json.loads(path.read_text())
        del raw["stored"]
        path.write_text(json.dumps({**raw, "version": 1}))
    return target


def test_stored_and_decoded_verification_give_the_same_dataset(tiny_job, tiny_dataset, tmp_path) -> None:
    old = merge_job(str(_as_format_1(tiny_job, tmp_path / "job1")), tmp_path / "ds1", progress=False)
    new, ds1 = open_dataset(tiny_dataset), open_dataset(old.dataset)
    assert old.layout == "shards" and new.version == ds1.version
    for name in new.fields:
        assert new.read(name).tobytes() == ds1.read(name).tobytes(), name
    manifests = {p.stem: json.loads(p.read_text()) for p in (tiny_job / "manifests").glob("*.json")}
    for row in new.record.shards:  # each row binds its manifest's stored files: their canonical JSON's sha256
        stored = manifests[row.shard_id]["stored"]
        canonical = json.dumps(stored, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
        assert row.stored == hashlib.sha256(canonical.encode()).hexdigest()
    assert all(row.stored is None for row in ds1.record.shards)
    assert audit_dataset(old.dataset).ok and audit_dataset(old.dataset, deep=True).ok
    concatenated = merge_job(str(tiny_job), tmp_path / "cat", progress=False, layout="concatenated")
    assert all(row.stored is None for row in open_dataset(concatenated.dataset).record.shards)


def _first_chunk(shard: Path, array: str) -> Path:
    return next(p for p in sorted((shard / array).rglob("*")) if p.is_file() and p.name != "zarr.json")


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", ["chunk", "group metadata"])
def test_merge_refuses_a_shard_whose_stored_bytes_changed(tiny_job, tmp_path, damage) -> None:
    job = tmp_path / "job"
    shutil.copytree(tiny_job, job)
    manifest = parse(ShardManifest, next((job / "manifests").glob("*.json")).read_bytes(), "m")
    shard = job / "shards" / f"{manifest.shard_id}.zarr"
    if damage == "chunk":  # depth images: the merge does not decode them, so only the digest can see this
        target, said = (
            _first_chunk(shard, "depth_ims_tf_table"),
            "array 'depth_ims_tf_table' file depth_ims_tf_table/c/",
        )
        _flip(target)
    else:
        target, said = shard / "zarr.json", "file zarr.json does not match its sha256"
        meta = json.loads(target.read_text())
        meta["attributes"]["job"] = "another"
        target.write_text(json.dumps(meta))
    with pytest.raises(DamagedFile, match=f"{manifest.shard_id}.zarr: .*{said}"):
        merge_job(str(job), tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()


def _copy(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)  # real copies: the job's hard-linked files stay intact
    return target


def _first_row(ds_dir: Path):
    return next(r for r in open_dataset(ds_dir).record.shards if r.count)


def test_audit_hashes_stored_files_and_decodes_a_shard_that_changed(tiny_dataset, tmp_path) -> None:
    ds_dir = _copy(tiny_dataset, tmp_path / "ds")
    row = _first_row(ds_dir)
    _flip(_first_chunk(ds_dir / "data.zarr" / "shards" / row.shard_id, "depth_ims_tf_table"))
    for deep in (False, True):
        problems = audit_dataset(ds_dir, deep=deep).checks["checksums"]
        decoded = f"{ds_dir}: shard {row.shard_id} field 'depth_ims_tf_table': sha256 mismatch"
        hashed = [p for p in problems if "does not match its sha256 in the manifest" in p]
        # Hashing finds the file; the shard is then decoded to name what changed. --deep only decodes.
        assert decoded in problems and len(problems) == (1 if deep else 2), problems
        assert [row.shard_id in p and "depth_ims_tf_table/c/" in p for p in hashed] == ([] if deep else [True])


def _forge(ds_dir: Path, row, in_dataset_json: bool) -> None:
    """Change a depth image chunk of ``row``'s shard and rewrite the dataset's copy of its manifest to the new
    bytes' sha256 (and, ``in_dataset_json``, dataset.json's binding of that manifest too)."""
    chunk = _first_chunk(ds_dir / "data.zarr" / "shards" / row.shard_id, "depth_ims_tf_table")
    _flip(chunk)
    path = ds_dir / "manifests" / f"{row.shard_id}.json"
    raw = json.loads(path.read_text())
    rel = chunk.relative_to(ds_dir / "data.zarr" / "shards" / row.shard_id).as_posix()
    raw["stored"]["files"][rel] = hashlib.sha256(chunk.read_bytes()).hexdigest()
    path.write_text(json.dumps(raw))
    if in_dataset_json:
        record = json.loads((ds_dir / "dataset.json").read_text())
        canonical = json.dumps(raw["stored"], sort_keys=True, separators=(",", ":"), ensure_ascii=False)
        [mine] = [s for s in record["shards"] if s["shard_id"] == row.shard_id]
        mine["stored"] = hashlib.sha256(canonical.encode()).hexdigest()
        (ds_dir / "dataset.json").write_text(json.dumps(record))


def test_a_manifest_rewritten_to_match_changed_bytes_is_caught(tiny_dataset, tmp_path) -> None:
    """A manifest dataset.json does not bind is not trusted: the shard is decoded against dataset.json's digests."""
    ds_dir = _copy(tiny_dataset, tmp_path / "ds")
    row = _first_row(ds_dir)
    _forge(ds_dir, row, in_dataset_json=False)
    report = audit_dataset(ds_dir)
    assert any(f"manifest of shard {row.shard_id} does not match" in p for p in report.checks["manifests"])
    assert any(
        f"shard {row.shard_id} field 'depth_ims_tf_table': sha256 mismatch" in p for p in report.checks["checksums"]
    )


def test_deep_decodes_what_hashing_trusts(tiny_dataset, tmp_path) -> None:
    """The contract of the two depths: without --deep the stored digests a merge bound into dataset.json are
    trusted (a forgery that rewrites the bytes, the manifest and dataset.json consistently is not seen); --deep
    decodes every array against the digests of the data itself, which such a forgery cannot change without
    changing the version id."""
    ds_dir = _copy(tiny_dataset, tmp_path / "ds")
    row = _first_row(ds_dir)
    _forge(ds_dir, row, in_dataset_json=True)
    assert audit_dataset(ds_dir).checks["checksums"] == []
    deep = audit_dataset(ds_dir, deep=True).checks["checksums"]
    assert deep == [f"{ds_dir}: shard {row.shard_id} field 'depth_ims_tf_table': sha256 mismatch"]
    result = CliRunner().invoke(cli, ["audit", str(ds_dir), "--deep", "--json", "--no-progress"])
    assert result.exit_code == 1 and json.loads(result.stdout)["deep"] is True


def test_non_finite_values_are_reported_from_the_writers_count(tiny_job, tmp_path) -> None:
    """A shard with NaNs, committed as the job would (its manifest from write_shard's record): the audit reports
    them from the manifest without decoding, and --deep counts them again."""
    job = _copy(tiny_job, tmp_path / "job")
    path = next(p for p in sorted((job / "manifests").glob("*.json")) if json.loads(p.read_text())["datapoints"])
    raw = json.loads(path.read_text())
    store = OutputStore(str(job))
    sid = raw["shard_id"]
    arrays = {name: np.array(a) for name, a in read_shard(store, sid, "zarr").items()}
    arrays["robust_ferrari_canny"][:3] = np.nan
    storage = StorageSpec.model_validate(raw["config"]["storage"])
    attrs = json.loads((job / "shards" / f"{sid}.zarr" / "zarr.json").read_text())["attributes"]
    written = write_shard(store, sid, arrays, storage, attrs)
    assert written.stored is not None
    raw["arrays"] = {k: v.to_json() for k, v in written.arrays.items()}
    raw["stored"] = written.stored.model_dump()
    path.write_text(json.dumps(raw))
    ds = merge_job(str(job), tmp_path / "ds", progress=False).dataset
    for deep in (False, True):
        [problem] = audit_dataset(ds, deep=deep).checks["finite values"]
        assert sid in problem and "'robust_ferrari_canny'" in problem and "3 NaN" in problem
