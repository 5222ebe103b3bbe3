"""Portable numerics (factory.core.numerics): the same job makes the same bytes whatever the CPU's vector ISA.

On one machine this is shown by turning the wider ISA paths off where the libraries allow it and requiring the
same digests. What the test cannot narrow, and ARCHITECTURE.md names: Embree's ray-triangle kernels (embreex
exposes no device configuration), which decide only which triangle a ray through a shared edge or vertex
reports; and the GPU drivers behind EGL, whose renders are recorded per renderer anyway.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from factory.core import numerics
from factory.datasets.audit import audit_dataset

REPO = Path(__file__).resolve().parent.parent
FACTORY = str(Path(sys.executable).with_name("factory"))

# Every stage: two families, stable poses, grasps, collisions, cameras, renders, patches and the job's noise.
SPEC = {
    "name": "portable",
    "seed": 23,
    "objects": {"source": "procedural", "count": 2, "families": ["bottle", "tool"]},
    "stable_poses": {"max_per_object": 2},
    "grasps": {"target_num_grasps": 25, "num_candidates": 200},
    "camera": {"images_per_stable_pose": 3},
    "noise": {"at_generation": True},
    "scheduler": {"num_cpus": 2},
}

# Narrower than any CPU's own choice, where the libraries take a setting: numpy's dispatch, OpenBLAS's oldest
# kernels, llvmpipe without AVX, glibc's ifuncs (libm among them) without AVX/AVX2/FMA/AVX-512, torch's ATen
# at its default level. factory.core.numerics pins the first three itself; glibc and torch it leaves alone.
NARROWED = {
    "NPY_DISABLE_CPU_FEATURES": " ".join(numerics.NUMPY_DISPATCH_GROUPS),
    "OPENBLAS_CORETYPE": "Prescott",
    "GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1",
    "LP_NATIVE_VECTOR_WIDTH": "128",
    "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX,-AVX2,-FMA,-AVX512F,-AVX512BW,-AVX512VL",
    "ATEN_CPU_CAPABILITY": "default",
}


def _unpinned_env() -> dict[str, str]:
    """This process's environment without the pins (conftest sets them here): what a user's shell has."""
    env = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV}
    env["PYOPENGL_PLATFORM"] = "osmesa"
    return env


def _state(env: dict[str, str]) -> dict:
    code = "import json, numpy; from factory.core import numerics; print(json.dumps(numerics.state()))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_the_pins_are_what_the_libraries_then_run_and_an_unpinned_process_is_told_apart():
    pinned = _state({**_unpinned_env(), **numerics.PORTABLE_ENV})
    assert pinned["portable"] and pinned["numpy_dispatch"] == ["baseline(X86_V2)"]
    assert pinned["blas_cores"] == [numerics.BLAS_CORETYPE] and pinned["blas_threads"] == [1]
    assert pinned["llvmpipe"] == {"GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1", "LP_NATIVE_VECTOR_WIDTH": "128"}
    assert pinned["cpu"] == numerics.cpu() and pinned["cpu"]["model"]
    if "avx2" not in numerics.cpu()["flags"]:
        pytest.skip("this CPU has no AVX2: an unpinned numpy runs its baseline too, nothing to tell apart")
    native = _state(_unpinned_env())
    assert not native["portable"] and "X86_V3" in native["numpy_dispatch"]


def test_apply_sets_every_pin_and_says_whether_it_came_in_time():
    env: dict[str, str] = {"OPENBLAS_CORETYPE": "Haswell"}
    assert numerics.apply(env) is False  # numpy is imported in this process: too late for it
    assert env == numerics.PORTABLE_ENV
    code = "import sys; from factory.core import numerics; print(numerics.apply(), 'numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], env=_unpinned_env(), capture_output=True, text=True)
    assert out.stdout.split() == ["True", "False"]


def _digests(job: Path) -> dict[str, object]:
    """Every shard's per-array sha256 and every object record's, from the manifests; each manifest's numerics."""
    shards = {p.stem: json.loads(p.read_text()) for p in (job / "manifests").glob("*.json")}
    objects = {p.stem: json.loads(p.read_text()) for p in (job / "objects").glob("*.json")}
    for m in [*shards.values(), *objects.values()]:
        assert m["numerics"]["portable"], m["numerics"]
    return {
        "shards": {k: {a: r["sha256"] for a, r in m["arrays"].items()} for k, m in shards.items()},
        "objects": {k: m["sha256"] for k, m in objects.items()},
    }


@pytest.mark.ray
@pytest.mark.slow
def test_a_job_makes_the_same_bytes_with_the_wider_isa_paths_turned_off(tmp_path):
    """The job once from the `factory` command in a plain environment (its local Ray inherits the pins), once
    driven from Python in an environment narrowed below them (OpenBLAS's older kernels, glibc's ifuncs without
    AVX/FMA, ATen at its default level), on a Ray the driver started itself with that environment, so that only
    each task's runtime environment can pin its workers: the same shards, byte for byte, and the same object
    records. (numpy's and llvmpipe's narrowed values are the pins themselves: there is nothing lower to set.)"""
    spec = tmp_path / "job.yaml"
    spec.write_text(yaml.safe_dump(SPEC))
    plain, narrowed = tmp_path / "plain", tmp_path / "narrowed"
    run = subprocess.run(
        [FACTORY, "run", str(spec), "--out", str(plain), "--no-progress"],
        env=_unpinned_env(),
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    code = (
        "import numpy, ray, sys, yaml\n"
        "ray.init(address='local', num_cpus=2, include_dashboard=False, _node_ip_address='127.0.0.1')\n"
        "from factory.generation.scheduler import run_job\nfrom factory.core.spec import parse_spec\n"
        "spec = parse_spec(yaml.safe_load(open(sys.argv[1])))\n"
        "sys.exit(0 if run_job(spec, sys.argv[2], progress=False).ok else 1)\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code, str(spec), str(narrowed)],
        env={**_unpinned_env(), **NARROWED},
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    a, b = _digests(plain), _digests(narrowed)
    assert len(a["shards"]) >= 3 and len(a["objects"]) == 2
    differ = {k: sorted(n for n in v if b["shards"].get(k, {}).get(n) != v[n]) for k, v in a["shards"].items()}
    assert not any(differ.values()) and a["shards"].keys() == b["shards"].keys(), differ
    assert a["objects"] == b["objects"]


def test_audit_names_the_cpu_of_shards_made_with_cpu_specific_numerics(tiny_dataset, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset, ds)
    manifest = sorted((ds / "manifests").glob("*.json"))[0]
    data = json.loads(manifest.read_text())
    assert data["numerics"]["portable"]  # as every worker makes them
    data["numerics"].update(portable=False, numpy_dispatch=["X86_V4"], blas_cores=["SkylakeX"])
    data["numerics"]["cpu"] = {"model": "Some Xeon", "machine": "x86_64", "flags": ["avx2", "avx512f"]}
    manifest.write_text(json.dumps(data))
    report = audit_dataset(ds)
    problems = report.checks["portable numerics"]
    assert len(problems) == 1 and manifest.stem in problems[0]
    assert "Some Xeon [avx2 avx512f]" in problems[0] and "numpy X86_V4" in problems[0] and "SkylakeX" in problems[0]
    assert not audit_dataset(tiny_dataset).checks["portable numerics"]
