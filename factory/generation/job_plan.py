"""The deterministic plan of a job: which objects, which tasks, and how shard ids and seeds are derived.

A job has two kinds of task. An *object task* runs once per object: prepare the mesh, find its stable
poses, sample grasps, compute robust quality and per-pose collision (Dex-Net computes these once per
object), and store the result as the object's record. A *shard task* runs once per (object, stable pose):
render, cut grasp images and write one shard. The stable poses of an object are known only after its
object task, so the plan fixes the objects and the rule that names every shard:

    shard id   = sha256("shard", config hash, object id, object content hash, pose index)[:20]
    shard seed = derive_seed(job seed, "shard", shard id)

Neither depends on scheduling order, retries or the number of workers.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np

from factory.core.formats import JOB_FORMAT, ObjectSourceRecord, PlanRecord
from factory.core.hashing import canonical_json, sha256_hex
from factory.core.seeding import derive_seed
from factory.core.spec import JobSpec
from factory.generation.objects import ObjectSource, SourceError, object_sources

SHARD_ID_HEX = 20


def shard_id(config_hash: str, object_id: str, content_hash: str, pose_index: int) -> str:
    """The stable id of one (object, stable pose) shard. The object id keeps two copies of one mesh (a folder
    with duplicates) apart: each gets its own shards, writer and camera draws."""
    return sha256_hex(canonical_json(["shard", config_hash, object_id, content_hash, pose_index]))[:SHARD_ID_HEX]


def shard_seed(job_seed: int, shard: str) -> int:
    """The seed of a shard's random draws (cameras, noise)."""
    return derive_seed(job_seed, "shard", shard)


def object_seed(job_seed: int, content_hash: str) -> int:
    """The seed of an object task's random draws (grasp sampling, robust quality): keyed by the prepared
    mesh's content, so the same object gets the same grasps whatever its place in the catalog."""
    return derive_seed(job_seed, "grasps", content_hash)


def object_rng(job_seed: int, content_hash: str) -> np.random.Generator:
    """The generator of an object task (and of `factory preview`, which must show the same grasps)."""
    return np.random.Generator(np.random.PCG64(object_seed(job_seed, content_hash)))


@dataclass(frozen=True)
class Plan:
    """The objects of a job, in catalog order, and the config hash their shards are named under."""

    job: str
    config_hash: str
    objects: tuple[ObjectSource, ...]

    def record(self) -> PlanRecord:
        """What ``plan.json`` holds."""
        return PlanRecord(
            format_version=1,
            job=self.job,
            config_hash=self.config_hash,
            shard_id_rule="sha256(['shard', config_hash, object_id, content_hash, pose_index])[:20]",
            shard_seed_rule="derive_seed(job_seed, 'shard', shard_id)",
            objects=tuple(ObjectSourceRecord(**asdict(o)) for o in self.objects),
        )


def object_sources_of(plan: PlanRecord) -> tuple[ObjectSource, ...]:
    """The planned objects of a stored plan."""
    return tuple(ObjectSource(**o.model_dump()) for o in plan.objects)


def duplicate_ids(ids: Iterable[str]) -> list[str]:
    """The ids that occur more than once, sorted."""
    return sorted(i for i, n in Counter(ids).items() if n > 1)


def make_plan(spec: JobSpec, format_version: int = JOB_FORMAT) -> Plan:
    """The plan of ``spec`` in a job of ``format_version`` (job.json's: it decides the config hash, so the shard
    ids); raises :class:`factory.generation.objects.SourceError` if the objects cannot be listed or two share an id
    (every later stage keys objects by id: one would be dropped and the other analysed twice)."""
    objects = tuple(object_sources(spec))
    repeated = duplicate_ids(o.object_id for o in objects)
    if repeated:
        raise SourceError(f"object ids must be unique; these name several objects: {', '.join(repeated[:10])}")
    return Plan(spec.name, spec.config_hash(format_version), objects)
