"""Derived seeds depend on the job seed and the id, nothing else."""

from __future__ import annotations

from factory.core.seeding import derive_seed, rng_for


def test_derived_seed_is_stable_and_distinct() -> None:
    assert derive_seed(0, "obj-1") == derive_seed(0, "obj-1")
    seeds = {derive_seed(s, *p) for s in (0, 1) for p in (("a",), ("b",), ("a", "b"), ("ab",))}
    assert len(seeds) == 8  # ("a", "b") and ("ab",) must not collide either
    assert 0 <= derive_seed(2**63 - 1, "x") < 2**64


def test_rng_for_reproduces_draws() -> None:
    assert (rng_for(5, "shard").random(4) == rng_for(5, "shard").random(4)).all()
