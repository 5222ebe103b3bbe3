"""End to end on this machine: datapoints per second at the Dex-Net 2.0 settings (50 images per stable pose,
100 grasps per object) over 30 procedural objects on a local Ray with every core; the scheduler's overhead
per shard; the parallel efficiency (the tasks' own seconds over wall × cores: target 0.95) and the tasks' time per
datapoint by stage; the driver's CPU time as a fraction of one core (target 0.05: every core it takes is one the workers
lack); peak memory of the driver and of a worker; bytes on disk per datapoint; and the driver's memory
holding the 1,500-object plan and ledger.

Usage: ``python bench/bench_job.py [--objects 30] [--out /tmp/bench-job]``. The output folder is replaced.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import time
from pathlib import Path

from common import best_of, emit

from factory.core.spec import parse_spec
from factory.core.storage import OutputStore
from factory.generation.job_plan import make_plan
from factory.generation.ledger import FLUSH_SHARE, Entry, Ledger
from factory.generation.scheduler import run_job


def _rss_mb() -> float:
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--objects", type=int, default=30)
    parser.add_argument("--out", default="/tmp/bench-job")
    args = parser.parse_args()
    cpus = os.cpu_count() or 1

    before = _rss_mb()
    full = parse_spec({"name": "dexnet2", "seed": 20170712})
    plan = make_plan(full)
    ledger = Ledger(OutputStore(args.out + "-plan"), full.name, plan.config_hash)
    for o in plan.objects:  # ~4 stable poses an object: the shards the ledger would hold
        ledger.objects[o.object_id] = Entry(object_id=o.object_id)
        for k in range(4):
            ledger.shards[f"{o.object_id}-{k}"] = Entry(object_id=o.object_id, pose_index=k)
    emit("job", "driver_rss_with_1500_object_plan", _rss_mb(), "MB", plan_and_ledger_mb=_rss_mb() - before)
    cost = best_of(lambda: ledger.flush(force=True))
    emit(
        "job",
        "ledger_rewrite_seconds_1500_objects",
        cost,
        "s",
        entries=len(ledger.objects) + len(ledger.shards),
        driver_share=cost / max(1.0, cost / FLUSH_SHARE),
        note="one rewrite of ledger.json; driver_share: of the driver's time, at one rewrite a second stretched to "
        "keep them under FLUSH_SHARE",
    )

    spec = parse_spec({"name": "bench", "seed": 20170712, "objects": {"count": args.objects}})
    shutil.rmtree(args.out, ignore_errors=True)
    start, cpu = time.perf_counter(), time.process_time()
    result = run_job(spec, args.out, progress=False)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    manifests = [json.loads(p.read_text()) for p in Path(args.out, "manifests").glob("*.json")]
    objects = [json.loads(p.read_text()) for p in Path(args.out, "objects").glob("*.json")]
    task_s = sum(m["timings_s"]["total"] for m in manifests) + sum(o["timings_s"]["total"] for o in objects)
    store = OutputStore(args.out)
    emit(
        "job",
        "datapoints_per_s",
        result.datapoints / wall,
        "datapoints/s",
        cpus=cpus,
        objects=args.objects,
        datapoints=result.datapoints,
        seconds=wall,
        images_per_stable_pose=50,
    )
    emit(
        "job",
        "parallel_efficiency",
        task_s / (wall * cpus),
        "fraction",
        target=0.95,
        task_seconds=task_s,
        ceiling_datapoints_per_s=result.datapoints / task_s * cpus,
        note="Σ task seconds (object and shard tasks, as their manifests time them) / (wall × cpus); the ceiling is "
        "the rate with every core running tasks back to back",
    )
    stages: dict[str, float] = {}
    for record in [*manifests, *objects]:
        kind = "shard" if "stable_pose" in record else "object"
        for name, seconds in record["timings_s"].items():
            if name != "total":
                stages[f"{kind}.{name}"] = stages.get(f"{kind}.{name}", 0.0) + seconds
        stages[f"{kind}.other"] = (
            stages.get(f"{kind}.other", 0.0)
            + record["timings_s"]["total"]
            - sum(v for k, v in record["timings_s"].items() if k != "total")
        )
    emit(
        "job",
        "task_milliseconds_per_datapoint",
        1000 * task_s / result.datapoints,
        "ms",
        stages={k: round(1000 * v / result.datapoints, 4) for k, v in sorted(stages.items())},
        note="one core's time per datapoint in the tasks, by stage (other: the task's time outside its timed stages: "
        "reading inputs, writing and committing the shard or record)",
    )
    emit(
        "job",
        "scheduler_overhead_per_task",
        (wall * cpus - task_s) / (len(manifests) + len(objects)),
        "s",
        note="(wall × cpus − Σ task seconds) / tasks; includes Ray start-up and idle tail",
    )
    emit(
        "job",
        "driver_cpu_fraction_of_a_core",
        cpu / wall,
        "fraction",
        target=0.05,
        driver_cpu_seconds=cpu,
        shards=len(manifests),
        note="the driver process's CPU time (all its threads, Ray's client included) over the job's wall time",
    )
    emit("job", "worker_peak_rss", max(m["node"]["peak_rss_mb"] for m in manifests), "MB")
    emit("job", "driver_peak_rss", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "MB")
    emit(
        "job",
        "bytes_per_datapoint",
        store.nbytes("shards") / max(result.datapoints, 1),
        "bytes",
        format="zarr",
        codec=spec.storage.codec,
    )
    emit("job", "positive_fraction", result.positives / max(result.datapoints, 1), "fraction", dexnet2_reported=0.212)


if __name__ == "__main__":
    main()
