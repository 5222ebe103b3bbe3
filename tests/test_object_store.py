"""Object storage end to end, against a real S3-compatible server (moto in server mode, tests/s3_server.py):
`run` to s3://, `status`, `resume` after a manifest is deleted remotely, `merge` to s3://, `audit` (clean, then a
flipped chunk byte), `stats`, `export` to s3:// and `import` from it, the reader through its local chunk cache,
a short training run, and every command refusing a URL it cannot write before anything is written.

The references are independent of the object-store code: the local run and merge of the same spec
(``tiny_job``/``tiny_dataset`` from conftest.py), and the objects on the server listed with s3fs directly.
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np
import pytest
import s3fs
from click.testing import CliRunner
from conftest import TINY_JOB
from s3_server import s3_bucket, s3_server  # noqa: F401 - fixtures

from factory.cli import cli
from factory.core.errors import EXIT_REFUSED, EXIT_USAGE
from factory.core.layout import DATASET_FILE, MANIFEST_DIR, ZARR_DATA
from factory.datasets.dataset import open_dataset
from factory.datasets.gqcnn.importer import describe

BAD = "s3://no-such-bucket-for-factory-tests"


def _fs() -> s3fs.S3FileSystem:
    """A client of the test server that sees every write at once (no listing cache)."""
    return s3fs.S3FileSystem(skip_instance_cache=True, use_listings_cache=False)


def _no_scheme_folder(*roots: Path) -> None:
    """Nothing wrote a local folder named after a URL scheme (what ``Path("s3://b/x")`` becomes: ``s3:/b/x``)."""
    for root in roots:
        assert not list(root.glob("s3:*")) and not list(root.glob("*/s3:*")), root


@pytest.fixture(scope="module")
def remote(ray_session, s3_server) -> dict[str, str]:  # noqa: F811 - the fixture
    """The tiny job run to s3://<bucket>/job and merged to s3://<bucket>/ds (treat as read-only)."""
    from factory.core.spec import parse_spec
    from factory.datasets.merge import merge_job
    from factory.generation.scheduler import run_job

    bucket = f"factory-remote-{uuid.uuid4().hex[:12]}"
    _fs().mkdir(bucket)
    job, ds = f"s3://{bucket}/job", f"s3://{bucket}/ds"
    result = run_job(parse_spec(TINY_JOB), job, progress=False)
    assert result.ok and result.datapoints > 100
    merge_job(job, ds, progress=False)
    return {"bucket": bucket, "job": job, "ds": ds}


def test_status_and_resume_on_s3_redo_only_the_deleted_shard(remote, tiny_job: Path) -> None:
    status = CliRunner().invoke(cli, ["status", remote["job"]])
    assert status.exit_code == 0 and "finished" in status.output, status.output
    fs = _fs()
    prefix = f"{remote['bucket']}/job/{MANIFEST_DIR}"
    manifests = sorted(p.rsplit("/", 1)[-1] for p in fs.ls(prefix, detail=False))
    assert manifests == sorted(p.name for p in (tiny_job / MANIFEST_DIR).iterdir())  # the same shard ids
    victim = manifests[0]
    before = {m: fs.cat_file(f"{prefix}/{m}") for m in manifests}
    fs.rm_file(f"{prefix}/{victim}")
    resumed = CliRunner().invoke(cli, ["resume", remote["job"], "--no-progress", "--json"])
    assert resumed.exit_code == 0, resumed.output
    summary = json.loads(resumed.stdout)
    assert summary["shards_run"] == 1 and summary["shards_reused"] == len(manifests) - 1, summary
    after = {m: fs.cat_file(f"{prefix}/{m}") for m in manifests}
    assert {m for m in manifests if after[m] != before[m]} <= {victim}  # no other manifest was rewritten
    assert json.loads(after[victim])["arrays"] == json.loads(before[victim])["arrays"]  # the same bytes again


