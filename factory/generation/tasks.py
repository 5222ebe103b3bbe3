"""The bodies of the two task kinds, as plain functions: the scheduler wraps them in Ray tasks, tests call
them directly. Each task writes its own output (one writer per record or shard) and its manifest last, and
returns a small summary to the driver.
"""

from __future__ import annotations

import os
import resource
import socket
import time
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from factory.core import numerics
from factory.core.formats import (
    ArrayRecord,
    NumericsRecord,
    ObjectManifest,
    RendererRecord,
    ShardLabels,
    ShardManifest,
    ShardRef,
    StablePoseRecord,
    read_record,
    write_record,
)
from factory.core.layout import manifest_path, record_paths, shard_path
from factory.core.provenance import code_version, package_versions
from factory.core.spec import JobSpec
from factory.core.storage import OutputStore
from factory.generation.gripper_mesh import gripper_collision_mesh
from factory.generation.job_plan import object_rng, shard_id, shard_seed
from factory.generation.objects import ObjectSource, prepare_object
from factory.generation.records import decode_record, encode_record, record_checksum, summary
from factory.generation.shards import ArrayInfo, verify_shard, write_shard
from workers.grasps.analysis import analyse_object
from workers.images.datapoints import pose_datapoints
from workers.images.rendering import DepthRenderer, make_renderer
from workers.objects.mesh_prep import MeshError


@dataclass(frozen=True)
class TaskContext:
    """What every task needs besides its own input: the job and where to write. Plain data."""

    spec_json: dict[str, Any]
    output_uri: str
    ray_job_id: str | None = None
    attempt: int = 1
    code: dict[str, Any] = field(default_factory=code_version)
    # The job's config hash, from its plan: the spec above may carry the driver's resolution of
    # render.backend "auto", which must not change the names of the shards.
    config_hash: str | None = None

    def spec(self) -> JobSpec:
        return JobSpec.model_validate(self.spec_json)

    def job_hash(self) -> str:
        return self.config_hash or self.spec().config_hash()


@dataclass(frozen=True)
class ObjectOutcome:
    """Result of an object task: either the shards it makes possible, or why it was quarantined."""

    object_id: str
    content_hash: str | None
    shards: tuple[tuple[str, int], ...]  # (shard id, pose index)
    quarantine_reason: str | None = None
    summary: dict[str, Any] | None = None


@dataclass(frozen=True)
class ShardOutcome:
    shard_id: str
    datapoints: int
    positives: int
    seconds: float


def _node() -> dict[str, Any]:
    try:
        import ray

        node_id = ray.get_runtime_context().get_node_id() if ray.is_initialized() else None
    except Exception:  # noqa: BLE001 - provenance only: never fail a task over it
        node_id = None
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"hostname": socket.gethostname(), "pid": os.getpid(), "ray_node_id": node_id, "peak_rss_mb": peak_mb}


@cache
def _numerics() -> NumericsRecord:
    """What this worker process computes with: fixed once its libraries are loaded."""
    return NumericsRecord(**numerics.state())


def valid_object_record(store: OutputStore, object_id: str) -> ObjectManifest | None:
    """The manifest of an object's record when the record is complete and its checksum matches, else None."""
    data_path, manifest = record_paths(object_id)
    if not store.exists(manifest) or not store.exists(data_path):
        return None
    try:
        meta = read_record(ObjectManifest, store, manifest)
        ok = meta.sha256 == record_checksum(store.read_bytes(data_path))
    except (OSError, ValueError):  # a damaged manifest (DamagedRecord is a ValueError) means: redo the object
        return None
    return meta if ok else None


def object_task(ctx: TaskContext, source: ObjectSource) -> ObjectOutcome:
    """Prepare one object and run its grasp stage; write ``objects/<id>.npz`` then its manifest."""
    spec = ctx.spec()
    store = OutputStore(ctx.output_uri)
    start = time.perf_counter()
    try:
        prepared, poses = prepare_object(source, spec)
    except MeshError as exc:
        return ObjectOutcome(source.object_id, None, (), quarantine_reason=exc.reason)
    except Exception as exc:  # noqa: BLE001 - any other failure on this input also quarantines it, named
        return ObjectOutcome(source.object_id, None, (), quarantine_reason=f"{type(exc).__name__}: {exc}")
    rng = object_rng(spec.seed, prepared.content_hash)
    analysis = analyse_object(prepared.mesh, spec, rng, poses=poses, gripper_mesh=gripper_collision_mesh(spec))
    data = encode_record(prepared.mesh, analysis)
    data_path, manifest = record_paths(source.object_id)
    store.write_bytes_atomic(data_path, data)
    config_hash = ctx.job_hash()
    shards = tuple((shard_id(config_hash, source.object_id, prepared.content_hash, k), k) for k in range(len(poses)))
    counts = summary(analysis, spec.quality.label_threshold)
    write_record(
        store,
        manifest,
        ObjectManifest(
            format_version=1,
            object_id=source.object_id,
            family=source.family,
            source_path=source.source_path,
            content_hash=prepared.content_hash,
            repairs=tuple(prepared.repairs),
            repair_hausdorff_m=prepared.repair_hausdorff_m,
            config_hash=config_hash,
            sha256=record_checksum(data),
            shards=tuple(ShardRef(shard_id=s, pose_index=k) for s, k in shards),
            summary=counts,
            timings_s={**analysis.timings_s, "total": time.perf_counter() - start},
            code_version=ctx.code,
            node=_node(),
            numerics=_numerics(),
        ),
    )
    return ObjectOutcome(source.object_id, prepared.content_hash, shards, summary=counts)


