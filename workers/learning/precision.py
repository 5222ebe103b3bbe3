"""The network's arithmetic on a device: float32, or bf16 where the hardware computes it natively.

On a CPU, torch runs bf16 fast only with native bf16 instructions (AMX, or AVX512_BF16); elsewhere it emulates
them. Measured on a 2-core AMD EPYC (AVX2 and FMA3, no AVX-512, no AMX; torch 2.13): the 2017 GQ-CNN's training
step, batch 128, ran 113 images/s in float32 and 5.4 in bf16 autocast (``bench/bench_train.py --model-only``); a
greedy plan over 400 candidates took 1.23 s in float32 and 7.07 s in bf16 (``bench/bench_planning.py``). On an
Intel CPU with AMX the same bf16 training loop ran about 3x float32.
"""

from __future__ import annotations

import warnings
from functools import cache

import torch

PRECISIONS = ("auto", "fp32", "bf16")


@cache
def native_bf16() -> bool:
    """Whether this CPU computes bf16 natively, as torch reports its capabilities (AMX-BF16 or AVX512_BF16)."""
    caps = torch.cpu.get_capabilities()
    return bool(caps.get("amx_bf16") or caps.get("avx512_bf16"))


@cache
def _warn_emulated_bf16() -> None:
    cpu = torch.cpu.get_capabilities().get("cpu_name", "this CPU")
    warnings.warn(
        f"bf16 on {cpu}, which has no native bf16 (no AMX, no AVX512_BF16): torch emulates it, tens of "
        "times slower than float32 for the GQ-CNN (bench/bench_train.py measures it); precision auto chooses float32 "
        "here",
        RuntimeWarning,
        stacklevel=3,
    )


def resolve_precision(precision: str, device: torch.device) -> str:
    """``fp32`` or ``bf16`` for ``precision`` (one of :data:`PRECISIONS`) on ``device``: ``auto`` is bf16 on a
    GPU and on a CPU with native bf16 (:func:`native_bf16`), float32 on any other CPU. An explicit bf16 on a CPU
    without native bf16 is kept, with one warning per process naming the cost."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, not {precision!r}")
    if precision == "auto":
        return "bf16" if device.type == "cuda" or native_bf16() else "fp32"
    if precision == "bf16" and device.type == "cpu" and not native_bf16():
        _warn_emulated_bf16()
    return precision


def use_bf16(bf16: bool | None, device: torch.device) -> bool:
    """A yes/no/auto choice of bf16 (None: auto) as :func:`resolve_precision` settles it on ``device``."""
    asked = "auto" if bf16 is None else ("bf16" if bf16 else "fp32")
    return resolve_precision(asked, device) == "bf16"
