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

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()