def test_merge_to_s3_equals_the_local_merge_and_audits_clean(remote, tiny_dataset: Path) -> None:
    from factory.datasets.audit import audit_dataset

    local, ds = open_dataset(tiny_dataset), open_dataset(remote["ds"])
    assert ds.version == local.version and ds.num_datapoints == local.num_datapoints
    for name in local.fields:
        a, b = local.read(name), ds.read(name)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), name
    for name in local.split_names():
        assert all(np.array_equal(x, y) for x, y in zip(local.split(name), ds.split(name), strict=True))
    listed = {p.rsplit("/", 1)[-1] for p in _fs().ls(f"{remote['bucket']}/ds", detail=False)}
    assert {DATASET_FILE, ZARR_DATA, "checksums.json", "stats.json", "README.md", "plots", "splits"} <= listed
    report = audit_dataset(remote["ds"])
    assert report.ok, report.render()
    stats = CliRunner().invoke(cli, ["stats", remote["ds"], "--json"])
    assert stats.exit_code == 0, stats.output
    local_stats = CliRunner().invoke(cli, ["stats", str(tiny_dataset), "--json"])
    assert json.loads(stats.stdout) == json.loads(local_stats.stdout)


@pytest.mark.slow
def test_audit_flags_a_flipped_byte_in_a_remote_chunk(remote) -> None:
    from factory.datasets.audit import audit_dataset
    from factory.datasets.merge import merge_job

    target = f"s3://{remote['bucket']}/damaged"
    merge_job(remote["job"], target, progress=False)
    fs = _fs()
    chunk = f"{remote['bucket']}/damaged/{ZARR_DATA}/robust_ferrari_canny/c/0"
    data = bytearray(fs.cat_file(chunk))
    data[len(data) // 2] ^= 0x01
    fs.pipe_file(chunk, bytes(data))
    report = audit_dataset(target)
    assert not report.ok and report.checks["checksums"], report.render()
    assert any("robust_ferrari_canny" in p for p in report.checks["checksums"])


@pytest.mark.slow
def test_export_to_s3_and_import_from_it_round_trip(remote, tiny_dataset: Path, tmp_path: Path) -> None:
    bucket = remote["bucket"]
    exported = CliRunner().invoke(cli, ["export", remote["ds"], f"s3://{bucket}/gq", "--no-progress", "--json"])
    assert exported.exit_code == 0, exported.output
    listed = {p.rsplit("/", 1)[-1] for p in _fs().ls(f"{bucket}/gq", detail=False)}
    assert {"config.json", "metadata.json", "tensors", "splits"} <= listed
    # The same bytes as a local export of the local dataset, file by file.
    local = tmp_path / "gq"
    assert CliRunner().invoke(cli, ["export", str(tiny_dataset), str(local), "--no-progress"]).exit_code == 0
    for path in sorted((local / "tensors").iterdir()):
        assert _fs().cat_file(f"{bucket}/gq/tensors/{path.name}") == path.read_bytes(), path.name
    # The summary describes what was uploaded (counted on the build, not read back): the local export's counts, and
    # the bytes now in the bucket (metadata.json names its own source, so the two exports differ there).
    summary = json.loads(exported.stdout)
    counted = ("datapoints", "fields", "files_per_field", "splits")
    assert {k: summary[k] for k in counted} == {k: v for k, v in describe(local).items() if k in counted}
    assert summary["bytes"] == _fs().du(f"{bucket}/gq")
    back = f"s3://{bucket}/back"
    imported = CliRunner().invoke(cli, ["import", f"s3://{bucket}/gq", "--dataset", back, "--no-progress"])
    assert imported.exit_code == 0, imported.output
    a, b = open_dataset(tiny_dataset), open_dataset(back)
    assert set(a.fields) == set(b.fields) and a.split_names() == b.split_names()
    for name in a.fields:
        assert a.read(name).tobytes() == b.read(name).tobytes(), name
    assert b.record.source is not None and b.meta["source"]["path"] == f"s3://{bucket}/gq"


def test_reader_batches_equal_the_local_ones_and_a_second_epoch_reads_nothing_remote(
    remote, tiny_dataset: Path, tmp_path: Path, monkeypatch
) -> None:
    from factory.datasets.reader import GraspDataset

    fetched: list[str] = []
    original = s3fs.S3FileSystem._get_file, s3fs.S3FileSystem._cat_file

    async def get_file(self, rpath, lpath, **kw):
        fetched.append(rpath)
        return await original[0](self, rpath, lpath, **kw)

    async def cat_file(self, path, *args, **kw):
        fetched.append(path)
        return await original[1](self, path, *args, **kw)

    monkeypatch.setattr(s3fs.S3FileSystem, "_get_file", get_file)
    monkeypatch.setattr(s3fs.S3FileSystem, "_cat_file", cat_file)
    cache = tmp_path / "cache"
    local = GraspDataset(tiny_dataset, "image_wise", "train")
    items = list(range(len(local)))
    expected = local.batch(items)
    for epoch in range(2):
        fetched.clear()
        # A new reader each epoch, as a new process would be: only the cache folder carries over.
        batch = GraspDataset(remote["ds"], "image_wise", "train", cache_dir=cache).batch(items)
        assert batch.keys() == expected.keys()
        for k in expected:
            assert np.array_equal(batch[k].numpy(), expected[k].numpy()), k
        chunks = [p for p in fetched if f"/{ZARR_DATA}/" in p]
        if epoch == 0:
            assert chunks, "the first epoch reads the chunks from the server"
        else:
            assert chunks == [], chunks
    version = open_dataset(remote["ds"]).version
    assert (cache / version).is_dir() and any((cache / version).iterdir())


@pytest.mark.slow
def test_a_short_training_run_reads_the_remote_dataset_and_evaluates_on_it(
    remote, tiny_dataset: Path, tmp_path: Path, monkeypatch
) -> None:
    from factory.training.loop import train
    from factory.training.spec import default_train_spec

    monkeypatch.setenv("GRASP_FACTORY_CACHE", str(tmp_path / "cache"))
    spec = default_train_spec(
        batch_size=64, num_workers=0, epochs=1, max_steps=2, eval_every_epochs=0.5, model={"variant": "head"}
    )
    result = train(remote["ds"], tmp_path / "run", spec, progress=False)
    record = json.loads((tmp_path / "run" / "train.json").read_text())
    assert result.steps == 2
    assert record["dataset"]["path"] == remote["ds"]
    assert record["dataset"]["version_id"] == open_dataset(remote["ds"]).version
    assert any((tmp_path / "cache").iterdir())  # read through the default cache folder
    # and evaluated on it: the same figures as on the local copy of the same data
    from factory.training.evaluate import evaluate_run

    remote_eval = evaluate_run(tmp_path / "run", remote["ds"], checkpoint="last")
    local_eval = evaluate_run(tmp_path / "run", tiny_dataset, checkpoint="last")  # the same version id
    assert remote_eval["dataset"] == remote["ds"] and remote_eval["same_dataset"]
    assert remote_eval["metrics"] == local_eval["metrics"]


# -- refusals: before anything is written, and never a local "s3:" folder ----------------------------------------


def _refused(result, url: str, reason: str) -> None:
    assert result.exit_code == EXIT_REFUSED, result.output
    assert url in result.output and reason in result.output, result.output


def _wrong_option(result, url: str, reason: str) -> None:
    assert result.exit_code == EXIT_USAGE, result.output
    assert url in result.output and reason in result.output, result.output


def test_merge_refuses_a_bad_bucket_an_unknown_protocol_and_hdf5_to_a_url(
    tiny_job: Path,
    s3_server,  # noqa: F811 - the fixture
    tmp_path: Path,
    monkeypatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    _refused(runner.invoke(cli, ["merge", str(tiny_job), "--dataset", f"{BAD}/ds"]), BAD, "does not exist")
    unknown = runner.invoke(cli, ["merge", str(tiny_job), "--dataset", "nosuchproto://b/ds"])
    _refused(unknown, "nosuchproto://b/ds", "unusable location")
    hdf5 = runner.invoke(cli, ["merge", str(tiny_job), "--dataset", f"{BAD}/ds", "--format", "hdf5"])
    _refused(hdf5, BAD, "must be a local folder")
    _no_scheme_folder(tmp_path, tiny_job.parent)


def test_merge_refuses_a_prefix_that_already_holds_something(
    tiny_job: Path,
    s3_bucket: str,  # noqa: F811 - the fixture
    tmp_path: Path,
    monkeypatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    _fs().pipe_file(f"{s3_bucket}/ds/notes.txt", b"someone else's")
    result = CliRunner().invoke(cli, ["merge", str(tiny_job), "--dataset", f"s3://{s3_bucket}/ds"])
    _refused(result, f"s3://{s3_bucket}/ds", "already exists")
    assert _fs().ls(f"{s3_bucket}/ds", detail=False) == [f"{s3_bucket}/ds/notes.txt"]
    _no_scheme_folder(tmp_path)


def test_a_remote_merge_that_fails_before_its_commit_leaves_nothing(
    tiny_job: Path,
    s3_bucket: str,  # noqa: F811 - the fixture
    monkeypatch,
) -> None:
    import factory.datasets.report.writer
    from factory.datasets.merge import merge_job

    class Injected(RuntimeError):
        pass

    seen: list[list[str]] = []

    def failing_report(ds, *args, **kwargs):
        seen.append(sorted(p.rsplit("/", 1)[-1] for p in _fs().ls(f"{s3_bucket}/ds", detail=False)))
        raise Injected

    monkeypatch.setattr(factory.datasets.report.writer, "write_report", failing_report)
    with pytest.raises(Injected):
        merge_job(str(tiny_job), f"s3://{s3_bucket}/ds", progress=False)
    assert seen and ZARR_DATA in seen[0] and DATASET_FILE not in seen[0]  # written at the prefix, uncommitted
    assert _fs().ls(s3_bucket, detail=False) == []  # its arrays and records removed, and the merge lock released


def test_export_import_train_and_objects_refuse_a_bad_bucket(
    tiny_dataset: Path,
    s3_server,  # noqa: F811 - the fixture
    tmp_path: Path,
    monkeypatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    _refused(runner.invoke(cli, ["export", str(tiny_dataset), f"{BAD}/gq"]), BAD, "does not exist")
    source = tmp_path / "gq"
    assert runner.invoke(cli, ["export", str(tiny_dataset), str(source), "--no-progress"]).exit_code == 0
    _refused(runner.invoke(cli, ["import", str(source), "--dataset", f"{BAD}/ds"]), BAD, "does not exist")
    # A URL where only a local folder can go is a wrong option (exit 2), refused before anything runs.
    trained = runner.invoke(cli, ["train", str(tiny_dataset), "--out", f"{BAD}/run"])
    _wrong_option(trained, f"{BAD}/run", "must be a local path")
    merged = runner.invoke(cli, ["merge", str(tiny_dataset), "--dataset", "x", "--train-out", f"{BAD}/run"])
    _wrong_option(merged, f"{BAD}/run", "must be a local path")
    objects = runner.invoke(cli, ["objects", "--out", f"{BAD}/objects"])
    _wrong_option(objects, f"{BAD}/objects", "must be a local path")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gq"]
    _no_scheme_folder(tmp_path, tiny_dataset.parent)


def test_run_refuses_a_bad_bucket_before_writing(s3_server, tmp_path: Path, monkeypatch) -> None:  # noqa: F811
    from factory.core.spec import parse_spec
    from factory.core.storage import OutputError
    from factory.generation.scheduler import run_job

    monkeypatch.chdir(tmp_path)
    with pytest.raises(OutputError, match="no-such-bucket-for-factory-tests.*does not exist"):
        run_job(parse_spec(TINY_JOB), f"{BAD}/job", progress=False)
    assert not _fs().exists(BAD.removeprefix("s3://"))  # refused, not created
    _no_scheme_folder(tmp_path)


def test_missing_credentials_are_one_line_naming_the_location(remote) -> None:
    """No credentials at all (no keys, no profile, no instance metadata): `status`, `stats` and `run` answer with
    one line naming the URL and what to set, exit 5, not botocore's traceback."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY")}
    env.update(AWS_SHARED_CREDENTIALS_FILE="/dev/null", AWS_CONFIG_FILE="/dev/null", AWS_EC2_METADATA_DISABLED="true")
    for args in (["status", remote["job"]], ["stats", remote["ds"]], ["run", "smoke", "--out", f"{remote['job']}-2"]):
        done = subprocess.run(
            [sys.executable, "-m", "factory", *args], capture_output=True, text=True, env=env, timeout=300
        )
        assert done.returncode == 5, (args, done.stderr[-2000:])
        assert "Traceback" not in done.stderr and "no credentials for the object store" in done.stderr, done.stderr
        assert args[-1] in done.stderr