def outcome_from_record(meta: ObjectManifest) -> ObjectOutcome:
    """The outcome of an object task that already ran, read back from its manifest."""
    shards = tuple((s.shard_id, s.pose_index) for s in meta.shards)
    return ObjectOutcome(meta.object_id, meta.content_hash, shards, summary=meta.summary)


# One renderer per worker process, reused across shards: contexts are expensive and leak in some drivers.
# Ray recycles the process after ``scheduler.worker_max_calls`` tasks.
_RENDERERS: dict[tuple, DepthRenderer] = {}


def _renderer(spec: JobSpec) -> DepthRenderer:
    c = spec.camera
    key = (spec.render.backend, c.width_px, c.height_px, c.z_near_m, c.z_far_m)
    if key not in _RENDERERS:
        _RENDERERS[key] = make_renderer(*key)
    return _RENDERERS[key]


def valid_shard(store: OutputStore, shard: str, fmt: str) -> ShardManifest | None:
    """A shard's manifest when the shard exists and every array matches its recorded checksum, else None."""
    path = manifest_path(shard)
    if not store.exists(path):
        return None
    try:
        meta = read_record(ShardManifest, store, path)
        meta.checked_datapoints()
        expected = {k: ArrayInfo.from_json(v.model_dump()) for k, v in meta.arrays.items()}
    except (OSError, ValueError):  # a damaged manifest (DamagedRecord is a ValueError) means: redo the shard
        return None
    return None if verify_shard(store, shard, fmt, expected, meta.stored) else meta


def shard_task(ctx: TaskContext, object_id: str, shard: str, pose_index: int, object_label: int) -> ShardOutcome:
    """Render one stable pose of one object, cut its datapoints and commit them as one shard + manifest."""
    spec = ctx.spec()
    store = OutputStore(ctx.output_uri)
    start = time.perf_counter()
    data_path, manifest_file = record_paths(object_id)
    record_meta = read_record(ObjectManifest, store, manifest_file)
    data = store.read_bytes(data_path)
    if record_checksum(data) != record_meta.sha256:
        raise ValueError(f"object record {data_path} does not match its manifest; `factory resume` redoes it")
    mesh, analysis = decode_record(data)
    seed = shard_seed(spec.seed, shard)
    renderer = _renderer(spec)
    renderer.set_object(mesh, analysis.poses.transforms[pose_index])
    points = pose_datapoints(
        analysis, pose_index, object_label, spec, renderer, np.random.Generator(np.random.PCG64(seed))
    )
    arrays = points.arrays
    attrs = {"shard_id": shard, "object_id": object_id, "pose_index": pose_index, "job": spec.name}
    render_s = time.perf_counter() - start
    written = write_shard(store, shard, arrays, spec.storage, attrs)
    threshold = spec.quality.label_threshold
    positives = int((arrays["robust_ferrari_canny"] > threshold).sum())
    n = len(points)
    write_record(
        store,
        manifest_path(shard),
        ShardManifest(
            format_version=1 if written.stored is None else 2,
            shard_id=shard,
            path=shard_path(shard, spec.storage.format),
            format=spec.storage.format,
            job=spec.name,
            config_hash=ctx.job_hash(),
            config=ctx.spec_json,
            code_version=ctx.code,
            packages=package_versions(),
            renderer=RendererRecord(backend=renderer.backend, vendor=renderer.vendor),
            seed=seed,
            object_id=object_id,
            object_label=object_label,
            family=record_meta.family,
            content_hash=record_meta.content_hash,
            stable_pose=StablePoseRecord(
                index=pose_index,
                probability=float(analysis.poses.probabilities[pose_index]),
                transform=analysis.poses.transforms[pose_index].tolist(),
            ),
            datapoints=n,
            arrays={k: ArrayRecord(**v.to_json()) for k, v in written.arrays.items()},
            labels=ShardLabels(
                positive=positives, collision_free=int(arrays["collision_free"].sum()), threshold=threshold
            ),
            timings_s={"render_and_cut": render_s, "total": time.perf_counter() - start},
            attempt=ctx.attempt,
            node=_node(),
            ray_job_id=ctx.ray_job_id,
            numerics=_numerics(),
            **({"stored": written.stored} if written.stored is not None else {}),
        ),
    )
    return ShardOutcome(shard, n, positives, time.perf_counter() - start)
