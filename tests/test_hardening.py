"""Damaged records, bad arguments and degenerate meshes give clear errors, never tracebacks."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from factory.cli import cli
from factory.core.errors import EXIT_BAD_INPUT, EXIT_REFUSED, EXIT_UNAVAILABLE, CorruptDataError
from factory.core.spec import parse_spec
from workers.objects.mesh_prep import MeshError, prepare_mesh
from workers.objects.stable_poses import compute_stable_poses


@pytest.fixture
def job_copy(tiny_job: Path, tmp_path: Path) -> Path:
    out = tmp_path / "job"
    shutil.copytree(tiny_job, out)
    return out


@pytest.mark.parametrize(
    ("damage", "command", "message"),
    [
        ("ledger.json", ["status"], "ledger.json: damaged: not valid JSON"),
        ("plan.json", ["merge", "{job}", "--dataset", "{tmp}/ds"], "plan.json: damaged: not valid JSON"),
        ("plan.json", ["resume"], "plan.json: damaged: not valid JSON"),
        ("job.json", ["merge", "{job}", "--dataset", "{tmp}/ds"], "job.json: damaged: not valid JSON"),
        ("job.json", ["resume"], "job.json: damaged: not valid JSON"),
    ],
)
def test_damaged_records_are_named(job_copy: Path, tmp_path: Path, damage: str, command: list, message: str) -> None:
    path = job_copy / damage
    path.write_bytes(path.read_bytes()[:40])  # truncated mid-file, as by a full disk
    args = [a.format(job=job_copy, tmp=tmp_path) for a in command]
    if len(args) == 1:
        args.append(str(job_copy))
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert message in result.output and "Traceback" not in result.output


def test_records_without_their_fields_are_named(job_copy: Path) -> None:
    (job_copy / "job.json").write_text('{"x": 1}')
    result = CliRunner().invoke(cli, ["resume", str(job_copy)])
    assert result.exit_code == EXIT_BAD_INPUT
    for field in ("job", "config_hash", "spec"):
        assert f"{field}: Field required" in result.output
    assert "job.json: damaged: " in result.output and "x: Extra inputs are not permitted" in result.output


def test_bad_arguments(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["audit", str(tmp_path), "--reproduce", "-3"])
    assert result.exit_code == 2 and "-3 is not in the range x>=0" in result.output
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder")
    result = CliRunner().invoke(cli, ["objects", "smoke", "--count", "1", "--out", str(blocker / "sub")])
    assert result.exit_code == EXIT_REFUSED and "not writable" in result.output and "Traceback" not in result.output


def test_degenerate_meshes_are_quarantined_with_a_reason_in_words() -> None:
    spec = parse_spec({"name": "x", "seed": 1}).objects
    with pytest.raises(MeshError, match="too small to measure: its largest extent is 1e-12"):
        prepare_mesh(trimesh.creation.box((1e-12, 1e-12, 1e-12)), "tiny", spec)
    rng = np.random.default_rng(0)
    soup = trimesh.Trimesh(rng.random((30, 3)) * [1, 1, 0], rng.integers(0, 30, (20, 3)), process=False)
    with pytest.raises(MeshError, match="flat mesh"):
        prepare_mesh(soup, "soup", spec)


def test_no_stable_pose_is_an_empty_result_and_a_quarantine(tmp_path: Path) -> None:
    job = parse_spec({"name": "x", "seed": 1, "stable_poses": {"min_probability": 0.95}})
    prepared = prepare_mesh(trimesh.creation.box((1.0, 2.0, 3.0)), "box", job.objects)
    poses = compute_stable_poses(prepared.mesh, job.stable_poses, prepared.center_of_mass)
    assert len(poses) == 0 and poses.transforms.shape == (0, 4, 4)
    spec = tmp_path / "job.yaml"
    spec.write_text("name: x\nseed: 1\nobjects: {count: 2, families: [can]}\nstable_poses: {min_probability: 0.95}\n")
    result = CliRunner().invoke(cli, ["objects", str(spec), "--out", str(tmp_path / "objs"), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "quarantined  2" in result.output and "no stable pose with probability above 0.95" in result.output


def test_nan_or_inf_is_refused_by_import_and_flagged_by_audit(
    tiny_dataset: Path, tiny_dataset_concatenated: Path, tmp_path: Path
) -> None:
    import zarr

    from factory.datasets.audit import audit_dataset
    from factory.datasets.gqcnn.export import export_gqcnn
    from factory.datasets.gqcnn.importer import import_gqcnn
    from factory.datasets.gqcnn.layout import GqcnnFormatError

    export = tmp_path / "export"
    export_gqcnn(tiny_dataset, export, datapoints_per_file=100, progress=False)
    target = export / "tensors" / "robust_ferrari_canny_00001.npz"
    with np.load(target, allow_pickle=False) as npz:
        labels = npz["arr_0"].copy()
    labels[[3, 7]] = [np.nan, np.inf]
    np.savez_compressed(target, labels)
    with pytest.raises(GqcnnFormatError, match="2 NaN or infinite value"):
        import_gqcnn(export, tmp_path / "imported", progress=False)
    assert not (tmp_path / "imported").exists()

    for source in (tiny_dataset, tiny_dataset_concatenated):
        damaged = tmp_path / f"ds-{source.parent.name}"
        shutil.copytree(source, damaged)  # real copies: the job's files stay intact
        shard = next(s["shard_id"] for s in json.loads((damaged / "dataset.json").read_text())["shards"] if s["count"])
        array = damaged / "data.zarr" / "robust_ferrari_canny"
        array = array if array.exists() else damaged / "data.zarr" / "shards" / shard / "robust_ferrari_canny"
        eps = zarr.open_array(str(array), mode="r+")
        eps[0] = np.nan
        report = audit_dataset(damaged)
        assert not report.ok
        assert report.checks["finite values"] and report.checks["checksums"], report.render()
        assert "1 NaN or infinite value(s)" in report.checks["finite values"][0]


def test_import_refuses_a_decompression_bomb_before_allocating(tiny_dataset: Path, tmp_path: Path) -> None:
    import tracemalloc

    from factory.datasets.gqcnn.export import export_gqcnn
    from factory.datasets.gqcnn.importer import import_gqcnn
    from factory.datasets.gqcnn.layout import GqcnnFormatError

    export = tmp_path / "export"
    export_gqcnn(tiny_dataset, export, datapoints_per_file=100, progress=False)
    # A file whose header declares 100 rows of 4096 x 4096 float32 (6.25 GiB) made of zeros: a few MiB on disk.
    import zipfile

    bomb = export / "tensors" / "depth_ims_tf_table_00000.npz"
    header = {"descr": "<f4", "fortran_order": False, "shape": (100, 4096, 4096, 1)}
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as z, z.open("arr_0.npy", "w") as f:
        np.lib.format.write_array_header_1_0(f, header)
        zeros = bytes(1 << 20)
        for _ in range(8):  # only a little of the declared data: the header is what is checked
            f.write(zeros)
    tracemalloc.start()
    with pytest.raises(GqcnnFormatError, match=r"declares float32 \(100, 4096, 4096, 1\), 6.25 GiB uncompressed"):
        import_gqcnn(export, tmp_path / "imported", progress=False)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 200 << 20 and not (tmp_path / "imported").exists()


def test_validate_resolved_prints_only_json_and_run_names_its_real_output(tmp_path: Path) -> None:
    import json

    result = CliRunner().invoke(cli, ["validate", "smoke", "--resolved"])
    assert result.exit_code == 0 and json.loads(result.stdout)["name"] == "smoke"
    assert "valid:" in result.stderr
    # The summary names --out, not the spec's storage.uri (an unwritable one: refused before Ray starts).
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    out = blocker / "elsewhere"
    run = CliRunner().invoke(cli, ["run", "smoke", "--out", str(out), "--no-progress"])
    assert run.exit_code == 1 and f"storage    zarr → {out}" in run.output and "not writable" in run.output


def test_a_manifest_count_that_its_arrays_do_not_hold_is_refused(job_copy: Path, tmp_path: Path) -> None:
    import json

    from factory.core.spec import parse_spec as parse
    from factory.core.storage import OutputStore
    from factory.datasets.merge import MergeError, merge_job
    from factory.generation.tasks import valid_shard

    manifest = sorted((job_copy / "manifests").glob("*.json"))[0]
    meta = json.loads(manifest.read_text())
    true_count = meta["datapoints"]
    meta["datapoints"] = true_count + 5
    manifest.write_text(json.dumps(meta))
    with pytest.raises(MergeError, match=rf"says {true_count + 5} datapoints, but its arrays hold .*{true_count}"):
        merge_job(str(job_copy), tmp_path / "ds", progress=False)
    spec = parse(json.loads((job_copy / "job.json").read_text())["spec"])
    assert valid_shard(OutputStore(str(job_copy)), manifest.stem, spec.storage.format) is None  # resume redoes it


def _edit_json(path: Path, edit) -> None:
    import json

    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def test_merge_and_resume_refuse_a_job_json_edited_by_hand(job_copy: Path, tmp_path: Path) -> None:
    from factory.datasets.merge import MergeError, merge_job

    _edit_json(job_copy / "job.json", lambda d: d["spec"].update(seed=d["spec"]["seed"] + 1))
    with pytest.raises(MergeError, match=r"its spec hashes to config [0-9a-f]{16}…, but the file records"):
        merge_job(str(job_copy), tmp_path / "ds", progress=False)
    result = CliRunner().invoke(cli, ["resume", str(job_copy)])
    assert result.exit_code == 1 and "edited by hand" in result.output and "Differences:\n\n" not in result.output


def test_merge_refuses_a_plan_that_its_spec_does_not_make(job_copy: Path, tmp_path: Path) -> None:
    from factory.datasets.merge import MergeError, merge_job

    removed = {}
    _edit_json(job_copy / "plan.json", lambda d: removed.update(d["objects"].pop()))
    with pytest.raises(
        MergeError,
        match=rf"not the plan of its job's spec: 2 objects where the spec makes 3; missing "
        rf"{removed['object_id']}",
    ):
        merge_job(str(job_copy), tmp_path / "ds", progress=False)


def test_merge_refuses_a_plan_that_names_an_object_twice(job_copy: Path, tmp_path: Path, monkeypatch) -> None:
    import factory.generation.job_output
    from factory.datasets.merge import MergeError, merge_job

    _edit_json(job_copy / "plan.json", lambda d: d["objects"].append(dict(d["objects"][0], index=99)))
    twice = json.loads((job_copy / "plan.json").read_text())["objects"][0]["object_id"]
    refusal = rf"not the plan of its job.s spec: 4 objects where the spec makes 3; named more than once {twice}"
    with pytest.raises(MergeError, match=refusal):
        merge_job(str(job_copy), tmp_path / "ds", progress=False)
    # Where the spec's objects cannot be listed again (a mesh folder moved), the stored plan is all there is:
    # the duplicate is still refused.
    monkeypatch.setattr(factory.generation.job_output, "make_plan", _raise_source_error)
    with pytest.raises(MergeError, match=rf"names objects twice: {twice}"):
        merge_job(str(job_copy), tmp_path / "ds", progress=False)


def _raise_source_error(spec, format_version):
    from factory.generation.objects import SourceError

    raise SourceError("the mesh folder moved")


def test_audit_finds_an_edited_config_and_an_unaccounted_object(job_copy: Path, tmp_path: Path) -> None:
    import json

    from factory.datasets.audit import audit_dataset
    from factory.datasets.merge import merge_job

    first = json.loads((job_copy / "plan.json").read_text())["objects"][0]["object_id"]
    (job_copy / "objects" / f"{first}.json").unlink()  # never analysed: merged as missing with --allow-partial
    merge_job(str(job_copy), tmp_path / "ds", allow_partial=True, progress=False)
    report = audit_dataset(tmp_path / "ds")
    assert report.ok, report.render()  # the missing object is accounted for

    hidden = tmp_path / "hidden"
    shutil.copytree(tmp_path / "ds", hidden)
    _edit_json(hidden / "dataset.json", lambda d: d.update(missing=[]))
    report = audit_dataset(hidden)
    assert (
        not report.ok and f"neither in the dataset nor recorded as missing or quarantined: {first}" in report.render()
    )

    edited = tmp_path / "edited"
    shutil.copytree(tmp_path / "ds", edited)
    _edit_json(edited / "dataset.json", lambda d: d["config"].update(seed=d["config"]["seed"] + 1))
    report = audit_dataset(edited)
    assert not report.ok and "the config was edited after the merge" in report.render()


@pytest.mark.parametrize("name", ["..", "a/b", "x.y", "1abc"])
def test_import_refuses_field_names_that_are_not_array_names(tmp_path: Path, name: str) -> None:
    import json

    from factory.datasets.gqcnn.importer import import_gqcnn
    from factory.datasets.gqcnn.layout import GqcnnFormatError

    src = tmp_path / "src"
    (src / "tensors").mkdir(parents=True)
    (src / "config.json").write_text(json.dumps({"datapoints_per_file": 2, "fields": {name: {"dtype": "float32"}}}))
    with pytest.raises(GqcnnFormatError, match=r"field name .* is not allowed"):
        import_gqcnn(src, tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()


def test_run_refuses_an_unreachable_cluster_at_once(tmp_path: Path) -> None:
    import subprocess
    import sys
    import time

    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "factory", "run", "smoke", "--out", str(tmp_path / "o"), "--address", "127.0.0.1:1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == EXIT_UNAVAILABLE and "nothing answers at 127.0.0.1:1" in proc.stderr, proc.stderr[-2000:]
    assert time.monotonic() - start < 60  # ray.init alone would retry for about a quarter of an hour


def test_merge_refuses_a_shard_manifest_of_another_object(job_copy: Path, tmp_path: Path) -> None:
    from factory.datasets.merge import MergeError, merge_job

    manifest = sorted((job_copy / "manifests").glob("*.json"))[0]
    owner = json.loads(manifest.read_text())["object_id"]
    _edit_json(manifest, lambda d: d.update(object_id="someone-else"))
    with pytest.raises(MergeError, match=f"is object 'someone-else'.s, but {owner}.s record lists it"):
        merge_job(str(job_copy), tmp_path / "ds", progress=False)
    # and a record whose shard entries are not shard entries
    record = job_copy / "objects" / f"{owner}.json"
    _edit_json(record, lambda d: d.update(shards=[{"pose_index": 0}]))
    with pytest.raises(CorruptDataError, match=rf"objects/{owner}\.json: damaged: shards\.0\.shard_id: Field required"):
        merge_job(str(job_copy), tmp_path / "ds", progress=False)
