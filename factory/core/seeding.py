"""Seeds: every random draw comes from a generator derived from the job seed and a stable id.

A derived seed depends only on the job seed and the id's parts (strings such as an object id or a
shard id), never on scheduling order, worker count, retries or wall time.
"""

from __future__ import annotations

import hashlib

import numpy as np


def derive_seed(job_seed: int, *parts: str) -> int:
    """A 64-bit seed for ``parts`` under ``job_seed`` (0 ≤ job_seed < 2**63)."""
    if job_seed < 0:
        raise ValueError(f"job seed must be non-negative, got {job_seed}")
    digest = hashlib.sha256("\x1f".join(("grasp-factory", str(job_seed), *parts)).encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "little")


def rng_for(job_seed: int, *parts: str) -> np.random.Generator:
    """A PCG64 generator seeded from :func:`derive_seed`."""
    return np.random.Generator(np.random.PCG64(derive_seed(job_seed, *parts)))
