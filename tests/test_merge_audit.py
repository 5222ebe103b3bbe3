"""Merge, splits, versions, audit (against eight kinds of damage) and diff, on a real small job."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import zarr
from click.testing import CliRunner

from factory.cli import cli
from factory.core import numerics
from factory.core.errors import EXIT_BAD_INPUT
from factory.core.formats import NumericsRecord
from factory.core.storage import OutputStore
from factory.datasets.audit import audit_dataset, describe_numerics
from factory.datasets.dataset import Dataset, DatasetError, open_dataset
from factory.datasets.diff import diff_datasets
from factory.datasets.merge import MergeError, merge_job
from factory.generation.shards import read_shard


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_merge_concatenates_every_shard_in_generation_order(tiny_job, tiny_dataset) -> None:
    ds = open_dataset(tiny_dataset)
    store = OutputStore(str(tiny_job))
    shards = ds.meta["shards"]
    assert [(s["object_label"], s["pose_index"]) for s in shards] == sorted(
        (s["object_label"], s["pose_index"]) for s in shards
    )
    for i, s in enumerate(shards):
        original = read_shard(store, s["shard_id"], "zarr")
        rows = slice(s["start"], s["start"] + s["count"])
        for name in ("depth_ims_tf_table", "hand_poses", "robust_ferrari_canny", "obj_labels", "grasp_ids"):
            assert ds.read(name, rows.start, rows.stop).tobytes() == original[name].tobytes(), name
        assert (ds.read("pose_labels", rows.start, rows.stop) == i).all()
    images = ds.read("image_labels")
    assert (np.diff(images.astype(np.int64)) >= 0).all()  # Dex-Net's running image counter
    assert ds.num_datapoints == sum(s["count"] for s in shards)


def test_splits_are_seeded_and_disjoint_by_their_unit(tiny_dataset) -> None:
    ds = open_dataset(tiny_dataset)
    obj, pose = ds.read("obj_labels"), ds.read("pose_labels")
    for name, groups in (
        ("image_wise", np.arange(ds.num_datapoints)),
        ("stable_pose_wise", pose),
        ("object_wise", obj),
    ):
        train, val = ds.split(name)
        assert len(np.intersect1d(train, val)) == 0
        assert len(train) + len(val) == ds.num_datapoints
        assert not set(groups[train]) & set(groups[val]), name  # no group on both sides
    train, val = ds.split("image_wise")
    assert len(train) == pytest.approx(0.8 * ds.num_datapoints, abs=1)


def test_same_data_same_version_in_either_format(ray_session, tiny_job, tiny_dataset, tmp_path) -> None:
    """An HDF5 job of the same spec makes the same arrays: the merged datasets share their version id."""
    from conftest import TINY_JOB

    from factory.core.spec import parse_spec
    from factory.generation.scheduler import run_job

    job = tmp_path / "h5job"
    result = run_job(parse_spec({**TINY_JOB, "storage": {"format": "hdf5"}}), str(job), progress=False)
    assert result.ok
    h5 = merge_job(str(job), tmp_path / "h5ds", fmt="hdf5", progress=False)
    a, b = open_dataset(tiny_dataset), open_dataset(h5.dataset)
    assert b.meta["storage"]["virtual"] is True
    for name in a.fields:
        assert a.read(name).tobytes() == b.read(name).tobytes(), name
    again = merge_job(str(job), tmp_path / "h5ds-again", fmt="zarr", progress=False)
    # Storage is not in the config hash, so the shard ids and arrays, and with them the version, are the Zarr job's:
    # same shards → same version, whatever the job's and the dataset's format.
    assert again.version_id == h5.version_id == a.version
    assert audit_dataset(h5.dataset).ok
    # The virtual datasets point at the shards by relative path: job and dataset can move together.
    moved = tmp_path / "moved"
    moved.mkdir()
    (tmp_path / "h5job").rename(moved / "h5job")
    (tmp_path / "h5ds").rename(moved / "h5ds")
    b.close()
    c = open_dataset(moved / "h5ds")
    assert c.read("depth_ims_tf_table").tobytes() == a.read("depth_ims_tf_table").tobytes()
    c.close()
    # The dataset folder copied without its job: HDF5 would read every row as zeros. Refused at open, naming the
    # shard files; audit names them too.
    alone = _copy(moved / "h5ds", tmp_path / "alone")
    shard_files = sorted(f"{s.shard_id}.h5" for s in c.record.shards if s.count)  # what the virtual datasets read
    with pytest.raises(DatasetError, match=rf"{len(shard_files)} shard file\(s\).*missing.*{shard_files[0]}"):
        open_dataset(alone)
    for command in (["stats", str(alone)], ["diff", str(alone), str(moved / "h5ds")]):
        result = CliRunner().invoke(cli, command)
        assert result.exit_code == EXIT_BAD_INPUT and shard_files[0] in result.output, command
    report = audit_dataset(alone)
    assert any(shard_files[0] in p for p in report.checks["schema"]), report.render()
    # A job shard edited in place with h5py: the rows it serves no longer match their block digests.
    with h5py.File(moved / "h5job" / "shards" / shard_files[0], "r+") as f:
        f["robust_ferrari_canny"][0] += np.float32(0.01)
    with open_dataset(moved / "h5ds") as edited, pytest.raises(DatasetError, match="robust_ferrari_canny.*digest"):
        edited.read("robust_ferrari_canny")
    result = CliRunner().invoke(cli, ["stats", str(moved / "h5ds")])
    assert result.exit_code == EXIT_BAD_INPUT and "robust_ferrari_canny" in result.output


def test_merge_refuses_missing_shards_unless_partial(tiny_job, tmp_path) -> None:
    job = _copy(tiny_job, tmp_path / "job")
    victim = sorted((job / "manifests").glob("*.json"))[0]
    victim.unlink()
    with pytest.raises(MergeError, match=f"shard {victim.stem}"):
        merge_job(str(job), tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()
    result = merge_job(str(job), tmp_path / "ds", allow_partial=True, progress=False)
    assert any(victim.stem in m for m in result.missing)
    assert json.loads((tmp_path / "ds" / "dataset.json").read_text())["missing"] == list(result.missing)


def test_merge_never_overwrites(tiny_job, tiny_dataset) -> None:
    with pytest.raises(MergeError, match="already exists"):
        merge_job(str(tiny_job), tiny_dataset, progress=False)


def test_clean_dataset_audits_ok_and_reproduces(tiny_dataset) -> None:
    report = audit_dataset(tiny_dataset, reproduce=2)
    assert report.ok, report.render()
    assert "reproduce 2 shard(s)" in report.checks


def test_only_reproduce_catches_altered_data_with_consistent_records(tiny_dataset_concatenated, tmp_path) -> None:
    """One depth pixel of every non-empty shard changed, and every record rewritten to match (the block checksums,
    the shards' digests in dataset.json and in their manifests, the version id): every check of the folder passes,
    and only regenerating a shard from its job finds the change. (The concatenated layout, where the change is one
    write; the comparison with the regenerated shard reads through the same `Dataset.read` in either layout.)"""
    from factory.core.formats import write_file
    from factory.core.hashing import array_digest
    from factory.core.layout import CHECKSUMS_FILE, DATASET_FILE, MANIFEST_DIR
    from factory.datasets.dataset import version_id

    field = "depth_ims_tf_table"
    ds_dir = _copy(tiny_dataset_concatenated, tmp_path / "ds")
    with open_dataset(ds_dir) as ds:
        shards = ds.record.shards
        altered = [s for s in shards if s.count]
        # --reproduce picks shards at random; one more than the empty ones (nothing to alter there) is sure to
        # include an altered one.
        picks = len(shards) - len(altered) + 1
        assert altered
        images = zarr.open_group(str(ds_dir / "data.zarr"), mode="r+", use_consolidated=False)[field]
        for s in altered:
            image = np.asarray(images[s.start])
            image[0, 0, 0] += np.float32(0.001)  # 1 mm: a plausible depth, not a corrupt one
            images[s.start] = image
    with Dataset(ds_dir, verify=False) as ds:  # the records are forged to match below
        rows = []
        for s in shards:  # (an empty shard's digest comes out as it was)
            digest = array_digest(ds.read(field, s.start, s.start + s.count))
            rows.append(s.model_copy(update={"arrays": {**s.arrays, field: digest}}))
            manifest = ds.manifest(s.shard_id)
            arrays = {**manifest.arrays, field: manifest.arrays[field].model_copy(update={"sha256": digest})}
            write_file(ds_dir / MANIFEST_DIR / f"{s.shard_id}.json", manifest.model_copy(update={"arrays": arrays}))
        checksums = ds.checksums()
        n, block = ds.num_datapoints, checksums.block_rows
        blocks = tuple(ds.digest(ds.read(field, b, min(b + block, n))) for b in range(0, n, block))
        assert blocks != checksums.blocks[field]
        write_file(
            ds_dir / CHECKSUMS_FILE, checksums.model_copy(update={"blocks": {**checksums.blocks, field: blocks}})
        )
        version = version_id(ds.record.config_hash, rows, ds.record.splits)
        write_file(ds_dir / DATASET_FILE, ds.record.model_copy(update={"shards": tuple(rows), "version_id": version}))

    plain = audit_dataset(ds_dir)
    assert plain.ok, plain.render()
    assert CliRunner().invoke(cli, ["audit", str(ds_dir)]).exit_code == 0
    reproduced = audit_dataset(ds_dir, reproduce=picks)
    check = f"reproduce {picks} shard(s)"
    assert [name for name, found in reproduced.checks.items() if found] == [check]
    problems = reproduced.checks[check]
    altered_ids = {s.shard_id for s in altered}
    assert 1 <= len(problems) <= picks
    for problem in problems:
        # Naming where the shard was made and where regenerated: a CPU of another kind is the first suspect.
        here = describe_numerics(NumericsRecord(**numerics.state()))
        found = re.fullmatch(
            rf"shard (\S+): '{field}' differs when regenerated \(made on (.+); regenerated on (.+)\)", problem
        )
        assert found and found[1] in altered_ids, problem
        assert found[2] == found[3] == here, problem


def _chunk_files(ds_dir: Path, field: str) -> list[Path]:
    """The chunk files of ``field``: the concatenated array's, or (in the shard layout) every shard's."""
    data = ds_dir / "data.zarr"
    return sorted(
        p for p in data.rglob("*") if p.is_file() and p.name != "zarr.json" and field in p.relative_to(data).parts
    )


def _flip_byte(ds: Path) -> None:
    chunk = _chunk_files(ds, "depth_ims_tf_table")[0]
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0x5A
    chunk.write_bytes(bytes(data))


def _truncate_chunk(ds: Path) -> None:
    chunk = _chunk_files(ds, "hand_poses")[0]
    chunk.write_bytes(chunk.read_bytes()[:7])


def _edit_dataset_json(ds: Path, edit) -> None:
    meta = json.loads((ds / "dataset.json").read_text())
    edit(meta)
    (ds / "dataset.json").write_text(json.dumps(meta))


def _missing_shard(ds: Path) -> None:
    _edit_dataset_json(ds, lambda m: m["shards"].pop(1))


def _edited_manifest(ds: Path) -> None:
    path = sorted((ds / "manifests").glob("*.json"))[0]
    m = json.loads(path.read_text())
    m["arrays"]["hand_poses"]["sha256"] = "0" * 64
    path.write_text(json.dumps(m))


def _duplicated_shard(ds: Path) -> None:
    _edit_dataset_json(ds, lambda m: m["shards"].insert(1, dict(m["shards"][0])))


def _wrong_dtype(ds: Path) -> None:
    group = zarr.open_group(str(ds / "data.zarr"), mode="r+", use_consolidated=False)
    if "collision_free" not in group:  # the shard layout: one (non-empty) shard's array
        first = next(s["shard_id"] for s in json.loads((ds / "dataset.json").read_text())["shards"] if s["count"])
        group = group["shards"][first]
    values = np.asarray(group["collision_free"][...]).astype(np.float32)
    del group["collision_free"]
    group.create_array("collision_free", data=values, chunks=(1000,))


def _index_gap(ds: Path) -> None:
    def shift(m):
        m["shards"][-1]["start"] += 3

    _edit_dataset_json(ds, shift)


def _config_mismatch(ds: Path) -> None:
    path = sorted((ds / "manifests").glob("*.json"))[-1]
    m = json.loads(path.read_text())
    m["config_hash"] = "f" * 64
    path.write_text(json.dumps(m))


DAMAGE = [
    ("flipped byte in a chunk", _flip_byte, "checksums"),
    ("truncated chunk", _truncate_chunk, "checksums"),
    ("missing shard", _missing_shard, "counts"),
    ("edited manifest", _edited_manifest, "manifests"),
    ("duplicated shard", _duplicated_shard, "duplicates"),
    ("wrong dtype", _wrong_dtype, "schema"),
    ("index gap", _index_gap, "index continuity"),
    ("config mismatch", _config_mismatch, "one config"),
]


@pytest.mark.parametrize("layout", ["shards", "concatenated"])
@pytest.mark.parametrize(("kind", "damage", "check"), DAMAGE, ids=[d[0] for d in DAMAGE])
def test_audit_catches_damage(request, tmp_path, kind, damage, check, layout) -> None:
    source = request.getfixturevalue("tiny_dataset" if layout == "shards" else "tiny_dataset_concatenated")
    ds = _copy(source, tmp_path / "ds")
    damage(ds)
    report = audit_dataset(ds)
    assert not report.ok
    assert report.checks.get(check), report.render()
    result = CliRunner().invoke(cli, ["audit", str(ds)])
    assert result.exit_code == 1 and "FAIL" in result.output


def test_diff_names_config_counts_and_objects(tiny_job, tiny_dataset, tmp_path) -> None:
    """A partial merge without every shard of one object differs from the full dataset in exactly that object and
    the counts it takes with it, under the same config."""
    full = open_dataset(tiny_dataset)
    shards = full.record.shards
    victim = shards[-1].object_id
    gone = [s for s in shards if s.object_id == victim]
    job = _copy(tiny_job, tmp_path / "job")
    for s in gone:  # without its manifest a shard is not committed: the merge leaves it out
        (job / "manifests" / f"{s.shard_id}.json").unlink()
    partial = open_dataset(merge_job(str(job), tmp_path / "ds", allow_partial=True, progress=False).dataset)
    objects = len({s.object_id for s in shards})
    diffs = diff_datasets(full, partial)
    assert diffs["objects"] == [f"only in A (1): {victim}"]
    assert diffs["counts"] == [
        f"datapoints: {full.num_datapoints} → {full.num_datapoints - sum(s.count for s in gone)}",
        f"shards: {len(shards)} → {len(shards) - len(gone)}",
        f"objects: {objects} → {objects - 1}",
    ]
    assert diffs["config"] == []
    assert diff_datasets(partial, full)["objects"] == [f"only in B (1): {victim}"]
    result = CliRunner().invoke(cli, ["diff", str(tiny_dataset), str(partial.root)])
    assert result.exit_code == 0
    assert f"\nobjects: \n  only in A (1): {victim}\n" in result.output and "identical data" not in result.output
    result = CliRunner().invoke(cli, ["diff", str(tiny_dataset), str(tiny_dataset)])
    assert result.exit_code == 0 and "identical data" in result.output and "\nobjects: same\n" in result.output


def test_diff_reads_a_config_recorded_before_the_sampler_fields_as_the_behaviour_it_was_made_with() -> None:
    """A dataset merged before grasps.sampler and grasps.contact_model existed records neither; beside one that
    records the same behaviour explicitly its config is the same, and beside today's defaults it differs in them."""
    from factory.core.spec import parse_spec
    from factory.core.spec_files import spec_differences
    from factory.datasets.diff import resolved_config

    base = {"name": "d", "seed": 3}
    explicit = parse_spec({**base, "grasps": {"sampler": "factory", "contact_model": "mesh"}}).model_dump(mode="json")
    old = json.loads(json.dumps(explicit))
    del old["grasps"]["sampler"], old["grasps"]["contact_model"]
    assert spec_differences(old, explicit) != []  # the files differ in the fields they hold
    assert spec_differences(resolved_config(old, "A"), resolved_config(explicit, "B")) == []
    today = parse_spec(base).model_dump(mode="json")
    assert spec_differences(resolved_config(old, "A"), resolved_config(today, "B")) == [
        "grasps.contact_model: 'mesh' → 'sdf'",
        "grasps.sampler: 'factory' → 'dexnet'",
    ]
    assert resolved_config({"seed": "x"}, "A") == {"seed": "x"}  # not a spec: compared as recorded


def test_diff_tells_another_mesh_under_the_same_object_id() -> None:
    """Two jobs name their objects alike (p00000, …): the same id with another content hash is another object; an
    id whose mesh one side does not record (an import) is not called different."""
    from factory.datasets.diff import object_differences

    a = {"p00000": "sha256:aa", "p00001": "sha256:bb", "p00002": "sha256:cc", "p00003": "id:p00003"}
    b = {"p00000": "sha256:aa", "p00001": "sha256:b2", "p00003": "sha256:dd", "p00004": "sha256:ee"}
    assert object_differences(a, b) == [
        "only in A (1): p00002",
        "only in B (1): p00004",
        "another object under the same id (1 of 3): p00001",
    ]
    assert object_differences(a, a) == []


def test_an_imported_gqcnn_dataset_audits_ok(tiny_dataset, tmp_path) -> None:
    from factory.datasets.gqcnn.export import export_gqcnn
    from factory.datasets.gqcnn.importer import import_gqcnn

    export_gqcnn(tiny_dataset, tmp_path / "gq", progress=False)
    imported = import_gqcnn(tmp_path / "gq", tmp_path / "imp", progress=False)
    report = audit_dataset(imported)
    assert report.ok, report.render()
    diffs = diff_datasets(open_dataset(tiny_dataset), open_dataset(imported))
    assert diffs["objects"] == [] and diffs["label statistics"] == []


def test_merge_names_a_damaged_shard_as_corrupt_data(tiny_job, tmp_path) -> None:
    from factory.core.errors import EXIT_BAD_INPUT, CorruptDataError

    job = _copy(tiny_job, tmp_path / "job")
    chunk = next(p for p in sorted((job / "shards").rglob("c/*")) if p.is_file() and p.stat().st_size > 8)
    shard = next(part for part in chunk.parts if part.endswith(".zarr"))
    chunk.write_bytes(chunk.read_bytes()[:5])  # truncated, as by a full disk
    with pytest.raises(CorruptDataError, match=rf"{shard}.*`factory resume` regenerates it"):
        merge_job(str(job), tmp_path / "ds", progress=False)
    result = CliRunner().invoke(cli, ["merge", str(job), "--dataset", str(tmp_path / "ds2"), "--no-progress"])
    assert result.exit_code == EXIT_BAD_INPUT and shard in result.output and not (tmp_path / "ds2").exists()


def test_the_audits_key_and_split_checks_agree_with_their_definitions() -> None:
    """The packed-key distinct count against numpy's row-wise unique, for ranges that pack (or not) into 63 bits;
    the partition check against a split that repeats, drops or strays outside the datapoints."""
    from factory.datasets.audit import _distinct_rows
    from factory.datasets.dataset import partitions

    rng = np.random.default_rng(0)
    for high in (3, 50, 2**20, 2**40):  # 2**40 × 4 columns does not pack: the row-wise path
        for n in (0, 1, 17, 400):
            cols = [rng.integers(0, high, n) for _ in range(4)]
            want = len(np.unique(np.stack(cols, axis=1), axis=0)) if n else 0
            assert _distinct_rows(cols) == want, (high, n)
    perm = rng.permutation(100)
    assert partitions(np.sort(perm[:70]), np.sort(perm[70:]), 100)
    assert not partitions(perm[:70], perm[69:], 100)  # one index twice
    assert not partitions(perm[:70], np.r_[perm[71:], perm[0]], 100)  # one missing, one repeated
    assert not partitions(perm[:70], np.r_[perm[70:99], 100], 100)  # one outside 0 … n − 1


def test_a_killed_builds_partial_folder_is_removed_by_the_next_build(tiny_job, tmp_path, capsys) -> None:
    """A merge killed mid-build leaves ``.<name>.partial-*``; the next build into that location (merge, import or
    export: each holds the location's lock, under which alone partial folders are made) removes it, naming it."""
    for name in ("ds", "gq"):
        leftover = tmp_path / f".{name}.partial-0badf00d"
        (leftover / "data.zarr").mkdir(parents=True)
        (leftover / "data.zarr" / "junk").write_bytes(b"\0" * 100)
    other = tmp_path / ".other.partial-0badf00d"  # another location's: not this build's to remove
    other.mkdir()
    merge_job(str(tiny_job), tmp_path / "ds", progress=False)
    from factory.datasets.gqcnn.export import export_gqcnn

    export_gqcnn(tmp_path / "ds", tmp_path / "gq", progress=False)
    err = capsys.readouterr().err
    assert (
        f"removed {tmp_path / '.ds.partial-0badf00d'}" in err and f"removed {tmp_path / '.gq.partial-0badf00d'}" in err
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.partial-0badf00d", "ds", "gq"]


def test_merging_a_folder_without_a_job_is_not_found(tmp_path) -> None:
    """Exit 4, as `status` and `resume` answer the same folder, not 1 (refused)."""
    from factory.core.errors import EXIT_NOT_FOUND

    for args in (
        ["merge", str(tmp_path / "nojob"), "--dataset", str(tmp_path / "ds")],
        ["status", str(tmp_path / "nojob")],
    ):
        result = CliRunner().invoke(cli, args)
        assert result.exit_code == EXIT_NOT_FOUND and "nojob" in result.output, (args, result.output)
    assert not (tmp_path / "ds").exists()
