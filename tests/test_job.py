"""Jobs on a real local Ray: end to end, resume, corruption, faults, quarantine, a two-node cluster.

In-process runs share the session's Ray (``ray_session``); the tests that kill a driver or build a cluster
start their own in subprocesses.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import kill_marked

from factory.core import numerics
from factory.core.formats import ShardManifest, read_record
from factory.core.layout import manifest_path, shard_path
from factory.core.spec import parse_spec
from factory.core.storage import OutputStore
from factory.generation.job_output import JobMismatch
from factory.generation.scheduler import overdue, run_job
from factory.generation.shards import read_shard
from factory.generation.tasks import TaskContext, object_task, shard_task

REPO = Path(__file__).resolve().parent.parent
FACTORY = [sys.executable, "-m", "factory"]

BASE = {
    "name": "job-test",
    "seed": 11,
    "objects": {"source": "procedural", "count": 3, "families": ["can", "bottle", "tool"]},
    "stable_poses": {"max_per_object": 2},
    "grasps": {"target_num_grasps": 30, "num_candidates": 200},
    "camera": {"images_per_stable_pose": 3},
    "scheduler": {"num_cpus": 2, "max_retries": 3},
}


def _spec(**changes):
    data = json.loads(json.dumps(BASE))
    for dotted, value in changes.items():
        section, key = dotted.split("__")
        data.setdefault(section, {})[key] = value
    return parse_spec(data)


def job_arrays(out: Path) -> dict[str, dict[str, bytes]]:
    """Every committed shard's arrays, by shard id: what must be byte-identical across runs."""
    store = OutputStore(str(out))
    result = {}
    for name in store.list_dir("manifests"):
        meta = read_record(ShardManifest, store, f"manifests/{name}")
        arrays = read_shard(store, meta.shard_id, meta.format)
        result[meta.shard_id] = {k: v.tobytes() for k, v in arrays.items()}
    return result


