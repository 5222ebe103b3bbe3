"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def jobs_dir() -> Path:
    return REPO / "jobs"


# pyrender's OpenGL platform is fixed at import: the tests render on the CPU with OSMesa.
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
