"""`factory run` submitted as a Ray Job, as deploy/README.md ("Ray Jobs") documents it: a head started by
``ray start --head --dashboard-host=127.0.0.1`` (loopback only, token authentication with a token of its own, ports
of its own beside the test session's Ray; tests/ray_nodes.py), then ``ray job submit --working-dir <repo> --
python -m factory run …``. The entrypoint runs the uploaded working dir's code with the Python that runs Ray (PATH
of the nodes, not a git-ignored ``.venv`` inside the working dir, which Ray does not upload), and joins the job's
cluster through the ``RAY_ADDRESS`` Ray sets: every record names the head's node id, where a second, single-node
Ray would have a node id of its own. The output equals the session's single-node ``tiny_job`` byte for byte,
`factory status` reads it, and every socket the head's processes listen on (dashboard and Jobs API included) is
on loopback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import TINY_JOB
from ray_nodes import RAY, node_processes, output_digests, output_nodes, running_cluster
from test_ray_security import listeners

from factory.core.ray_connect import is_loopback

REPO = Path(__file__).resolve().parent.parent
JOB_TIMEOUT_S = 600  # upload, runtime env, the tiny job on one CPU of a loaded 2-core machine

pytestmark = [pytest.mark.ray, pytest.mark.slow]


@pytest.fixture
def head():
    """A one-CPU head on loopback with the dashboard and the Jobs API, stopped (by pid) however the test ends."""
    with running_cluster("rjs", loopback=True) as cluster:
        yield cluster


def test_ray_job_submit_runs_factory_on_the_jobs_cluster(head, tiny_job, tmp_path):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(json.dumps(TINY_JOB))  # JSON is YAML
    out = tmp_path / "out"
    submit = [str(RAY), "job", "submit", "--address", head.dashboard_url, "--submission-id", "factory-tiny"]
    entrypoint = ["python", "-m", "factory", "run", str(spec), "--out", str(out), "--no-progress"]
    proc = subprocess.run(
        [*submit, "--working-dir", str(REPO), "--", *entrypoint],
        env=head.env,
        capture_output=True,
        text=True,
        timeout=JOB_TIMEOUT_S,
    )
    logs = proc.stdout[-4000:] + proc.stderr[-4000:]
    assert proc.returncode == 0, logs
    assert "Job 'factory-tiny' succeeded" in proc.stdout + proc.stderr, logs

    status = subprocess.run(
        [str(RAY), "job", "status", "--address", head.dashboard_url, "factory-tiny"],
        env=head.env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "Job 'factory-tiny' succeeded" in status.stdout, status.stdout + status.stderr  # the Jobs API's record

    # The job's cluster did the work: one node, the head (a Ray of its own would be another node id).
    (node,) = head.nodes
    sockets = listeners({pid: "" for pid in node_processes(node.temp_dir)})
    assert any(s.port == int(head.dashboard_url.rsplit(":", 1)[1]) for s in sockets), sockets  # not vacuous
    assert not [s for s in sockets if not is_loopback(s.host)], f"the head listens beyond loopback: {sockets}"
    assert set(output_nodes(out).values()) == {node.node_id}
    assert output_digests(out) == output_digests(tiny_job)

    factory = Path(sys.executable).with_name("factory")
    shown = subprocess.run([str(factory), "status", "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert shown.returncode == 0, shown.stderr[-3000:]
    totals = json.loads(shown.stdout)["totals"]
    expected = json.loads((tiny_job / "ledger.json").read_text())["totals"]
    assert totals == expected and totals["shards"]["failed"] == 0 and totals["datapoints"] > 100
