"""The scheduler's recovery paths, on a real Ray: a hung shard cancelled by the watchdog and retried, transient
exceptions retried and others not, retries running out, a cluster address that is unreachable or malformed, and
shard workers recycled after ``scheduler.worker_max_calls`` tasks.

Faults happen inside the workers: run_job runs task bodies wrapped by tests/faults.py (``bodies=``), which notes
every call of its target there, so each test checks the driver's ledger against what the workers saw. The
undisturbed run is the session's ``tiny_job``: scheduler settings do not enter the config hash, so every run here
makes its shard ids, and committed shards must carry its array digests (dtype, shape, sha256), each shard verified
against them. The runs with a 2 s timeout start from tiny_job's object records and so run only shard tasks (a
resume): the timeout applies to every task, and this keeps the analysis out of it. A cold shard task (its renderer
starting) took up to 1.7 s here with the machine loaded, so another shard may be cancelled too: the watchdog test
allows retries and asserts exact attempts only for its target; the test where retries run out (max_retries 1)
assumes no other shard runs past the timeout twice.
"""

from __future__ import annotations

import functools
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import TINY_JOB
from faults import calls, faulty, ship_by_value

import factory.generation.scheduler
from factory.cli import cli
from factory.core.errors import EXIT_REFUSED, EXIT_UNAVAILABLE
from factory.core.layout import LEDGER_FILE, LOCK_FILE, manifest_path, record_paths
from factory.core.spec import JobSpec, parse_spec
from factory.core.storage import OutputStore
from factory.generation.scheduler import TaskBodies, run_job
from factory.generation.tasks import object_task, shard_task, valid_shard

REPO = Path(__file__).resolve().parent.parent
# The watchdog's shard_timeout_s in these runs. It applies to every shard of the job, so it must be far above what a
# healthy shard of the tiny job takes on a loaded 2-core machine (a second, under 2 s only when idle: at 2 s a retry
# of the hung shard was itself cancelled once), and far below faults.HANG_S, so that only the hung call meets it.
TIMEOUT_S = 10.0
START_NOTICE_SLACK_S = 1.0  # how much earlier than its note a task's start may be heard (see the hung-shard test)

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module", autouse=True)
def _faults_by_value() -> None:
    ship_by_value()


def _spec(**scheduler) -> JobSpec:
    return parse_spec({**TINY_JOB, "scheduler": scheduler})


def _json(out: Path, path: str) -> dict:
    return json.loads((out / path).read_text())


def _digests(out: Path) -> dict[str, dict]:
    """The array records of every committed shard, by shard id, after checking each shard's arrays against them."""
    store = OutputStore(str(out))
    found = {}
    for path in sorted((out / "manifests").glob("*.json")):
        meta = json.loads(path.read_text())
        assert valid_shard(store, meta["shard_id"], meta["format"]) is not None, f"{path}: arrays do not match"
        found[meta["shard_id"]] = meta["arrays"]
    return found


def _filled_shards(job: Path) -> list[tuple[str, str]]:
    """(shard id, object id) of ``job``'s shards that hold datapoints (a pose without an aligned grasp makes an
    empty one), in shard-id order."""
    metas = [json.loads(p.read_text()) for p in sorted((job / "manifests").glob("*.json"))]
    return [(m["shard_id"], m["object_id"]) for m in metas if m["datapoints"] > 0]


def _with_objects_of(job: Path, out: Path) -> Path:
    """A new output holding only ``job``'s object records: a run into it runs only the shard tasks."""
    shutil.copytree(job / "objects", out / "objects")
    return out


