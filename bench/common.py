"""Helpers shared by the benchmarks: each figure is printed as one JSON line."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable
from typing import Any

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


def gqcnn_macs(model: Any, side: int = 32) -> int:
    """Multiply-adds of one forward of ``model`` (a GQCNN) on one (1, side, side) image: its convolutions at the
    resolution they see (one 2 × 2 max-pool after conv1_2) and its linear layers."""
    import torch

    total, size = 0, side
    for name in ("conv1_1", "conv1_2", "conv2_1", "conv2_2"):
        w = getattr(model, name).weight
        total += size * size * w.shape[0] * w.shape[1] * w.shape[2] * w.shape[3]
        if name == "conv1_2":
            size //= 2
    for m in model.modules():
        if isinstance(m, torch.nn.Linear):
            total += m.in_features * m.out_features
    return total


def conv_flops_per_s(batch: int) -> float:
    """FLOP/s of float32 conv1_2 (5 × 5, 64 → 64 channels, 32 × 32, padding 2) on ``batch`` images, best of 3."""
    import torch
    import torch.nn.functional as F

    x, w = torch.randn(batch, 64, 32, 32), torch.randn(64, 64, 5, 5)
    with torch.inference_mode():
        F.conv2d(x, w, padding=2)
        seconds = best_of(lambda: F.conv2d(x, w, padding=2))
    return 2 * batch * 32 * 32 * 64 * 64 * 25 / seconds
