"""A job on a cluster of three nodes started by ``ray start`` on this machine (a head and two workers, one CPU each;
tests/ray_nodes.py, which also says why such a cluster cannot be loopback-only), one worker node killed mid-job.

The driver runs in a subprocess (`run_job` with the head's address; this pytest process may hold the session's
Ray). Its task bodies are the factory's, except that the first task to start on the doomed node notes its key
and waits there, so that the kill finds a task running on that node rather than racing a sub-second task. The
job must then complete through the driver's retries (that task's ledger entry shows a second attempt), with its
records made on the two surviving nodes, and byte-identical to the session's single-node ``tiny_job``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import TINY_JOB
from ray_nodes import output_digests, output_nodes, running_cluster

REPO = Path(__file__).resolve().parent.parent
HELD_WAIT_S = 300  # for a task to start on the doomed node (cluster joined, plan made, tasks spread)
JOB_TIMEOUT_S = 600  # the job's end after the kill: Ray notices the dead node, the driver retries

pytestmark = [pytest.mark.ray, pytest.mark.slow]

# argv: spec JSON, output, cluster address, the doomed node's id, a folder for the note. Prints the result as JSON.
DRIVER = """
import json, os, sys, time
import ray
from factory.generation.scheduler import TaskBodies, run_job
from factory.core.spec import parse_spec
from factory.generation.tasks import object_task, shard_task

spec, out, address, doomed, notes = sys.argv[1:6]
HOLD_S = 300.0  # longer than the test waits to kill the node


def held_on_doomed_node(body):
    def wrapper(ctx, *args):
        if ray.get_runtime_context().get_node_id() == doomed:
            key = args[0].object_id if body is object_task else args[1]
            try:  # the first task there only
                fd = os.open(os.path.join(notes, "claim"), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                pass
            else:
                os.close(fd)
                # written whole, then renamed: the test kills the node as soon as the note exists
                with open(os.path.join(notes, "held.tmp"), "w") as f:
                    json.dump({"key": key, "pid": os.getpid()}, f)
                os.replace(os.path.join(notes, "held.tmp"), os.path.join(notes, "held.json"))
                time.sleep(HOLD_S)
        return body(ctx, *args)

    wrapper.__name__ = wrapper.__qualname__ = f"held_{body.__name__}"
    return wrapper


bodies = TaskBodies(object_body=held_on_doomed_node(object_task), shard_body=held_on_doomed_node(shard_task))
result = run_job(parse_spec(json.loads(spec)), out, address=address, progress=False, bodies=bodies)
print(json.dumps({"ok": result.ok, "datapoints": result.datapoints, "failed": result.failed}))
"""


@pytest.fixture
def cluster():
    """Head and two worker nodes, one CPU each, all stopped (by pid) however the test ends."""
    with running_cluster("rmn", loopback=False, workers=2) as nodes:
        yield nodes


def test_a_killed_worker_node_costs_retries_not_bytes(cluster, tiny_job, tmp_path):
    head, survivor, doomed = cluster.nodes
    out, notes = tmp_path / "out", tmp_path / "notes"
    notes.mkdir()
    held = notes / "held.json"
    log = tmp_path / "driver.log"
    command = [sys.executable, "-c", DRIVER, json.dumps(TINY_JOB), str(out), cluster.gcs_address, doomed.node_id]
    with open(log, "w") as sink:
        driver = subprocess.Popen([*command, str(notes)], cwd=REPO, env=cluster.env, stdout=sink, stderr=sink)
    try:
        deadline = time.monotonic() + HELD_WAIT_S
        while not held.exists():
            assert driver.poll() is None, f"the driver ended first:\n{log.read_text()[-4000:]}"
            assert time.monotonic() < deadline, f"no task started on {doomed.name}:\n{log.read_text()[-4000:]}"
            time.sleep(0.2)
        cluster.kill(doomed)
        driver.wait(timeout=JOB_TIMEOUT_S)
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    text = log.read_text()
    assert driver.returncode == 0, text[-4000:]
    result = json.loads(text.strip().splitlines()[-1])
    assert result["ok"] and not result["failed"], result

    key = json.loads(held.read_text())["key"]
    ledger = json.loads((out / "ledger.json").read_text())
    entry = ledger["objects"].get(key) or ledger["shards"][key]
    assert entry["state"] == "done" and entry["attempts"] >= 2, entry  # lost with the node, then run again

    # Spread: the doomed node ran a task (held, then killed); the records come from both surviving nodes.
    assert set(output_nodes(out).values()) == {head.node_id, survivor.node_id}
    assert output_digests(out) == output_digests(tiny_job)