@pytest.fixture(scope="module")
def clean_run(ray_session, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("clean")
    result = run_job(_spec(), str(out), progress=False)
    assert result.ok, result.failed
    return out, job_arrays(out)


def test_job_end_to_end(clean_run) -> None:
    out, arrays = clean_run
    ledger = json.loads((out / "ledger.json").read_text())
    assert ledger["totals"]["objects"]["done"] == 3
    assert ledger["totals"]["shards"]["done"] == len(arrays) >= 3
    assert all(e["state"] == "done" for e in ledger["shards"].values())
    assert ledger["totals"]["datapoints"] == sum(
        json.loads((out / "manifests" / f"{s}.json").read_text())["datapoints"] for s in arrays
    )
    plan = json.loads((out / "plan.json").read_text())
    assert [o["object_id"] for o in plan["objects"]] == ["p00000", "p00001", "p00002"]
    meta = json.loads((out / manifest_path(next(iter(arrays)))).read_text())
    for key in ("config_hash", "code_version", "packages", "renderer", "seed", "content_hash", "arrays", "node"):
        assert key in meta
    assert (out / shard_path(meta["shard_id"], "zarr")).is_dir()


def test_rerun_reuses_everything_without_starting_ray(clean_run, monkeypatch) -> None:
    from factory.generation import scheduler

    def no_ray(*args, **kwargs):
        raise AssertionError("a finished job's rerun connected to Ray")

    monkeypatch.setattr(scheduler, "connect_ray", no_ray)
    out, arrays = clean_run
    again = run_job(_spec(), str(out), progress=False)
    assert again.shards_run == 0 and again.shards_reused == len(arrays)
    assert again.datapoints_run == 0 and again.datapoints > 0  # nothing made now: no rate to claim
    assert job_arrays(out) == arrays


def test_same_arrays_without_ray_and_with_other_worker_counts(clean_run, tmp_path) -> None:
    """One Ray worker at a time instead of two, and the task bodies called directly in another order, give the
    bytes the two-worker Ray run committed."""
    _, arrays = clean_run
    # The session's Ray has 2 CPUs: with 2 CPUs a task and one task in flight, the tasks run one at a time, on a
    # single worker slot, where clean_run (1 CPU a task) ran two at once. Scheduler settings are not in the config
    # hash, so the shard ids, and the bytes, must be the same.
    serial = _spec(scheduler__cpus_per_task=2.0, scheduler__max_in_flight=1)
    assert serial.config_hash() == _spec().config_hash()
    result = run_job(serial, str(tmp_path / "one-worker"), progress=False)
    assert result.ok, result.failed
    assert result.shards_run == len(arrays)
    assert job_arrays(tmp_path / "one-worker") == arrays

    spec = _spec()
    ctx = TaskContext(spec.model_dump(mode="json"), str(tmp_path / "no-ray"))
    from factory.generation.job_plan import make_plan

    plan = make_plan(spec)
    outcomes = [object_task(ctx, o) for o in reversed(plan.objects)]
    for outcome in outcomes:
        label = int(outcome.object_id[1:])
        for shard, pose in reversed(outcome.shards):
            shard_task(ctx, outcome.object_id, shard, pose, label)
    assert job_arrays(tmp_path / "no-ray") == arrays


def test_corrupt_and_missing_shards_are_regenerated(clean_run, tmp_path) -> None:
    out, arrays = clean_run
    work = tmp_path / "work"
    subprocess.run(["cp", "-r", str(out), str(work)], check=True)
    ids = sorted(arrays)
    # A pose with no aligned grasp makes an empty shard, which has no chunks to damage.
    filled = [i for i in ids if arrays[i]["depth_ims_tf_table"]]
    # flip a byte in one chunk, truncate another shard's chunk, delete a third shard's manifest
    chunk = next(
        p
        for p in (work / "shards" / f"{filled[0]}.zarr" / "depth_ims_tf_table").rglob("*")
        if p.is_file() and p.name != "zarr.json"
    )
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))
    other = next(
        p
        for p in (work / "shards" / f"{filled[1]}.zarr" / "hand_poses").rglob("*")
        if p.is_file() and p.name != "zarr.json"
    )
    other.write_bytes(other.read_bytes()[:5])
    (work / "manifests" / f"{filled[2]}.json").unlink()
    result = run_job(_spec(), str(work), progress=False)
    assert result.ok and result.shards_run == 3 and result.shards_reused == len(ids) - 3
    # What this run made: the three regenerated shards' rows, not the whole job's.
    assert result.datapoints_run == sum(len(arrays[i]["obj_labels"]) // 4 for i in filled[:3])  # uint32 labels
    assert job_arrays(work) == arrays


def test_different_spec_against_existing_output_is_refused(clean_run) -> None:
    out, _ = clean_run
    with pytest.raises(JobMismatch) as info:
        run_job(_spec(camera__images_per_stable_pose=4), str(out), progress=False)
    assert "camera.images_per_stable_pose: 3 → 4" in str(info.value)


def test_bad_meshes_are_quarantined_and_the_rest_completes(ray_session, tmp_path) -> None:
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box((0.03, 0.04, 0.05)).export(meshes / "good_box.stl")
    trimesh.creation.cylinder(0.015, 0.05).export(meshes / "good_can.obj")
    (meshes / "garbage.stl").write_bytes(b"this is not a mesh at all")
    (meshes / "empty.obj").write_bytes(b"")
    spec = parse_spec(
        {**json.loads(json.dumps(BASE)), "objects": {"source": "directory", "path": str(meshes), "count": 10}}
    )
    out = tmp_path / "out"
    result = run_job(spec, str(out), progress=False)
    quarantined = dict(result.quarantined)
    assert set(quarantined) == {"garbage.stl", "empty.obj"}
    assert all(quarantined.values())
    assert result.ok and result.objects["done"] == 2 and result.shards["done"] >= 2
    ledger = json.loads((out / "ledger.json").read_text())
    assert ledger["objects"]["empty.obj"]["state"] == "quarantined" and ledger["objects"]["empty.obj"]["reason"]


def _task_pids(name: str) -> list[int]:
    """Ray workers currently running a task of this function (Ray sets the process title to ray::<name>)."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes()
            except OSError:
                continue
            if cmdline.startswith(f"ray::{name}".encode()):
                pids.append(int(entry))
    return pids


def test_worker_killed_mid_shard_is_retried_with_identical_arrays(clean_run, tmp_path) -> None:
    _, arrays = clean_run
    killed: list[int] = []
    finished = threading.Event()

    def killer() -> None:
        # Watch for as long as the job runs, however long its objects take on this machine.
        while not killed and not finished.is_set():
            pids = _task_pids("shard_task")
            if pids:
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
            time.sleep(0.01)

    thread = threading.Thread(target=killer)
    thread.start()
    try:
        result = run_job(_spec(), str(tmp_path / "out"), progress=False)
    finally:
        finished.set()
        thread.join()
    assert killed, "no shard task was seen running"
    assert result.ok
    assert job_arrays(tmp_path / "out") == arrays
    # The driver retried it, and counted: the ledger and the shard's manifest agree on every attempt. (The killer
    # may catch a worker just after its task returned, so the retry itself is not certain: at most one.)
    shards = json.loads((tmp_path / "out" / "ledger.json").read_text())["shards"]
    for sid, entry in shards.items():
        manifest = json.loads((tmp_path / "out" / "manifests" / f"{sid}.json").read_text())
        assert manifest["attempt"] == entry["attempts"] in (1, 2)
    assert sum(e["attempts"] - 1 for e in shards.values()) <= 1


def test_the_watchdog_times_a_task_from_its_start_not_its_submission() -> None:
    # Submitted long ago but waiting for a CPU (no start heard): never late; started 3 s ago with a 2 s limit: late.
    running = {"queued": None, "fresh": 99.0, "late": 97.0, "edge": 98.0}
    assert overdue(running, now=100.0, limit_s=2.0) == ["late"]
    assert overdue(running, now=1e9, limit_s=None) == []  # shard_timeout_s: null, no limit


def _spec_file(tmp_path: Path, **changes) -> Path:
    path = tmp_path / "job.yaml"
    path.write_text(json.dumps(_spec(**changes).model_dump(mode="json")))
    return path


def test_driver_killed_then_resume_runs_only_the_missing_shards(clean_run, tmp_path) -> None:
    _, arrays = clean_run
    out = tmp_path / "out"
    job = _spec_file(tmp_path)
    mark = f"factory-test-{os.getpid()}-{time.monotonic_ns()}"
    proc = subprocess.Popen(
        [*FACTORY, "run", str(job), "--out", str(out), "--no-progress"],
        cwd=REPO,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "FACTORY_TEST_MARK": mark},
    )
    try:
        # Until the first shard is committed, however long the objects take here, or the driver has exited.
        done = 0
        while proc.poll() is None:
            done = len(list((out / "manifests").glob("*.json"))) if (out / "manifests").exists() else 0
            if done >= 1:
                break
            time.sleep(0.05)
        assert done >= 1, "the job never committed a shard"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        kill_marked(mark)  # the local Ray it started: raylet and workers run in sessions of their own
    committed = {p.stem for p in (out / "manifests").glob("*.json")}
    assert len(committed) < len(arrays), "the driver finished before it was killed"
    result = run_job(_spec(), str(out), progress=False)  # what `factory resume` does
    assert result.ok
    assert result.shards_run == len(arrays) - len(committed)
    assert job_arrays(out) == arrays


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_node_cluster_runs_a_job_through_address(clean_run, tmp_path) -> None:
    _, arrays = clean_run
    port = _free_port()
    ray_bin = str(Path(sys.executable).parent / "ray")
    mark = f"factory-2node-{os.getpid()}-{time.monotonic_ns()}"
    # The nodes without the numerics pins this process runs with (conftest): a cluster's raylets have their own
    # environment, so only the tasks' runtime environment can make their workers compute as the session's Ray did.
    env = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV}
    env.update({"RAY_AUTH_MODE": "disabled", "FACTORY_TEST_MARK": mark})
    head = [
        ray_bin,
        "start",
        "--head",
        f"--port={port}",
        "--num-cpus=1",
        "--include-dashboard=false",
        "--node-ip-address=127.0.0.1",
    ]
    worker = [ray_bin, "start", f"--address=127.0.0.1:{port}", "--num-cpus=1", "--node-ip-address=127.0.0.1"]
    try:
        subprocess.run(head, check=True, env=env, capture_output=True, timeout=120)
        subprocess.run(worker, check=True, env=env, capture_output=True, timeout=120)
        out = tmp_path / "out"
        run = subprocess.run(
            [
                *FACTORY,
                "run",
                str(_spec_file(tmp_path)),
                "--out",
                str(out),
                "--address",
                f"127.0.0.1:{port}",
                "--no-progress",
            ],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert run.returncode == 0, run.stderr[-3000:]
        nodes = {json.loads(p.read_text())["node"]["ray_node_id"] for p in (out / "manifests").glob("*.json")}
        assert len(nodes) == 2, nodes  # both nodes did work
        assert job_arrays(out) == arrays
        assert all(json.loads(p.read_text())["numerics"]["portable"] for p in (out / "manifests").glob("*.json"))
    finally:
        kill_marked(mark)  # only this cluster's processes: `ray stop` would also end the session's Ray


def test_status_reads_the_ledger(clean_run) -> None:
    out, arrays = clean_run
    done = subprocess.run([*FACTORY, "status", str(out), "--json"], capture_output=True, text=True, check=True)
    totals = json.loads(done.stdout)["totals"]
    assert totals["shards"]["done"] == len(arrays)


def test_unwritable_output_fails_before_anything_is_written(ray_session, tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    from factory.core.storage import OutputError

    with pytest.raises(OutputError, match=f"not writable: {blocker} is a file, not a folder") as info:
        run_job(_spec(), str(blocker / "out"), progress=False)
    assert str(blocker / "out") in str(info.value)
    assert blocker.read_text() == "not a directory"


def test_same_seed_gives_same_object_records(clean_run, tmp_path) -> None:
    out, _ = clean_run
    a = sorted((out / "objects").glob("*.npz"))
    spec = _spec()
    ctx = TaskContext(spec.model_dump(mode="json"), str(tmp_path))
    from factory.generation.job_plan import make_plan

    for source in make_plan(spec).objects:
        object_task(ctx, source)
    b = sorted((tmp_path / "objects").glob("*.npz"))
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]
    with np.load(a[0], allow_pickle=False) as z:
        assert "robust_ferrari_canny" in z.files


@pytest.mark.parametrize(
    ("signum", "code", "said"), [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM")], ids=["int", "term"]
)
def test_ctrl_c_stops_cleanly_and_resume_completes(clean_run, tmp_path, signum, code, said) -> None:
    """Ctrl-C, and SIGTERM (what `ray job stop` and a pod's deletion send) the same way: exit 130 or 143, the
    ledger saved with no shard left running, the lock released, and a resume completes the same arrays."""
    _, arrays = clean_run
    out = tmp_path / "out"
    mark = f"factory-test-{os.getpid()}-{time.monotonic_ns()}"
    proc = subprocess.Popen(
        [*FACTORY, "run", str(_spec_file(tmp_path)), "--out", str(out), "--no-progress"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "FACTORY_TEST_MARK": mark},
        # A shell runs background jobs with SIGINT ignored, and Python keeps it ignored: give the job the
        # default disposition, as a terminal would, so Ctrl-C reaches it however the tests were started.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        # The ledger appears once Ray is up and the loop starts: interrupt right then, mid-job.
        while time.monotonic() < deadline and not (out / "ledger.json").exists():
            time.sleep(0.02)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    finally:
        kill_marked(mark)
    if proc.returncode == 0:
        pytest.skip("the job finished before the signal arrived")
    assert proc.returncode == code, err[-2000:]
    assert f"interrupted ({said}); continue with: factory resume" in err and "Traceback" not in err, err[-2000:]
    ledger = json.loads((out / "ledger.json").read_text())
    assert f"interrupted ({said})" in ledger["note"]
    assert not (out / ".lock.json").exists()
    assert not any(e["state"] == "running" for e in ledger["shards"].values())
    result = run_job(_spec(), str(out), progress=False)
    assert result.ok and job_arrays(out) == arrays


def test_full_disk_leaves_no_committed_shard(clean_run, tmp_path, monkeypatch) -> None:
    import errno

    import factory.generation.shards as shards
    from factory.core.storage import OutputError
    from factory.generation.job_plan import make_plan

    spec = _spec()
    ctx = TaskContext(spec.model_dump(mode="json"), str(tmp_path))
    source = make_plan(spec).objects[0]
    outcome = object_task(ctx, source)
    shard, pose = outcome.shards[0]

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(shards, "_write_zarr", full)
    with pytest.raises(OutputError, match="No space left"):
        shard_task(ctx, source.object_id, shard, pose, 0)
    assert not (tmp_path / manifest_path(shard)).exists()
    assert not (tmp_path / shard_path(shard, "zarr")).exists()


def test_two_copies_of_one_mesh_get_their_own_shards(ray_session, tmp_path) -> None:
    meshes = tmp_path / "meshes"
    for folder in ("a", "b"):
        (meshes / folder).mkdir(parents=True)
        trimesh.creation.box((0.03, 0.04, 0.05)).export(meshes / folder / "box.stl")
    spec = parse_spec(
        {**json.loads(json.dumps(BASE)), "objects": {"source": "directory", "path": str(meshes), "count": 10}}
    )
    result = run_job(spec, str(tmp_path / "out"), progress=False)
    assert result.ok and result.objects["done"] == 2
    owners = {}
    for path in (tmp_path / "out" / "manifests").glob("*.json"):
        meta = json.loads(path.read_text())
        owners.setdefault(meta["object_id"], set()).add(meta["shard_id"])
    assert len(owners) == 2
    a, b = owners.values()
    assert a and b and not a & b


class _FakeRay:
    """Just what the watchdog calls: get (scripted start-log replies, or an error) and cancel."""

    class exceptions:  # noqa: N801 - the shape of ray.exceptions
        RayError = RuntimeError

    def __init__(self, replies: list) -> None:
        self.replies, self.cancelled = replies, []

    def get(self, ref, timeout=None):
        reply = self.replies.pop(0)
        if isinstance(reply, Exception):
            raise reply
        return reply

    def cancel(self, ref, force: bool) -> None:
        self.cancelled.append(ref)


def test_the_watchdog_times_attempts_from_their_start_and_survives_a_lost_start_log(monkeypatch) -> None:
    import types

    from factory.generation import scheduler

    clock = [0.0]
    monkeypatch.setattr(scheduler.time, "monotonic", lambda: clock[0])
    runner = scheduler._Runner.__new__(scheduler._Runner)
    runner.spec = _spec(scheduler__shard_timeout_s=10.0)
    runner.start_log = types.SimpleNamespace(drain=types.SimpleNamespace(remote=lambda: "drain"))
    runner.start_log_instance, runner.started, runner.last_drain = None, {}, float("-inf")
    # s1 runs; s2 waits for a CPU; s3 is the retry (attempt 2) of an attempt whose start arrives late.
    runner.inflight = {"r1": ("shard", "s1", "shard:s1:1"), "r2": ("shard", "s2", "shard:s2:1")}
    runner.inflight["r3"] = ("shard", "s3", "shard:s3:2")
    runner.ray = _FakeRay(
        [
            ("A", ["shard:s1:1"]),  # t = 0
            ("A", ["shard:s3:1"]),  # t = 20: the cancelled first attempt of s3 announces itself, too late
            RuntimeError("the start log's process died"),  # t = 21: what it held is lost
            ("B", []),  # t = 25: back, restarted
            ("B", []),  # t = 32
            ("C", []),  # t = 33: restarted again between two asks, s4 in flight unannounced
            ("C", []),  # t = 44
        ]
    )
    cancelled_at = {}
    for t in (0.0, 0.5, 20.0, 21.0, 25.0, 32.0, 33.0, 44.0):  # 0.5: within a second of the last ask: no ask
        clock[0] = t
        if t == 33.0:
            runner.inflight = {"r4": ("shard", "s4", "shard:s4:1")}
        before = len(runner.ray.cancelled)
        runner._watchdog()
        for ref in runner.ray.cancelled[before:]:
            cancelled_at.setdefault(ref, t)
    # s1 started at 0: late at 20. s2 queued and s3's retry: unknown until the log was lost at 21, then late at 32
    # (not at 20 through the first attempt's late start). s4: timed from the restart seen at 33, late at 44.
    assert cancelled_at == {"r1": 20.0, "r2": 32.0, "r3": 32.0, "r4": 44.0}
    assert runner.ray.replies == []


def test_resume_says_when_kept_shards_were_made_by_other_code(tiny_job, tmp_path) -> None:
    import json
    import shutil

    from click.testing import CliRunner

    from factory.cli import cli

    job = shutil.copytree(tiny_job, tmp_path / "job")  # resume rewrites the ledger: not the shared fixture's
    same = CliRunner().invoke(cli, ["resume", str(job), "--no-progress"])
    assert same.exit_code == 0 and "made by other code" not in same.stderr, same.stderr
    manifest = sorted((job / "manifests").glob("*.json"))[0]
    record = json.loads(manifest.read_text())
    record["code_version"] = {**record["code_version"], "git_commit": "0" * 40}  # as if made by another commit
    manifest.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    other = CliRunner().invoke(cli, ["resume", str(job), "--no-progress"])
    assert other.exit_code == 0, other.output
    assert "note: 1 committed shard(s) kept were made by other code" in other.stderr
    assert "0" * 40 in other.stderr and "factory audit --reproduce K" in other.stderr


def test_an_older_output_refuses_todays_defaults_naming_the_sampler_it_was_made_with(tmp_path) -> None:
    """An output made with the seed overview's sampler, before the sampler fields existed (job.json without them),
    met by a spec that leaves them at today's defaults: refused before anything is planned or written, and the
    message names both samplers and both contact models, not a missing value."""
    from factory.core.layout import JOB_FILE
    from factory.core.storage import OutputStore
    from factory.generation.job_output import job_record
    from factory.generation.scheduler import check_output

    base = {"name": "older", "seed": 5, "objects": {"count": 2}}
    old = parse_spec({**base, "grasps": {"sampler": "factory", "contact_model": "mesh"}})
    record = job_record(old).model_dump(mode="json")
    del record["spec"]["grasps"]["sampler"], record["spec"]["grasps"]["contact_model"]
    store = OutputStore(str(tmp_path / "out"))
    store.write_json_atomic(JOB_FILE, record)
    with pytest.raises(JobMismatch) as info:
        check_output(parse_spec(base), store)
    message = str(info.value)
    assert "grasps.sampler: 'factory' → 'dexnet'" in message
    assert "grasps.contact_model: 'mesh' → 'sdf'" in message
    assert "None" not in message
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [JOB_FILE]
    check_output(old, store)  # the spec it was made with is accepted