def _ended(pid: int, within_s: float = 10.0) -> bool:
    """Whether process ``pid`` is gone (or a zombie) within ``within_s`` seconds."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except FileNotFoundError:
            return True
        if stat.rpartition(")")[2].split()[0] == "Z":
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_a_hung_shard_is_cancelled_after_the_timeout_and_its_retry_completes_the_job(tiny_job, tmp_path) -> None:
    target, _ = _filled_shards(tiny_job)[0]
    out = _with_objects_of(tiny_job, tmp_path / "out")
    notes = tmp_path / "notes"
    bodies = TaskBodies(shard_body=faulty(shard_task, target, "hang", {1}, notes))
    result = run_job(_spec(shard_timeout_s=TIMEOUT_S, max_retries=5), str(out), progress=False, bodies=bodies)
    assert result.ok, result.failed
    # Without the watchdog the hung call would have ended after HANG_S and completed the job as attempt 1, with no
    # second call: the attempts below, not the job's duration, show that it was cancelled.
    first, second = calls(notes)
    assert (first.attempt, second.attempt) == (1, 2)
    # Not cancelled before its time. The driver's clock starts when it hears the attempt start, which the task
    # says before the fault wrapper notes its call: a loaded worker can note it a moment later (0.11 s once).
    assert second.time - first.time >= TIMEOUT_S - START_NOTICE_SLACK_S
    assert _ended(first.pid), "the hung worker was left running"  # a forced cancel ends the process
    ledger = _json(out, LEDGER_FILE)
    assert ledger["shards"][target]["state"] == "done" and ledger["shards"][target]["attempts"] == 2
    for shard, entry in ledger["shards"].items():
        assert _json(out, manifest_path(shard))["attempt"] == entry["attempts"]
    assert _digests(out) == _digests(tiny_job)


@pytest.mark.slow
def test_transient_errors_are_retried_and_the_retry_succeeds(tiny_job, tmp_path) -> None:
    shard, _ = _filled_shards(tiny_job)[0]
    obj = "p00001"
    bodies = TaskBodies(
        object_body=faulty(object_task, obj, "transient", {1}, tmp_path / "object-notes"),
        shard_body=faulty(shard_task, shard, "transient", {1}, tmp_path / "shard-notes"),
    )
    out = tmp_path / "out"
    result = run_job(_spec(), str(out), progress=False, bodies=bodies)
    assert result.ok, result.failed
    assert [c.attempt for c in calls(tmp_path / "object-notes")] == [1, 2]
    assert [c.attempt for c in calls(tmp_path / "shard-notes")] == [1, 2]
    ledger = _json(out, LEDGER_FILE)
    retried = {("objects", obj), ("shards", shard)}
    for kind in ("objects", "shards"):
        for key, entry in ledger[kind].items():
            assert (entry["state"], entry["reason"]) == ("done", None)
            assert entry["attempts"] == (2 if (kind, key) in retried else 1), (kind, key)
    assert _json(out, manifest_path(shard))["attempt"] == 2
    assert _digests(out) == _digests(tiny_job)
    for key in ledger["objects"]:
        data = record_paths(key)[0]
        assert (out / data).read_bytes() == (tiny_job / data).read_bytes()


@pytest.mark.slow
def test_other_errors_are_not_retried_and_are_reported_as_failures(tiny_job, tmp_path) -> None:
    obj = "p00002"
    # A shard of another object: p00002's shards are never planned once it fails.
    shard = next(s for s, owner in _filled_shards(tiny_job) if owner != obj)
    # Only the first call fails: a retry would have succeeded.
    bodies = TaskBodies(
        object_body=faulty(object_task, obj, "error", {1}, tmp_path / "object-notes"),
        shard_body=faulty(shard_task, shard, "error", {1}, tmp_path / "shard-notes"),
    )
    out = tmp_path / "out"
    result = run_job(_spec(), str(out), progress=False, bodies=bodies)
    reasons = {
        obj: f"ValueError: injected: {obj} is broken (call 1)",
        shard: f"ValueError: injected: {shard} is broken (call 1)",
    }
    assert not result.ok and dict(result.failed) == reasons
    assert result.quarantined == ()  # a failing task is not bad input
    assert len(calls(tmp_path / "object-notes")) == len(calls(tmp_path / "shard-notes")) == 1
    ledger = _json(out, LEDGER_FILE)
    assert {k: (e["state"], e["attempts"], e["reason"]) for k, e in ledger["objects"].items() if k == obj} == {
        obj: ("failed", 1, reasons[obj])
    }
    assert (ledger["shards"][shard]["state"], ledger["shards"][shard]["attempts"]) == ("failed", 1)
    assert all(e["object_id"] != obj for e in ledger["shards"].values())
    assert not (out / manifest_path(shard)).exists() and not (out / record_paths(obj)[1]).exists()
    reference = {k: v for k, v in _digests(tiny_job).items() if k in ledger["shards"] and k != shard}
    assert _digests(out) == reference


@pytest.mark.slow
def test_retries_running_out_end_in_a_failure_naming_each_shard(tiny_job, tmp_path, monkeypatch) -> None:
    (hung, _), (broken, _) = _filled_shards(tiny_job)[:2]
    # Both calls that max_retries 1 allows fail; a third would succeed.
    body = faulty(shard_task, hung, "hang", {1, 2}, tmp_path / "hung-notes")
    body = faulty(body, broken, "transient", {1, 2}, tmp_path / "broken-notes")
    # The command as a user runs it, its job run with these bodies (the CLI imports run_job when it runs).
    monkeypatch.setattr(
        factory.generation.scheduler, "run_job", functools.partial(run_job, bodies=TaskBodies(shard_body=body))
    )
    out = _with_objects_of(tiny_job, tmp_path / "out")
    job = tmp_path / "job.yaml"
    job.write_text(json.dumps(_spec(shard_timeout_s=TIMEOUT_S, max_retries=1).model_dump(mode="json")))
    # Without the watchdog both hung calls would end and the shard succeed: its reason below shows the cancel.
    done = CliRunner().invoke(cli, ["run", str(job), "--out", str(out), "--no-progress"])
    reasons = {
        hung: "cancelled after the shard timeout",
        broken: f"ConnectionError: injected: {broken} lost its storage connection (call 2)",
    }
    assert done.exit_code == EXIT_REFUSED, done.output
    for shard, reason in reasons.items():
        assert f"failed     {shard}: {reason}" in done.stderr
    assert "2 task(s) failed" in done.stderr
    for notes in ("hung-notes", "broken-notes"):
        assert [c.attempt for c in calls(tmp_path / notes)] == [1, 2]
    ledger = _json(out, LEDGER_FILE)
    for shard, reason in reasons.items():
        assert (ledger["shards"][shard]["state"], ledger["shards"][shard]["attempts"]) == ("failed", 2)
        assert ledger["shards"][shard]["reason"] == reason
        assert not (out / manifest_path(shard)).exists()
    status = CliRunner().invoke(cli, ["status", str(out)])
    assert f"failed      shard {hung}: {reasons[hung]}" in status.output
    assert f"failed      shard {broken}: {reasons[broken]}" in status.output
    reference = {k: v for k, v in _digests(tiny_job).items() if k not in reasons}
    assert _digests(out) == reference


# run_job in a fresh process: in one that has joined a Ray (this session's) connect_ray reuses it.
# ray.init is counted: an address refused before it is called was refused at once, not after its retries.
_RUN_AT = """
import json, sys
import ray
from factory.core.errors import exit_code
from factory.core.ray_connect import RayUnavailable
from factory.generation.scheduler import run_job
from factory.core.spec import parse_spec

