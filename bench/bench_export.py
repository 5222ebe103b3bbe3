"""gqcnn export and import on a real dataset: datapoints/s each way and bytes per datapoint, per compression.

Export (``factory export``) reads every chunk, checks it against checksums.json and writes the tensor files; import
(``factory import``) reads them back into a dataset, validating every file, without the statistics report (plots,
not data: ``report=False``, as ``merge_data_datapoints_per_s`` leaves it out of merge). The issue's target is
100,000 datapoints/s both ways (issue 14). Every record carries the CPU seconds the process used (all threads) and
the 1-minute load average, since the machine is shared: wall time is what a user waits, CPU time what it costs.

Usage: ``python bench/bench_export.py [--dataset /work/runs/m14/dataset-zarr] [--compression auto none ...]``.
A checkout whose export has no ``compression`` argument (before issue 14) is measured once, as "baseline"
(np.savez_compressed, zlib level 6).
"""

from __future__ import annotations

import argparse
import inspect
import os
import resource
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from common import emit

from factory.datasets.dataset import open_dataset
from factory.datasets.gqcnn.export import export_gqcnn
from factory.datasets.gqcnn.importer import import_gqcnn

TARGET = 100_000  # datapoints/s, export and import (issue 14)


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _timed(fn: Callable[..., object], *args: object, **kwargs: object) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one call ``fn(*args, **kwargs)``."""
    wall, cpu = time.perf_counter(), _cpu_seconds()
    fn(*args, **kwargs)
    return time.perf_counter() - wall, _cpu_seconds() - cpu


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--dataset", default="/work/runs/m14/dataset-zarr")
    parser.add_argument("--compression", nargs="+", default=["auto", "none", "deflate-1", "deflate-6"])
    parser.add_argument("--work", default=None, help="scratch folder (default: a new one under /tmp, removed)")
    args = parser.parse_args()
    has_option = "compression" in inspect.signature(export_gqcnn).parameters
    settings = args.compression if has_option else ["baseline"]
    n = open_dataset(args.dataset).num_datapoints
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="exp-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        for setting in settings:
            out, back = work / f"gqcnn-{setting}", work / f"back-{setting}"
            shutil.rmtree(out, ignore_errors=True)
            shutil.rmtree(back, ignore_errors=True)
            options = {"compression": setting} if has_option else {}
            load = os.getloadavg()[0]
            wall, cpu = _timed(export_gqcnn, args.dataset, out, progress=False, **options)
            common = {"compression": setting, "datapoints": n, "target": TARGET}
            emit(
                "export",
                "export_datapoints_per_s",
                n / wall,
                "datapoints/s",
                **common,
                seconds=round(wall, 3),
                cpu_seconds=round(cpu, 3),
                load_1min=load,
            )
            size = sum(p.stat().st_size for p in (out / "tensors").iterdir())
            emit("export", "bytes_per_datapoint", size / n, "bytes", compression=setting, datapoints=n)
            load = os.getloadavg()[0]
            wall, cpu = _timed(import_gqcnn, out, back, progress=False, report=False)
            emit(
                "export",
                "import_datapoints_per_s",
                n / wall,
                "datapoints/s",
                **common,
                seconds=round(wall, 3),
                cpu_seconds=round(cpu, 3),
                load_1min=load,
                note="without the statistics report",
            )
            shutil.rmtree(out)
            shutil.rmtree(back)
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
