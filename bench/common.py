"""Helpers shared by the benchmarks: each figure is printed as one JSON line."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from factory.core.numerics import cpu  # noqa: E402 - after the path: the benchmarks run from a source tree


def emit(bench: str, metric: str, value: float, unit: str, **extra: object) -> None:
    """Print one measurement as a JSON line."""
    record = {"bench": bench, "metric": metric, "value": round(float(value), 6), "unit": unit}
    record.update(extra)
    # The CPU's model and result-relevant ISA flags: a figure holds for that kind of CPU only.
    record["host"] = {"cpus": os.cpu_count(), "python": platform.python_version(), "cpu": cpu()}
    print(json.dumps(record, sort_keys=True), flush=True)


def best_of(fn: Callable[[], object], repeats: int = 3) -> float:
    """Fastest wall time of ``repeats`` calls of ``fn``, in seconds."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best
