"""Portable numerics: the arithmetic of generation, and so its bytes, the same on every x86-64 CPU.

Three libraries choose their code by the CPU they run on, and the paths round differently. On a 2-core AMD EPYC
(AVX2, FMA3), each of them alone changed the smoke job's arrays (stable poses, hence everything after them):

- numpy 2.4 dispatches its loops by ISA group (``X86_V3``: AVX2 and FMA3; ``X86_V4`` and the ``AVX512_*``
  groups); ``NPY_DISABLE_CPU_FEATURES`` naming every group keeps the build's baseline (``X86_V2``), read once
  when numpy is imported;
- OpenBLAS (numpy's and scipy's) picks kernels per CPU model; ``OPENBLAS_CORETYPE=Nehalem`` is the SSE kernel
  set that every CPU numpy's baseline runs on can run, read when the library loads; one thread, so no sum is
  split by the core count of a node;
- Mesa's llvmpipe (OSMesa, and EGL without a GPU) compiles its shaders for the host's vector width and FMA;
  ``GALLIUM_OVERRIDE_CPU_CAPS=sse4.1`` and ``LP_NATIVE_VECTOR_WIDTH=128`` compile them for SSE4.1, read at the
  first context.

Each is read by its library at load time, so the variables (:data:`PORTABLE_ENV`) are set in the environment of
every process that generates arrays before it imports numpy: a local Ray that
:func:`factory.core.ray_connect.connect_ray` starts inherits them (raylet and workers), each task on any other Ray
carries them as its runtime environment (:mod:`factory.generation.scheduler`), and the ``factory`` command and the test
suite set them in their own process first thing (:func:`apply`). :func:`state` reads back what the libraries actually
run, so a task's manifest records it and ``audit`` can tell portable shards from others.

Not covered, because the library offers no switch: Embree (embreex exposes no device configuration) picks its
ray-triangle kernels by CPU. Only the index of the triangle a ray hits comes from Embree (trimesh recomputes the
hit point in float64 with numpy), so its results can differ only for a ray through an edge or vertex shared by
two triangles at the same distance. glibc's libm picks FMA variants on every CPU with FMA (all that AVX2 implies),
so it differs only on CPUs older than AVX2; the measured smoke job did not change with them masked.
"""

from __future__ import annotations

import importlib
import os
import platform
import sys
from collections.abc import Iterator, MutableMapping
from contextlib import contextmanager
from functools import cache
from typing import Any

# numpy 2.4's dispatch groups above its x86-64 baseline (``numpy._core._multiarray_umath.__cpu_dispatch__``);
# a name numpy does not know is ignored with an ImportWarning, so the list may name groups of other releases.
NUMPY_DISPATCH_GROUPS = ("X86_V3", "X86_V4", "AVX512_ICL", "AVX512_SPR")
BLAS_CORETYPE = "Nehalem"

PORTABLE_ENV: dict[str, str] = {
    "NPY_DISABLE_CPU_FEATURES": " ".join(NUMPY_DISPATCH_GROUPS),
    "OPENBLAS_CORETYPE": BLAS_CORETYPE,
    "OPENBLAS_NUM_THREADS": "1",
    "GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1",
    "LP_NATIVE_VECTOR_WIDTH": "128",
}

# CPU flags (Linux /proc/cpuinfo names) whose presence changes which code the libraries above, or torch, run.
RESULT_FLAGS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_bf16",
)


def apply(environ: MutableMapping[str, str] = os.environ) -> bool:
    """Set :data:`PORTABLE_ENV` in ``environ`` (this process's by default). True when it takes effect here:
    numpy is not imported yet (the variables of an imported numpy and its OpenBLAS are already read)."""
    environ.update(PORTABLE_ENV)
    return "numpy" not in sys.modules


@contextmanager
def environment() -> Iterator[None]:
    """:data:`PORTABLE_ENV` in this process's environment for the block (a Ray started in it inherits it), the
    previous values after, so the caller's later subprocesses get their own settings back."""
    saved = {k: os.environ.get(k) for k in PORTABLE_ENV}
    os.environ.update(PORTABLE_ENV)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@cache
def cpu() -> dict[str, Any]:
    """This machine's CPU: ``model`` (its name), ``machine`` (the architecture) and ``flags`` (those of
    :data:`RESULT_FLAGS` it has, in that order)."""
    model, flags = platform.processor() or "unknown", set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name":
                    model = value.strip()
                elif key.strip() == "flags":
                    flags = set(value.split())
                    break
    except OSError:  # not Linux: the model from platform, no flags
        pass
    return {"model": model, "machine": platform.machine(), "flags": [f for f in RESULT_FLAGS if f in flags]}


def _numpy_dispatch() -> list[str]:
    """The dispatch targets numpy's loops run with in this process, e.g. ``["X86_V3", "baseline(X86_V2)"]``
    unpinned on an AVX2 CPU, one baseline entry when pinned."""
    umath = importlib.import_module("numpy._core._multiarray_umath")  # private, so not in numpy's stubs
    current = set()
    for per_type in umath.__cpu_targets_info__.values():
        for info in per_type.values():
            current.add(info["current"])
    return sorted(current)


def _blas() -> tuple[list[str], list[int]]:
    """The kernel sets (OpenBLAS ``architecture``) and thread counts of the BLAS libraries loaded here."""
    from threadpoolctl import threadpool_info

    libs = [lib for lib in threadpool_info() if lib.get("user_api") == "blas"]
    cores = sorted({str(lib.get("architecture")) for lib in libs if lib.get("internal_api") == "openblas"})
    others = sorted({str(lib.get("internal_api")) for lib in libs if lib.get("internal_api") != "openblas"})
    return cores + others, sorted({int(lib.get("num_threads", 0)) for lib in libs})


def state() -> dict[str, Any]:
    """What this process computes with: the CPU, numpy's dispatch targets, the BLAS kernels and threads, the
    llvmpipe settings, and ``portable`` — whether all of them are at the pinned level, so that the arrays made here are
    the arrays any x86-64 CPU makes. Imports numpy (and loads scipy's BLAS) if not yet done."""
    import scipy.linalg  # noqa: F401 - loads scipy's OpenBLAS, so that its kernels are reported too

    dispatch, (cores, threads) = _numpy_dispatch(), _blas()
    gl = {k: os.environ.get(k) for k in ("GALLIUM_OVERRIDE_CPU_CAPS", "LP_NATIVE_VECTOR_WIDTH")}
    portable = (
        all(d.startswith("baseline") for d in dispatch)
        and all(c == BLAS_CORETYPE for c in cores)
        and threads == [1]
        and all(gl[k] == PORTABLE_ENV[k] for k in gl)
    )
    if platform.machine() not in ("x86_64", "AMD64"):
        portable = False  # the pins are x86-64 levels: another architecture rounds its own way
    return {
        "portable": portable,
        "cpu": cpu(),
        "numpy_dispatch": dispatch,
        "blas_cores": cores,
        "blas_threads": threads,
        "llvmpipe": gl,
    }
