"""Merge and audit on real job outputs: datapoints/s of the merge (everything, and without the fixed-cost report),
new bytes on disk per datapoint, and the audit's datapoints per minute, for each way a dataset can be built:
Zarr in the shard layout (hard links, or copies), Zarr concatenated, and HDF5 (virtual datasets over HDF5 shards).
The gqcnn export is bench/bench_export.py's.

Targets (issue 28, 2 cores): merge 200,000 datapoints/s, audit 8,000,000 datapoints/minute warm, with every
stored byte verified: jobs whose manifests record their stored files (format 2) are verified by hashing those
files; ``audit --deep`` (also measured) decodes every array as before. ``--cold`` drops the page cache before
each merge and audit (root only), so that the disk is measured too. Runs two small jobs at the Dex-Net 2.0
settings first (one with Zarr shards, one with HDF5), unless they are already in --work, or takes an existing
Zarr job with ``--job``. Usage::

    python bench/bench_merge.py [--objects 12] [--work /tmp/bench-merge] [--job OUT] [--cold] [--only shards]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import time
from pathlib import Path

from common import emit

from factory.core.plotting import pyplot
from factory.core.spec import parse_spec
from factory.datasets.audit import audit_dataset
from factory.datasets.merge import merge_job
from factory.datasets.report.writer import write_report
from factory.generation.scheduler import run_job

MERGE_TARGET = 200_000  # datapoints/s
AUDIT_TARGET = 8_000_000  # datapoints/minute
# name → (dataset format, layout, hard links, shard format of the job)
VARIANTS = {
    "shards": ("zarr", "shards", True, "zarr"),
    "shards-copy": ("zarr", "shards", False, "zarr"),
    "concatenated": ("zarr", "concatenated", True, "zarr"),
    "hdf5-virtual": ("hdf5", "concatenated", True, "hdf5"),
}


def _new_bytes(path: Path) -> int:
    """Bytes of the files under ``path`` that no other name shares (a hard-linked shard file costs nothing)."""
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file() and p.stat().st_nlink == 1)


def _drop_caches() -> None:
    subprocess.run(["sync"], check=True)
    Path("/proc/sys/vm/drop_caches").write_text("3\n")


def _load() -> float:
    return os.getloadavg()[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--objects", type=int, default=12)
    parser.add_argument("--work", default="/tmp/bench-merge")
    parser.add_argument("--job", help="An existing Zarr job output to merge (then no HDF5 variant).")
    parser.add_argument("--cold", action="store_true", help="Drop the page cache before each merge and audit.")
    parser.add_argument("--only", nargs="*", choices=sorted(VARIANTS), help="Variants to run (default: all).")
    args = parser.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    # The report's first figure imports matplotlib (a second or more, once per process). Imported here, so that
    # the merge's figure without the report (merge time − a second report's time) does not carry it.
    pyplot()
    jobs = {}
    for shard_fmt in ("zarr", "hdf5"):
        if args.job:
            jobs[shard_fmt] = Path(args.job) if shard_fmt == "zarr" else None
            continue
        job = work / f"job-{shard_fmt}"
        if not (job / "ledger.json").exists():
            spec = parse_spec(
                {"name": "bench", "seed": 7, "objects": {"count": args.objects}, "storage": {"format": shard_fmt}}
            )
            run_job(spec, str(job), progress=False)
        jobs[shard_fmt] = job
    for name in args.only or VARIANTS:
        fmt, layout, links, shard_fmt = VARIANTS[name]
        job = jobs[shard_fmt]
        if job is None:
            continue
        target = work / f"dataset-{name}"
        shutil.rmtree(target, ignore_errors=True)
        if args.cold:
            _drop_caches()
        load = _load()
        start = time.perf_counter()
        cpu = time.process_time()
        result = merge_job(str(job), target, fmt=fmt, progress=False, layout=layout, links=links)
        seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
        start = time.perf_counter()
        write_report(target)  # the report alone, to separate its fixed cost from the per-datapoint work
        report_s = time.perf_counter() - start
        common = {"variant": name, "datapoints": result.datapoints, "cold": args.cold, "load_before": load}
        emit(
            "merge",
            "merge_datapoints_per_s",
            result.datapoints / seconds,
            "datapoints/s",
            target=MERGE_TARGET,
            seconds=seconds,
            cpu_seconds=cpu,
            note="everything: verifying every shard, splits, statistics, plots",
            **common,
        )
        emit(
            "merge",
            "merge_data_datapoints_per_s",
            result.datapoints / max(seconds - report_s, 1e-9),
            "datapoints/s",
            target=MERGE_TARGET,
            report_seconds=report_s,
            note="without the statistics report",
            **common,
        )
        emit(
            "merge",
            "new_bytes_per_datapoint",
            _new_bytes(target) / result.datapoints,
            "bytes",
            note="files no other name shares: hard-linked shard files cost nothing",
            **common,
        )
        for deep in (False, True):
            if args.cold:
                _drop_caches()
            load = _load()
            start = time.perf_counter()
            report = audit_dataset(target, deep=deep)
            seconds = time.perf_counter() - start
            emit(
                "merge",
                "audit_deep_datapoints_per_minute" if deep else "audit_datapoints_per_minute",
                result.datapoints / seconds * 60,
                "datapoints/minute",
                **({} if deep else {"target": AUDIT_TARGET}),
                seconds=seconds,
                ok=report.ok,
                **{**common, "load_before": load},
            )


if __name__ == "__main__":
    main()
