"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# pyrender's OpenGL platform is fixed at import: the tests render on the CPU with OSMesa.
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


@pytest.fixture
def jobs_dir() -> Path:
    return REPO / "jobs"


@pytest.fixture(scope="session")
def ray_session():
    """One local Ray for the whole test session (2 CPUs, as on CI)."""
    import ray

    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        log_to_driver=False,
        configure_logging=False,
    )
    yield ray
    ray.shutdown()


TINY_JOB = {
    "name": "tiny",
    "seed": 5,
    "objects": {"source": "procedural", "count": 3, "families": ["box", "cylinder", "mug"]},
    "stable_poses": {"max_per_object": 2},
    "grasps": {"target_num_grasps": 30, "num_candidates": 200},
    "camera": {"images_per_stable_pose": 4},
}


@pytest.fixture(scope="session")
def tiny_job(ray_session, tmp_path_factory) -> Path:
    """A small finished job output (3 objects, ~6 shards, a few hundred datapoints)."""
    from factory.scheduler import run_job
    from factory.spec import parse_spec

    out = tmp_path_factory.mktemp("tiny-job")
    result = run_job(parse_spec(TINY_JOB), str(out), progress=False)
    assert result.ok and result.datapoints > 100
    return out


@pytest.fixture(scope="session")
def tiny_dataset(tiny_job, tmp_path_factory) -> Path:
    """``tiny_job`` merged into a Zarr dataset folder (treat as read-only; copy before damaging it)."""
    from factory.merge import merge_job

    target = tmp_path_factory.mktemp("tiny-ds") / "ds"
    merge_job(str(tiny_job), target, progress=False)
    return target
