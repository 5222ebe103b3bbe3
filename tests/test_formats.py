"""The persisted records (factory.core.formats), the one array digest, the config hash by job format, and the dataset
builder shared by merge and import."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr
from earlier_specs import EARLIER_GRIPPER, EARLIER_QUALITY

from factory.core import formats
from factory.core.errors import EXIT_BAD_INPUT, CorruptDataError, exit_code
from factory.core.formats import (
    ChecksumsRecord,
    DamagedRecord,
    DatasetRecord,
    ExportMetadata,
    JobRecord,
    LedgerRecord,
    ObjectManifest,
    PlanRecord,
    ShardManifest,
    StatsRecord,
    parse,
    read_record,
    write_file,
    write_record,
)
from factory.core.hashing import array_digest
from factory.core.spec import parse_spec
from factory.core.storage import OutputStore
from factory.datasets.audit import audit_dataset, describe_numerics
from factory.datasets.dataset import DamagedDataset, DatasetError, legacy_block_sha256, open_dataset, split_checksum
from factory.datasets.dataset_builder import DatasetBuilder
from factory.generation.job_plan import make_plan

# A job small enough to run twice in a test. Its config hash is the one the code before job format 2 gave it (commit
# 06582b9). The version id of its merge is what portable numerics make of it on any x86-64 CPU (factory.core.numerics:
# pinned on a 2-core AMD EPYC with AVX2 and FMA3 when they came in, replacing 2bc695830e2c47d4, which that commit
# made on an Intel CPU with AVX-512 and no other kind of CPU could repeat).
FORMAT_ONE_SPEC = {
    "name": "format-one",
    "seed": 11,
    "objects": {"source": "procedural", "count": 2, "families": ["can", "mug"]},
    "stable_poses": {"max_per_object": 2},
    # the sampler of that time, whose fields came later (their earlier values are left out of the hash)
    "grasps": {
        "target_num_grasps": 20,
        "num_candidates": 150,
        "friction_coef": 0.6,
        "sampler": "factory",
        "contact_model": "mesh",
    },
    "camera": {"images_per_stable_pose": 2},
    "gripper": EARLIER_GRIPPER,  # the gripper and the robust metric of that time, whose fields came later
    "quality": EARLIER_QUALITY,
}
FORMAT_ONE_HASH = "706c79c926c625e31daa0963d6c8f8b4f239c4321f9dd2ffce065b25551c679b"
FORMAT_ONE_VERSION = "925e5852449de8d2"

JOB_RECORDS = {"job.json": JobRecord, "plan.json": PlanRecord, "ledger.json": LedgerRecord}
DATASET_RECORDS = {"dataset.json": DatasetRecord, "checksums.json": ChecksumsRecord, "stats.json": StatsRecord}


# -- round trips ----------------------------------------------------------------------------------------------


def _job_files(job: Path) -> list[tuple[str, type]]:
    files = [(name, model) for name, model in JOB_RECORDS.items()]
    files += [(f"objects/{p.name}", ObjectManifest) for p in sorted((job / "objects").glob("*.json"))]
    files += [(f"manifests/{p.name}", ShardManifest) for p in sorted((job / "manifests").glob("*.json"))]
    return files


def test_every_record_of_a_job_output_reads_back_and_writes_the_same_bytes(tiny_job: Path, tmp_path: Path) -> None:
    store, copy = OutputStore(str(tiny_job)), OutputStore(str(tmp_path))
    files = _job_files(tiny_job)
    assert len(files) > 5
    for rel, model in files:
        record = read_record(model, store, rel)
        write_record(copy, rel, record)
        assert copy.read_bytes(rel) == store.read_bytes(rel), rel
        assert read_record(model, copy, rel) == record
    job = read_record(JobRecord, store, "job.json")
    assert job.format_version == formats.JOB_FORMAT and job.config_hash == parse_spec(job.spec).config_hash()


def test_every_record_of_a_dataset_folder_reads_back_and_writes_the_same_bytes(
    tiny_dataset: Path, tmp_path: Path
) -> None:
    files = [(name, model) for name, model in DATASET_RECORDS.items()]
    files += [(f"manifests/{p.name}", ShardManifest) for p in sorted((tiny_dataset / "manifests").glob("*.json"))]
    for rel, model in files:
        record = formats.read_file(model, tiny_dataset / rel)
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        write_file(tmp_path / rel, record)
        assert (tmp_path / rel).read_bytes() == (tiny_dataset / rel).read_bytes(), rel
    with open_dataset(tiny_dataset) as ds:
        assert ds.record.format_version == formats.DATASET_FORMAT == 3
        assert ds.meta == json.loads((tiny_dataset / "dataset.json").read_text())
        assert [m.shard_id for _, m in ds.manifests() if m is not None] == [s.shard_id for s in ds.record.shards]


def test_an_export_metadata_reads_back_and_writes_the_same_bytes(tiny_dataset: Path, tmp_path: Path) -> None:
    from factory.datasets.gqcnn.export import export_gqcnn

    out = export_gqcnn(tiny_dataset, tmp_path / "gq", progress=False)
    meta = formats.read_file(ExportMetadata, out / "metadata.json")
    write_file(tmp_path / "again.json", meta)
    assert (tmp_path / "again.json").read_bytes() == (out / "metadata.json").read_bytes()
    with open_dataset(tiny_dataset) as ds:
        assert meta.exported_from.version_id == ds.version and meta.exported_from.format_version == 3
        assert {int(k) for k in meta.objects} == {s.object_label for s in ds.record.shards}


# -- damaged records ------------------------------------------------------------------------------------------


@pytest.fixture
def plan_store(tmp_path: Path) -> OutputStore:
    store = OutputStore(str(tmp_path / "out"))
    spec = parse_spec({"name": "p", "seed": 1, "objects": {"source": "procedural", "count": 3}})
    write_record(store, "plan.json", make_plan(spec).record())
    return store


def _edit(store: OutputStore, rel: str, edit) -> None:
    data = json.loads(store.read_bytes(rel))
    edit(data)
    store.write_bytes_atomic(rel, json.dumps(data).encode())


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["objects"][1].pop("object_id"), r"plan\.json: damaged: objects\.1\.object_id: Field required"),
        (
            lambda d: d["objects"][0].update(index="zero"),
            r"plan\.json: damaged: objects\.0\.index: Input should be a valid integer",
        ),
        (lambda d: d.update(version=7), r"plan\.json: damaged: version: Input should be 1"),
        (lambda d: d.update(colour="red"), r"plan\.json: damaged: colour: Extra inputs are not permitted"),
    ],
)
def test_a_damaged_record_names_the_file_and_the_field(plan_store: OutputStore, edit, message: str) -> None:
    _edit(plan_store, "plan.json", edit)
    with pytest.raises(DamagedRecord, match=message) as info:
        read_record(PlanRecord, plan_store, "plan.json")
    assert str(info.value).startswith(plan_store.url("plan.json"))
    assert isinstance(info.value, CorruptDataError) and exit_code(info.value) == EXIT_BAD_INPUT


def test_a_record_that_is_not_json_or_not_an_object_is_named(plan_store: OutputStore) -> None:
    plan_store.write_bytes_atomic("plan.json", plan_store.read_bytes("plan.json")[:30])
    with pytest.raises(DamagedRecord, match=r"plan\.json: damaged: not valid JSON"):
        read_record(PlanRecord, plan_store, "plan.json")
    plan_store.write_bytes_atomic("plan.json", b"[1, 2]")
    with pytest.raises(DamagedRecord, match=r"plan\.json: damaged: expected a JSON object, found list"):
        read_record(PlanRecord, plan_store, "plan.json")
    with pytest.raises(FileNotFoundError):
        read_record(PlanRecord, plan_store, "ledger.json")


def test_job_format_versions() -> None:
    spec = parse_spec({"name": "j", "seed": 2})
    old = {"job": "j", "config_hash": spec.config_hash(1), "spec": spec.model_dump(mode="json")}
    assert parse(JobRecord, old, "job.json").format_version == 1  # written before the field existed
    assert parse(JobRecord, {**old, "format_version": 2}, "job.json").format_version == 2
    with pytest.raises(DamagedRecord, match=r"job\.json: damaged: format_version: Input should be 1 or 2"):
        parse(JobRecord, {**old, "format_version": 3}, "job.json")


def test_a_damaged_dataset_json_is_a_dataset_error_naming_the_field(tiny_dataset: Path, tmp_path: Path) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(tiny_dataset, copy)
    meta = json.loads((copy / "dataset.json").read_text())
    meta["storage"]["chunk"] = "many"
    (copy / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DamagedDataset, match=r"dataset\.json: damaged: storage\.chunk: Input should be a valid int"):
        open_dataset(copy)
    meta["storage"]["chunk"] = 1000
    meta["format_version"] = 9
    (copy / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"dataset\.json: damaged: format_version: Input should be 1, 2 or 3"):
        open_dataset(copy)


def test_audit_names_a_damaged_checksums_file(tiny_dataset: Path, tmp_path: Path) -> None:
    copy = tmp_path / "ds"
    shutil.copytree(tiny_dataset, copy)
    sums = json.loads((copy / "checksums.json").read_text())
    del sums["block_rows"]
    (copy / "checksums.json").write_text(json.dumps(sums))
    report = audit_dataset(copy)
    assert not report.ok
    assert any("checksums.json: damaged: block_rows: Field required" in p for p in report.checks["checksums"])


# -- digests and config hashes --------------------------------------------------------------------------------


def test_array_digest_is_canonical() -> None:
    a = np.arange(24, dtype=np.float32).reshape(4, 6)
    assert array_digest(a) == array_digest(np.asfortranarray(a)) == array_digest(a.astype(">f4"))
    assert array_digest(a) == array_digest(a.copy())
    assert array_digest(a) != array_digest(a.reshape(6, 4))
    assert array_digest(a) != array_digest(a.view(np.int32))
    assert array_digest(a[:0]) != array_digest(a[:0].reshape(0, 4))
    # its definition, written out: JSON {"dtype", "shape"}, a zero byte, then the little-endian C-order bytes
    header = json.dumps({"dtype": "<f4", "shape": [4, 6]}, sort_keys=True).encode()
    assert array_digest(a) == hashlib.sha256(header + b"\0" + a.astype("<f4").tobytes()).hexdigest()


def test_the_legacy_block_digest_is_kept_for_format_one() -> None:
    a = np.arange(10, dtype=np.int64)
    header = json.dumps(["<i8", [10]]).encode()
    assert legacy_block_sha256(a) == hashlib.sha256(header + a.tobytes()).hexdigest()
    assert legacy_block_sha256(a) != array_digest(a)  # why format 2 exists: one digest, not two
    train, val = np.array([3, 1, 2]), np.array([0])
    assert split_checksum(train, val, 1) == legacy_block_sha256(np.array([1, 2, 3])) + legacy_block_sha256(val)
    assert split_checksum(train, val, 2) == array_digest(np.array([1, 2, 3])) + array_digest(val)


@pytest.mark.parametrize(
    ("section", "name", "value"),
    [
        ("quality", "wrench_regularizer", 1e-6),
        ("quality", "wrench_norm_thresh", 0.01),
        ("gripper", "force_limit_n", 5.0),
    ],
)
def test_settings_no_array_depends_on_leave_the_format_two_hash(section: str, name: str, value: float) -> None:
    base = {"name": "h", "seed": 0}
    a, b = parse_spec(base), parse_spec({**base, section: {name: value}})
    assert a.config_hash(2) == b.config_hash(2) == a.config_hash()
    assert a.config_hash(1) != b.config_hash(1)
    assert name not in a.data_config(2)[section] and name in a.data_config(1)[section]
    changed = parse_spec({**base, "quality": {"friction_coef": 0.6}})
    assert changed.config_hash(2) != a.config_hash(2) and changed.config_hash(1) != a.config_hash(1)


def test_the_format_one_hash_is_the_hash_jobs_were_made_with() -> None:
    assert parse_spec(FORMAT_ONE_SPEC).config_hash(1) == FORMAT_ONE_HASH
    with pytest.raises(ValueError, match="unknown job format_version 3"):
        parse_spec(FORMAT_ONE_SPEC).config_hash(3)


# -- a format-1 job and dataset -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def format_one(ray_session, tmp_path_factory) -> tuple[Path, Path]:
    """A job output started the format-1 way (job.json without format_version, format-1 config hash), interrupted
    (a shard lost), resumed, and merged: (job output, dataset)."""
    from factory.datasets.merge import merge_job
    from factory.generation.scheduler import run_job

    root = tmp_path_factory.mktemp("format-one")
    job = root / "job"
    spec = parse_spec(FORMAT_ONE_SPEC)
    recorded = spec.model_dump(mode="json")
    del recorded["grasps"]["sampler"], recorded["grasps"]["contact_model"]  # as jobs of that time wrote it
    OutputStore(str(job)).write_json_atomic(
        "job.json", {"job": spec.name, "config_hash": spec.config_hash(1), "spec": recorded}
    )
    assert run_job(spec, str(job), progress=False).ok
    lost = sorted((job / "manifests").glob("*.json"))[0]
    lost.unlink()
    shutil.rmtree(job / "shards" / f"{lost.stem}.zarr")
    result = run_job(spec, str(job), progress=False)  # resume
    assert result.ok and result.shards_run == 1
    merge_job(str(job), root / "ds", progress=False)
    return job, root / "ds"


def test_a_format_one_job_resumes_and_merges_to_the_version_it_always_had(format_one) -> None:
    job, ds_dir = format_one
    assert "format_version" not in json.loads((job / "job.json").read_text())  # the job keeps its format
    plan = read_record(PlanRecord, OutputStore(str(job)), "plan.json")
    assert plan.config_hash == FORMAT_ONE_HASH
    with open_dataset(ds_dir) as ds:
        made = {describe_numerics(ds.manifest(s.shard_id).numerics) for s in ds.record.shards}
        assert ds.version == FORMAT_ONE_VERSION, f"made on {made}: a stage escaped factory.core.numerics' pins"
        assert ds.record.format_version == 1
        assert ds.record.config_hash == FORMAT_ONE_HASH
        sums = ds.checksums()
        assert sums is not None and sums.format_version == 1
        assert sums.blocks["obj_labels"][0] == legacy_block_sha256(ds.read("obj_labels", 0, ds.chunk))
    report = audit_dataset(ds_dir)
    assert report.ok, report.render()


def test_a_format_one_dataset_written_before_format_two_opens_audits_and_exports(format_one, tmp_path: Path) -> None:
    from factory.datasets.gqcnn.export import export_gqcnn

    _, ds_dir = format_one
    old = tmp_path / "old"
    shutil.copytree(ds_dir, old)
    for name in ("checksums.json", "stats.json"):  # the files as they were written then, without the field
        data = json.loads((old / name).read_text())
        del data["format_version"]
        (old / name).write_text(json.dumps(data, sort_keys=True, indent=2))
    report = audit_dataset(old)
    assert report.ok, report.render()
    export_gqcnn(old, tmp_path / "gq", progress=False)  # verifies every chunk against checksums.json
    # the legacy digest does check: a changed chunk is found
    eps = zarr.open_array(str(old / "data.zarr" / "robust_ferrari_canny"), mode="r+")
    eps[0] = eps[0] + 1
    report = audit_dataset(old)
    assert any("robust_ferrari_canny" in p and "mismatch" in p for p in report.checks["checksums"])
    with pytest.raises(DatasetError, match="robust_ferrari_canny.*do not match their digest in checksums.json"):
        export_gqcnn(old, tmp_path / "gq2", progress=False)


# -- the dataset builder --------------------------------------------------------------------------------------


class Injected(RuntimeError):
    pass


def test_the_builder_removes_its_partial_folder_on_failure(tmp_path: Path) -> None:
    with pytest.raises(Injected), DatasetBuilder(tmp_path / "ds", 2) as builder:
        builder.zarr_arrays({"x": ("float32", (3,))}, 4, 2)["x"][:] = np.ones((4, 3), np.float32)
        assert builder.work.is_dir() and builder.work.parent == tmp_path
        raise Injected
    assert list(tmp_path.iterdir()) == []


def test_merge_and_import_build_through_the_one_builder_and_leave_nothing_on_failure(
    tiny_job: Path, tiny_dataset: Path, tmp_path: Path, monkeypatch
) -> None:
    from factory.datasets.gqcnn.export import export_gqcnn
    from factory.datasets.gqcnn.importer import import_gqcnn
    from factory.datasets.merge import merge_job

    export = export_gqcnn(tiny_dataset, tmp_path / "gq", progress=False)
    built: list[tuple[Path, DatasetRecord]] = []

    def failing_finish(self, record, blocks, report=True, peer=None):
        assert (self.work / "data.zarr").is_dir() and (self.work / "manifests").is_dir()
        built.append((self.target, record))
        raise Injected

    monkeypatch.setattr(DatasetBuilder, "finish", failing_finish)
    out = tmp_path / "datasets"
    out.mkdir()
    with pytest.raises(Injected):
        merge_job(str(tiny_job), out / "merged", progress=False)
    with pytest.raises(Injected):
        import_gqcnn(export, out / "imported", progress=False)
    assert [target.name for target, _ in built] == ["merged", "imported"]
    assert [record.format_version for _, record in built] == [3, 3]
    assert sorted(p.name for p in out.iterdir() if not p.name.endswith(".lock.json")) == []


def test_a_failure_after_dataset_json_still_leaves_nothing(tiny_job: Path, tmp_path: Path, monkeypatch) -> None:
    import factory.datasets.report.writer
    from factory.datasets.merge import merge_job

    def failing_report(root: Path, *args, **kwargs):
        assert (root / "dataset.json").is_file() and (root / "checksums.json").is_file()
        raise Injected

    monkeypatch.setattr(factory.datasets.report.writer, "write_report", failing_report)
    with pytest.raises(Injected):
        merge_job(str(tiny_job), tmp_path / "ds", progress=False)
    assert [p for p in tmp_path.iterdir() if not p.name.endswith(".lock.json")] == []


def test_no_module_imports_another_modules_private_names() -> None:
    import ast

    root = Path(__file__).resolve().parent.parent / "factory"
    offenders = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("factory"):
                private = [a.name for a in node.names if a.name.startswith("_") and not a.name.endswith("__")]
                offenders += [f"{path.name}: {name}" for name in private]
    assert offenders == []