inits = []
real_init = ray.init
def counted_init(*args, **kwargs):
    inits.append(kwargs.get("address"))
    return real_init(*args, **kwargs)
ray.init = counted_init

spec = parse_spec(json.loads(sys.argv[1]))
found = {}
for address in sys.argv[3:]:
    before = len(inits)
    try:
        run_job(spec, sys.argv[2], address=address, progress=False)
    except RayUnavailable as exc:
        found[address] = {"message": str(exc), "code": exit_code(exc), "ray_init_calls": len(inits) - before}
print(json.dumps(found))
"""


def test_run_job_raises_ray_unavailable_for_an_unreachable_or_malformed_address(tmp_path) -> None:
    expected = {
        "127.0.0.1:1": "cannot join the Ray cluster at '127.0.0.1:1': nothing answers at 127.0.0.1:1",
        "ray://127.0.0.1:1": "cannot join the Ray cluster at 'ray://127.0.0.1:1': nothing answers at 127.0.0.1:1",
        "127.0.0.1:abc": "'127.0.0.1:abc' is not a Ray address: expected auto, ray://host:10001 or host:port",
        # Left to Ray to parse (last: it reaches ray.init).
        "nohost": "cannot join the Ray cluster at 'nohost': ",
    }
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-c", _RUN_AT, json.dumps(TINY_JOB), str(out), *expected],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    found = json.loads(proc.stdout.splitlines()[-1])
    assert list(found) == list(expected)
    for address, message in expected.items():
        assert found[address]["message"].startswith(message), found[address]
        assert found[address]["code"] == EXIT_UNAVAILABLE
        # Refused before ray.init, which would retry for a minute; only the address left to Ray reaches it.
        assert found[address]["ray_init_calls"] == (1 if address == "nohost" else 0), (address, found[address])
    # No job started there and nothing of one was written (a corrected spec may still use the output): not even the
    # folder, which the lock had made.
    assert not out.exists(), sorted(p.name for p in out.iterdir())


@pytest.mark.parametrize(
    ("command", "address", "message"),
    [
        ("run", "127.0.0.1:abc", "error: '127.0.0.1:abc' is not a Ray address"),
        ("resume", "ray://127.0.0.1:1", "error: cannot join the Ray cluster at 'ray://127.0.0.1:1': nothing answers"),
    ],
)
def test_run_and_resume_exit_unavailable_for_a_bad_address(tiny_job, tmp_path, command, address, message) -> None:
    """``factory run --address 127.0.0.1:1``: tests/test_hardening.py. A malformed address, the ray:// form, and
    resume (its job output untouched)."""
    out = tmp_path / "job"
    shutil.copytree(tiny_job, out)
    ledger = (out / LEDGER_FILE).read_bytes()
    job = tmp_path / "job.yaml"
    job.write_text(json.dumps(TINY_JOB))
    args = ["run", str(job), "--out", str(out)] if command == "run" else ["resume", str(out)]
    proc = subprocess.run(
        [sys.executable, "-m", "factory", *args, "--address", address, "--no-progress"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == EXIT_UNAVAILABLE and message in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert (out / LEDGER_FILE).read_bytes() == ledger and not (out / LOCK_FILE).exists()


@pytest.mark.slow
def test_shard_workers_are_recycled_after_worker_max_calls(tiny_job, tmp_path) -> None:
    out = _with_objects_of(tiny_job, tmp_path / "out")
    result = run_job(_spec(worker_max_calls=1), str(out), progress=False)
    assert result.ok, result.failed

    def pids(job: Path) -> list[int]:
        return [json.loads(p.read_text())["node"]["pid"] for p in (job / "manifests").glob("*.json")]

    recycled, default = pids(out), pids(tiny_job)
    assert len(recycled) == len(default) >= 4
    assert len(set(recycled)) == len(recycled)  # a new process for every shard
    assert len(set(default)) < len(default)  # while with the default of 50, processes ran several shards
    assert _digests(out) == _digests(tiny_job)


def test_a_ledger_that_is_slow_to_write_is_written_less_often(tmp_path, monkeypatch) -> None:
    """Timed rewrites take at most FLUSH_SHARE of the driver's time: a rewrite that costs 0.1 s (on a clock the
    test drives) waits 0.1 / FLUSH_SHARE = 5 s before the next one; a forced rewrite is never held back."""
    import factory.generation.ledger as ledger_module

    clock = [1000.0]
    monkeypatch.setattr(ledger_module.time, "monotonic", lambda: clock[0])
    monkeypatch.setattr(ledger_module.time, "perf_counter", lambda: clock[0])
    writes = []

    def slow_write(store, rel, record):
        writes.append(clock[0])
        clock[0] += 0.1

    monkeypatch.setattr(ledger_module, "write_record", slow_write)
    ledger = ledger_module.Ledger(OutputStore(str(tmp_path)), "j", "h", flush_interval_s=1.0)
    ledger.flush()
    for step in (1.0, 4.8, 5.2):  # seconds after the first write ended
        clock[0] = 1000.0 + 0.1 + step
        ledger.flush()
    assert writes == [1000.0, 1000.0 + 0.1 + 5.2]
    ledger.flush(force=True)
    assert len(writes) == 3
    assert 0.1 / ledger_module.FLUSH_SHARE == pytest.approx(5.0)
