"""What a cluster's scheduling costs: per-CPU throughput (datapoints/s per CPU) of one small job on 1, 2 and 3 Ray
nodes started by ``ray start`` on this machine, one CPU each (tests/ray_nodes.py: a head and worker nodes on the
machine's address, token authentication, ports and temp dirs of their own). A node count is one fresh cluster;
the driver is a subprocess that joins it, and the time is run_job's alone (after joining, so that ``ray.init``
does not count; cold workers on every node do, as on a real cluster). The target is at least 90 % of the
one-node per-CPU rate at 2 and 3 nodes.

On a machine with fewer cores than nodes the nodes' CPUs are oversubscribed (3 one-CPU nodes on 2 cores, besides
the driver and Ray's own processes): that figure is measured as it is and marked ``oversubscribed``; it shows the
contention, not the scheduler. So is a machine that other work loads: each line gives the load average, and
``busy_fraction``, the share of the nodes' CPU time spent inside tasks (Σ task seconds / (seconds × CPUs)): what
the scheduling leaves idle, less sensitive to contention than the rate, which also slows the tasks themselves.
Every run's output is compared with the one-node run's, byte for byte.

Usage: ``python bench/bench_scaling.py [--objects 40] [--images 50] [--nodes 3]``; about three minutes here. The job
must be large enough to measure throughput rather than start-up and the idle tail: 4 objects of 8 images (312
datapoints, 4.5 s) gave 51 % at 2 nodes, 40 objects of 50 (18,397 datapoints) 88 %, both on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from common import emit

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
from ray_nodes import LocalCluster, output_digests, output_nodes  # noqa: E402

TARGET = 0.9  # of the one-node per-CPU rate

# argv: spec JSON, output, cluster address. Prints run_job's seconds and result as JSON.
DRIVER = """
import json, sys, time
from factory.core.ray_connect import connect_ray
from factory.generation.scheduler import run_job
from factory.core.spec import parse_spec

spec, out, address = sys.argv[1:4]
ray, _ = connect_ray(address, None)  # joined first: run_job reuses it, and its time is the job's alone
start = time.perf_counter()
result = run_job(parse_spec(json.loads(spec)), out, progress=False)
seconds = time.perf_counter() - start
print(json.dumps({"seconds": seconds, "ok": result.ok, "datapoints": result.datapoints, "tasks": result.shards_run}))
ray.shutdown()
"""


def run_on(nodes: int, spec: dict, work: Path) -> tuple[dict, Path]:
    """The job on a fresh cluster of ``nodes`` one-CPU nodes: the driver's figures and the output folder."""
    root = work / f"c{nodes}"
    root.mkdir()
    cluster = LocalCluster(root, loopback=False)
    out = work / f"out{nodes}"
    try:
        cluster.start_head(num_cpus=1)
        for _ in range(nodes - 1):
            cluster.add_worker(num_cpus=1)
        proc = subprocess.run(
            [sys.executable, "-c", DRIVER, json.dumps(spec), str(out), cluster.gcs_address],
            cwd=REPO,
            env=cluster.env,
            capture_output=True,
            text=True,
            timeout=1800,
        )
    finally:
        cluster.stop()
    if proc.returncode != 0:
        raise RuntimeError(f"the driver on {nodes} node(s) failed:\n{proc.stderr[-3000:]}")
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    figures["nodes_used"] = len(set(output_nodes(out).values()))
    records = [*(out / "objects").glob("*.json"), *(out / "manifests").glob("*.json")]
    figures["task_seconds"] = sum(json.loads(p.read_text())["timings_s"]["total"] for p in records)
    return figures, out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--objects", type=int, default=40)
    parser.add_argument("--images", type=int, default=50, help="images per stable pose")
    parser.add_argument("--nodes", type=int, default=3, help="up to this many nodes (1, 2, …)")
    args = parser.parse_args()
    spec = {
        "name": "scaling",
        "seed": 20170712,
        "objects": {"source": "procedural", "count": args.objects},
        "stable_poses": {"max_per_object": 3},
        "grasps": {"target_num_grasps": 30, "num_candidates": 200},
        "camera": {"images_per_stable_pose": args.images},
    }
    cores = os.cpu_count() or 1
    work = Path(tempfile.mkdtemp(prefix="rbs", dir="/tmp"))  # short: Ray's socket paths
    try:
        base_rate = None
        base_digests = None
        for nodes in range(1, args.nodes + 1):
            load = os.getloadavg()[0]
            figures, out = run_on(nodes, spec, work)
            rate = figures["datapoints"] / figures["seconds"] / nodes
            digests = output_digests(out)
            if base_rate is None:
                base_rate, base_digests = rate, digests
            emit(
                "scaling",
                "datapoints_per_cpu_s",
                rate,
                "datapoints/s/CPU",
                nodes=nodes,
                cpus=nodes,
                cpus_per_node=1,
                nodes_used=figures["nodes_used"],
                seconds=figures["seconds"],
                datapoints=figures["datapoints"],
                shard_tasks=figures["tasks"],
                busy_fraction=figures["task_seconds"] / (figures["seconds"] * nodes),
                load_avg_1m_before=load,
                of_one_node=rate / base_rate,
                target_of_one_node=TARGET,
                identical_to_one_node=digests == base_digests,
                oversubscribed=nodes > cores,
                note=f"{nodes} one-CPU nodes on {cores} cores" + (": CPU-oversubscribed" if nodes > cores else ""),
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
