"""`factory merge`: every committed shard of a job into one versioned dataset folder (see factory.datasets.dataset).

Shards are taken in Dex-Net's generation order (object, stable pose) and their label fields renumbered as
Dex-Net's running counters: ``pose_labels`` counts (object, stable pose) pairs and ``image_labels`` rendered
images over the whole dataset. Each shard's arrays are checked against its manifest's checksums as they are
read. The folder is built under a temporary name and renamed into place when complete, ``dataset.json``
last; the version id is a hash of the shards' contents (their ids and array checksums) and the config hash,
so the same data always gets the same version.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from factory.core.errors import AlreadyExists, NotFound, Refused
from factory.core.formats import (
    DatasetRecord,
    FieldInfo,
    JobRecord,
    MergeSource,
    ObjectManifest,
    PlanRecord,
    RepairRecord,
    ShardManifest,
    ShardRow,
    StorageInfo,
    parse,
    read_record,
)
from factory.core.hashing import array_digest
from factory.core.layout import (
    DATASET_SHARDS,
    HDF5_DATA,
    JOB_FILE,
    PLAN_FILE,
    ZARR_DATA,
    manifest_path,
    record_paths,
    shard_path,
)
from factory.core.locking import lock_state
from factory.core.progress import progress as progress_on_stderr
from factory.core.provenance import code_version, package_versions
from factory.core.seeding import rng_for
from factory.core.spec import JobSpec
from factory.core.storage import DamagedFile, OutputStore
from factory.datasets.dataset import FORMAT_VERSION, DatasetLocation, as_target, version_id
from factory.datasets.dataset_builder import (
    MERGED_CODEC as MERGED_CODEC,  # re-exported: what merged arrays are written with
)
from factory.datasets.dataset_builder import DatasetBuilder, check_new_target, target_building
from factory.datasets.peer import PeerReport
from factory.datasets.shard_layout import (
    RELABELLED,
    StoredShard,
    place_shard,
    read_stored_shard,
    shard_folder,
    write_group,
)
from factory.generation.job_output import JobMismatch, absolute_uri, read_job, read_plan, verify_plan
from factory.generation.job_plan import duplicate_ids
from factory.generation.ledger import read_ledger_record
from factory.generation.shards import read_shard, stored_problems
from workers.images.datapoints import field_specs

LAYOUTS = ("auto", "shards", "concatenated")


class MergeError(Refused, ValueError):
    """The job cannot be merged as asked; the message lists what is missing or wrong."""


class JobNotFound(NotFound, MergeError):
    """No job output where the merge was pointed (exit 4, as `status` and `resume` answer it)."""


class NothingCommitted(MergeError):
    """A job output with no committed shard yet: nothing to merge."""


class DatasetExists(AlreadyExists, MergeError):
    """The dataset folder a merge would create already exists."""


@dataclass(frozen=True)
class MergeResult:
    dataset: Path | str  # the folder, or the URL
    version_id: str
    datapoints: int
    shards: int
    missing: tuple[str, ...]
    layout: str  # "shards" or "concatenated" (HDF5: concatenated, or virtual)
    seconds: float  # wall time of the merge, report included
    duplicates: tuple[tuple[str, ...], ...] = ()  # object ids that share one mesh (content hash), each group sorted


@dataclass(frozen=True)
class _Committed:
    manifests: list[ShardManifest]  # of the committed shards, in generation order
    raw: dict[str, bytes]  # shard id → its manifest file's bytes, which the dataset keeps as they are
    missing: list[str]  # planned shards or objects not committed, in words
    quarantined: list[str]
    repaired: dict[str, RepairRecord]  # object id → its mesh repairs, for the objects that reach the dataset


def _committed(store: OutputStore, config_hash: str) -> _Committed:
    """What a merge takes from the job output: each planned object's committed shards, checked against it."""
    plan = read_plan(store)
    repeated = duplicate_ids(o.object_id for o in plan.objects)
    if repeated:
        raise MergeError(f"{store.url(PLAN_FILE)} names objects twice: {', '.join(repeated[:10])}")
    ledger = read_ledger_record(store)
    states = {oid: e.state for oid, e in ledger.objects.items()} if ledger is not None else {}
    manifests: list[ShardManifest] = []
    raw: dict[str, bytes] = {}
    missing: list[str] = []
    quarantined: list[str] = []
    repaired: dict[str, RepairRecord] = {}
    for obj in plan.objects:
        oid = obj.object_id
        state = states.get(oid)
        if state == "quarantined":
            quarantined.append(oid)
            continue
        _, record_manifest = record_paths(oid)
        if not store.exists(record_manifest):
            missing.append(f"object {oid} (never analysed: state {state or 'unknown'})")
            continue
        record = read_record(ObjectManifest, store, record_manifest)
        merged_before = len(manifests)
        for shard in record.shards:
            path = manifest_path(shard.shard_id)
            if not store.exists(path):
                missing.append(f"shard {shard.shard_id} (object {oid}, pose {shard.pose_index})")
                continue
            raw[shard.shard_id] = store.read_bytes(path)
            meta = parse(ShardManifest, raw[shard.shard_id], store.url(path))
            try:
                meta.checked_datapoints()  # every count merge uses is the verified arrays' length
            except ValueError as exc:
                raise MergeError(f"damaged manifest: {store.url(path)}: {exc}") from None
            if meta.config_hash != config_hash:
                raise MergeError(f"{store.uri}/{path}: made under config {meta.config_hash[:16]}…, not this job's")
            if meta.object_id != oid:
                raise MergeError(f"{store.url(path)} is object {meta.object_id!r}'s, but {oid}'s record lists it")
            manifests.append(meta)
        # Only objects that reach the dataset: a partial merge leaves some out.
        if record.repairs and len(manifests) > merged_before:
            repaired[oid] = RepairRecord(
                family=record.family, repairs=record.repairs, repair_hausdorff_m=record.repair_hausdorff_m
            )
    repeated = duplicate_ids(m.shard_id for m in manifests)
    if repeated:
        raise MergeError(f"{store.uri}: object records list shards twice: {', '.join(repeated[:10])}")
    manifests.sort(key=lambda m: (m.object_label, m.stable_pose.index))
    return _Committed(manifests, {m.shard_id: raw[m.shard_id] for m in manifests}, missing, quarantined, repaired)


# Rows handed to the array per write: whole chunks, many at a time, so zarr encodes them concurrently and
# its per-call overhead is paid rarely.
_CHUNKS_PER_WRITE = 16


class _Blocks:
    """Streams rows into writes of whole ``chunk``-row blocks; each block is digested once, in order."""

    def __init__(self, sink, chunk: int, digest) -> None:
        self.sink, self.chunk, self.digest = sink, chunk, digest
        self.parts: dict[str, list[np.ndarray]] = {}
        self.buffered = 0
        self.written = 0
        self.checksums: dict[str, list[str]] = {}

    def add(self, arrays: dict[str, np.ndarray]) -> None:
        for k, v in arrays.items():
            self.parts.setdefault(k, []).append(v)
        self.buffered += len(next(iter(arrays.values())))
        step = self.chunk * _CHUNKS_PER_WRITE
        while self.buffered >= step:
            self._flush(step)

    def finish(self) -> None:
        if self.buffered:
            self._flush(self.buffered)

    def _flush(self, rows: int) -> None:
        for k, parts in self.parts.items():
            joined = np.concatenate(parts) if len(parts) > 1 else parts[0]
            block, rest = joined[:rows], joined[rows:]
            sums = self.checksums.setdefault(k, [])
            sums += [self.digest(block[i : i + self.chunk]) for i in range(0, rows, self.chunk)]
            self.sink(k, self.written, block)
            self.parts[k] = [rest]
        self.written += rows
        self.buffered -= rows


def _check_arrays(
    store: OutputStore, manifest: ShardManifest, arrays: dict[str, np.ndarray], names: Iterable[str]
) -> None:
    """DamagedFile unless a shard's decoded ``arrays`` ``names`` are those its manifest records (digests)."""
    for name in names:
        info = manifest.arrays.get(name)
        if name not in arrays or info is None or array_digest(arrays[name]) != info.sha256:
            raise DamagedFile(
                store.url(shard_path(manifest.shard_id, manifest.format)),
                f"array {name!r} does not match its manifest; `factory resume` regenerates it",
            )


def _read_verified(store: OutputStore, manifest: ShardManifest) -> dict[str, np.ndarray]:
    """A shard's arrays, each checked against its manifest's digest."""
    arrays = read_shard(store, manifest.shard_id, manifest.format)  # DamagedFile when it cannot be decoded
    _check_arrays(store, manifest, arrays, manifest.arrays)
    return arrays


def _stored_verified(
    store: OutputStore, manifest: ShardManifest, decode: tuple[str, ...], scratch: dict[str, np.ndarray] | None = None
) -> StoredShard:
    """A local Zarr shard's files, read once, verified, with the arrays ``decode`` decoded (into ``scratch``'s
    buffers where given: see :func:`factory.datasets.shard_layout.read_stored_shard`) and checked against the
    manifest's digests. A format-2 manifest's shard is verified by the sha256 of its files (every stored byte,
    without decoding the rest); a format-1 manifest's by decoding every array."""
    rel = shard_path(manifest.shard_id, "zarr")
    try:
        stored = read_stored_shard(store.local_path(rel), manifest.arrays, scratch, decode if manifest.stored else None)
    except Exception as exc:  # noqa: BLE001 - decoders raise anything on damaged bytes; this is where they end
        raise DamagedFile(
            store.url(rel), f"unreadable ({type(exc).__name__}: {exc}); `factory resume` regenerates it"
        ) from None
    if manifest.stored is not None:
        problems = stored_problems(store.url(rel), stored.files, manifest.stored)
        if problems:
            raise DamagedFile(store.url(rel), f"{'; '.join(problems)}; `factory resume` regenerates it")
    _check_arrays(store, manifest, stored.arrays, decode if manifest.stored else manifest.arrays)
    return stored


class _Numbering:
    """Dex-Net's running counters over the shards in generation order, and the dataset's row of each shard."""

    def __init__(self, keeps_files: bool) -> None:
        self.keeps_files = keeps_files  # the shard layout: a row records its shard's stored files (ShardRow.stored)
        self.rows: list[ShardRow] = []
        self.obj: list[np.ndarray] = []
        self.pose: list[np.ndarray] = []
        self.start = self.pose_counter = self.image_counter = 0

    def add(self, m: ShardManifest, obj_labels: np.ndarray, image_labels: np.ndarray) -> dict[str, np.ndarray]:
        """Number shard ``m`` (its obj_labels and image_labels (n,)); returns its renumbered pose_labels and
        image_labels (n,) uint32."""
        n = m.datapoints
        pose = np.full(n, self.pose_counter, dtype=np.uint32)
        image = (image_labels.astype(np.int64) + self.image_counter).astype(np.uint32)
        self.rows.append(
            ShardRow(
                shard_id=m.shard_id,
                object_id=m.object_id,
                object_label=m.object_label,
                family=m.family,
                pose_index=m.stable_pose.index,
                pose_label=self.pose_counter,
                start=self.start,
                count=n,
                arrays={k: v.sha256 for k, v in m.arrays.items()},
                **({"stored": m.stored.digest()} if self.keeps_files and m.stored is not None else {}),
            )
        )
        self.obj.append(obj_labels)
        self.pose.append(pose)
        self.start += n
        self.pose_counter += 1
        self.image_counter += spec_images(m)
        return {"pose_labels": pose, "image_labels": image}

    def labels(self) -> tuple[np.ndarray, np.ndarray]:
        """(obj_labels, pose_labels) of every datapoint, (N,) each."""
        empty = np.zeros(0, np.uint32)
        return (np.concatenate(self.obj) if self.obj else empty, np.concatenate(self.pose) if self.pose else empty)


def _in_order(pool: ThreadPoolExecutor, fn: Callable, items: Iterable, window: int) -> Iterator:
    """``fn`` over ``items`` on ``pool``, results in order, at most ``window`` in flight."""
    pending: list[Future] = []
    for item in items:
        pending.append(pool.submit(fn, item))
        if len(pending) >= window:
            yield pending.pop(0).result()
    for future in pending:
        yield future.result()


def _merge_layout(layout: str, fmt: str, shard_fmt: str, store: OutputStore, job_format: int) -> str:
    """The layout a merge writes: ``layout`` as asked ('auto': the shard layout wherever it can be made)."""
    if layout not in LAYOUTS:
        raise MergeError(f"unknown layout {layout!r}; expected one of {', '.join(LAYOUTS)}")
    reasons = [
        why
        for why, bad in (
            (f"the dataset format is {fmt}, not zarr", fmt != "zarr"),
            (f"the job's shards are {shard_fmt}, not zarr", shard_fmt != "zarr"),
            (f"the job's shards are not on a local file system ({store.uri})", not store.is_local),
            ("the job is format 1 (its datasets are format 1, which has no shard layout)", job_format < 2),
        )
        if bad
    ]
    if layout == "shards" and reasons:
        raise MergeError(f"{store.uri}: cannot merge in the shard layout: {'; '.join(reasons)}")
    if layout == "auto":
        return "concatenated" if reasons else "shards"
    return layout


def same_mesh_groups(
    manifests: Sequence[ShardManifest], obj: np.ndarray, pose: np.ndarray
) -> tuple[np.ndarray, np.ndarray, tuple[tuple[str, ...], ...]]:
    """Split groups that keep objects with the same mesh together.

    ``obj``, ``pose`` (N,) are the datapoints' object and (object, stable pose) labels. Returns the object label of
    each datapoint with every object replaced by the first (lowest-labelled) object of its content hash, the pose
    label likewise replaced by that object's pose of the same rank (the same mesh has the same stable poses),
    and the groups of object ids that share a mesh. Without duplicates the labels come back unchanged.
    """
    hash_of = {m.object_label: m.content_hash for m in manifests}
    id_of = {m.object_label: m.object_id for m in manifests}
    first: dict[str, int] = {}
    for label in sorted(hash_of):
        first.setdefault(hash_of[label], label)
    canonical = {label: first[h] for label, h in hash_of.items()}
    if all(k == v for k, v in canonical.items()):
        return obj, pose, ()
    table = np.arange(max(hash_of) + 1, dtype=obj.dtype)
    for label, to in canonical.items():
        table[label] = to
    # Each pose label's object and its rank among that object's poses, then the canonical object's pose of that rank.
    poses, where = np.unique(pose, return_index=True)
    owner = obj[where]
    order = np.lexsort((poses, owner))
    rank = np.empty(len(poses), dtype=np.int64)
    starts = np.r_[0, np.flatnonzero(np.diff(owner[order])) + 1]
    rank[order] = np.arange(len(poses)) - np.repeat(starts, np.diff(np.r_[starts, len(poses)]))
    by_key = {(int(o), int(r)): int(p) for p, o, r in zip(poses, owner, rank, strict=True)}
    pose_table = np.arange(int(poses.max()) + 1 if len(poses) else 0, dtype=pose.dtype)
    for p, o, r in zip(poses, owner, rank, strict=True):
        pose_table[p] = by_key.get((int(table[o]), int(r)), int(p))
    groups: dict[str, list[str]] = {}
    for label, h in hash_of.items():
        groups.setdefault(h, []).append(id_of[label])
    duplicates = tuple(sorted(tuple(sorted(ids)) for ids in groups.values() if len(ids) > 1))
    return table[obj], pose_table[pose], duplicates


def held_out_objects(plan: PlanRecord, seed: int, train_pct: float = 0.8) -> frozenset[str]:
    """The ids of the objects a job's plan holds out for validation, known before any is generated: those after the
    first ``int(train_pct × n)`` of a permutation of the n planned objects drawn as the object-wise split draws
    its own (``seed``, "split", "object_wise"). Where every planned object reaches the dataset and no two share a
    mesh, these are the validation objects of a plain merge's object-wise split too."""
    ids = [o.object_id for o in sorted(plan.objects, key=lambda o: o.index)]
    order = rng_for(seed, "split", "object_wise").permutation(len(ids))
    return frozenset(ids[i] for i in order[int(train_pct * len(ids)) :])


def _preflight(
    output_uri: str, dataset_dir: DatasetLocation, fmt: str, allow_partial: bool, layout: str
) -> tuple[OutputStore, JobRecord, JobSpec, Path | str, str, bool]:
    """Everything :func:`merge_job` refuses before it takes the target's lock, each with its reason: (the job's
    store, its record and spec, the target, the layout resolved, whether the plan was verified against the spec)."""
    store = OutputStore(absolute_uri(output_uri))
    if not store.exists(JOB_FILE):
        raise JobNotFound(f"{store.uri}: no {JOB_FILE}: not a job output")
    try:
        job, spec = read_job(store)  # the stored spec must still hash to the config its shards were made under
    except JobMismatch as exc:
        raise MergeError(str(exc)) from None
    if fmt not in ("zarr", "hdf5"):
        raise MergeError(f"unknown dataset format {fmt!r}; expected zarr or hdf5")
    target = as_target(dataset_dir)
    remote = isinstance(target, str)
    if fmt == "hdf5" and remote:
        raise MergeError(
            f"{dataset_dir}: an HDF5 dataset (virtual datasets over local shard files) must be a local folder; "
            "merge --format zarr to a URL"
        )
    if isinstance(target, Path) and target.exists():
        raise DatasetExists(f"{target} already exists; datasets are never overwritten (choose a new folder)")
    if remote:  # an unknown protocol, no bucket, no credentials or a used prefix: refused before the lock is written
        check_new_target(target, exists=DatasetExists)
    if fmt == "hdf5" and spec.storage.format == "hdf5" and not store.is_local:
        raise MergeError(f"{store.uri}: HDF5 virtual datasets need the job's shards on a local filesystem")
    if not store.exists(PLAN_FILE):
        raise MergeError(f"{store.uri}: no {PLAN_FILE}; the job never started")
    layout = _merge_layout(layout, fmt, spec.storage.format, store, job.format_version)
    try:
        _, plan_verified = verify_plan(store, spec, job.format_version)
    except JobMismatch as exc:
        raise MergeError(str(exc)) from None
    running = lock_state(store)
    if running is not None and running["alive"] and not allow_partial:
        raise MergeError(
            f"{store.uri}: its job is still running ({running['command']!r} on {running['host']}, pid "
            f"{running['pid']}); merge when it has finished, or snapshot what is committed with --allow-partial"
        )
    return store, job, spec, target, layout, plan_verified


def merge_job(
    output_uri: str,
    dataset_dir: DatasetLocation,
    fmt: str = "zarr",
    allow_partial: bool = False,
    train_pct: float = 0.8,
    progress: bool = True,
    layout: str = "auto",
    links: bool = True,
    peer: PeerReport | None = None,
    held_out: Collection[str] | None = None,
    report: bool = True,
) -> MergeResult:
    """Merge a job's committed shards into ``dataset_dir`` (a folder or an fsspec URL, which must not exist yet,
    or be an empty prefix). ``layout``: 'shards' keeps each shard's Zarr arrays (:mod:`factory.datasets.shard_layout`;
    local Zarr shards into a Zarr dataset), 'concatenated' writes one array per field, 'auto' the shard layout
    wherever it can be made; with ``links`` the shard layout hard-links the shards' files where it can (see
    :mod:`factory.datasets.shard_layout`), else writes copies. A format-1 job's dataset is format 1, any other the
    current format (:mod:`factory.datasets.dataset`); the version id is the same in every layout and format. ``peer``
    puts a peer report's figures beside the dataset's in stats.json and the card. ``held_out``: object ids whose
    datapoints (and those of objects with the same mesh) are the object-wise split's validation part, instead of
    a seeded draw among the objects present (:func:`held_out_objects`: what `factory train --follow` trains on).
    ``report``: write the statistics, plots and card (False: a snapshot nobody reads as a report)."""
    started = time.perf_counter()
    store, job, spec, target, layout, plan_verified = _preflight(output_uri, dataset_dir, fmt, allow_partial, layout)
    dataset_format = 1 if job.format_version == 1 else FORMAT_VERSION
    # One merge per dataset folder: a second one into the same folder is refused while the first runs.
    with target_building(target, "factory merge"):
        if isinstance(target, Path) and target.exists():
            raise DatasetExists(f"{target} already exists; datasets are never overwritten (choose a new folder)")
        committed = _committed(store, job.config_hash)
        missing = committed.missing
        if missing and not allow_partial:
            listed = "\n  ".join(missing[:20]) + (f"\n  … and {len(missing) - 20} more" if len(missing) > 20 else "")
            raise MergeError(
                f"{store.uri}: {len(missing)} planned part(s) are not committed; run `factory resume {output_uri}` "
                f"or merge with --allow-partial:\n  {listed}"
            )
        manifests = committed.manifests
        if not manifests:
            raise NothingCommitted(f"{store.uri}: no committed shard to merge")

        fields = field_specs(spec.patch.final_px)
        total = sum(m.datapoints for m in manifests)
        chunk = spec.storage.datapoints_per_chunk
        with DatasetBuilder(target, dataset_format) as builder:  # refuses a remote prefix used meanwhile
            if layout == "shards":
                shard_rows, obj, pose, checksums = _place_data(
                    store, manifests, fields, total, chunk, builder, progress, links
                )
            else:
                shard_rows, obj, pose, checksums = _write_data(
                    store, manifests, fields, total, chunk, fmt, builder, spec.storage.format, progress
                )
            builder.write_manifests(manifests, committed.raw)
            # Objects with one mesh (a copied or linked file) are one object to the object- and pose-wise splits,
            # so no held-out figure is measured on an object the network trained on.
            obj_groups, pose_groups, duplicates = same_mesh_groups(manifests, obj, pose)
            held = None
            if held_out is not None:
                labels = [m.object_label for m in manifests if m.object_id in held_out]
                held = np.unique(obj_groups[np.isin(obj, labels)])  # with their twins' datapoints (same mesh)
            splits = builder.seeded_splits(spec.seed, train_pct, total, obj_groups, pose_groups, held_out=held)
            record = DatasetRecord(
                format_version=dataset_format,
                version_id=version_id(job.config_hash, shard_rows, splits),
                name=spec.name,
                source=MergeSource(
                    job=spec.name, output_uri=store.uri, config_hash=job.config_hash, plan_verified=plan_verified
                ),
                parent_version=None,
                config=job.spec,
                num_datapoints=total,
                fields={k: FieldInfo(dtype=dt, shape=tuple(shape)) for k, (dt, shape) in fields.items()},
                storage=StorageInfo(
                    format=fmt,
                    path=ZARR_DATA if fmt == "zarr" else HDF5_DATA,
                    chunk=chunk,
                    virtual=fmt == "hdf5" and spec.storage.format == "hdf5",
                    **({"layout": "shards"} if layout == "shards" else {}),
                ),
                shards=tuple(shard_rows),
                splits=splits,
                missing=tuple(missing),
                quarantined=tuple(committed.quarantined),
                repaired=dict(sorted(committed.repaired.items())),
                merged_with={"code_version": code_version(), "packages": package_versions()},
            )
            builder.finish(record, checksums, report=report, peer=peer)
        return MergeResult(
            target,
            record.version_id,
            total,
            len(manifests),
            tuple(missing),
            layout,
            time.perf_counter() - started,
            duplicates,
        )


def _progress(progress: bool) -> Progress:
    columns = (TextColumn("merge"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    return progress_on_stderr(*columns, enabled=progress)


def _write_data(
    store: OutputStore,
    manifests: list[ShardManifest],
    fields: dict[str, tuple[str, tuple[int, ...]]],
    total: int,
    chunk: int,
    fmt: str,
    builder: DatasetBuilder,
    shard_fmt: str,
    progress: bool,
) -> tuple[list[ShardRow], np.ndarray, np.ndarray, dict[str, list[str]]]:
    """Write the merged arrays, one per field; returns (shard rows, obj_labels (N,), pose_labels (N,), block
    checksums)."""
    virtual = fmt == "hdf5" and shard_fmt == "hdf5"
    work = Path(builder.work)  # only used for HDF5, which is local-only
    h5file = h5py.File(work / HDF5_DATA, "w") if fmt == "hdf5" else None
    handles: dict[str, Any]
    if h5file is None:
        handles = builder.zarr_arrays(fields, total, chunk)
    else:
        real = RELABELLED if virtual else tuple(fields)
        handles = {
            k: h5file.create_dataset(
                k,
                shape=(total, *fields[k][1]),
                dtype=fields[k][0],
                chunks=(min(chunk, total), *fields[k][1]) if total else None,
                compression="lzf" if total else None,
            )
            for k in real
        }

    def sink(name: str, start: int, block: np.ndarray) -> None:
        if name in handles:
            handles[name][start : start + len(block)] = block

    blocks = _Blocks(sink, chunk, builder.digest)
    layouts = (
        {
            k: h5py.VirtualLayout(shape=(total, *shape), dtype=dt)
            for k, (dt, shape) in fields.items()
            if k not in RELABELLED
        }
        if virtual
        else {}
    )
    numbering = _Numbering(keeps_files=False)
    with _progress(progress) as bar:
        task = bar.add_task("", total=len(manifests))
        for m in manifests:
            # Reading is bound by zarr-python's per-array overhead (~2 ms an array, 13 arrays a shard):
            # neither threads nor asyncio.gather over shards sped it up measurably (1.47 s → 1.2–1.4 s).
            arrays = _read_verified(store, m)
            start, n = numbering.start, m.datapoints
            arrays.update(numbering.add(m, arrays["obj_labels"], arrays["image_labels"]))
            blocks.add({k: arrays[k] for k in fields})
            if n:
                for k, layout in layouts.items():
                    # Relative to the dataset folder (HDF5 resolves it from the file's own directory), so the
                    # job output and the dataset can move together; the temporary folder is a sibling of the
                    # final one, so the path is the same from both.
                    source = os.path.relpath(store.local_path(shard_path(m.shard_id, "hdf5")), work)
                    layout[start : start + n] = h5py.VirtualSource(source, k, shape=(n, *fields[k][1]))
            bar.advance(task)
        blocks.finish()
    if h5file is not None:
        for k, layout in layouts.items():
            h5file.create_virtual_dataset(k, layout, fillvalue=0)
        h5file.close()
    return (numbering.rows, *numbering.labels(), blocks.checksums)


def _place_data(
    store: OutputStore,
    manifests: list[ShardManifest],
    fields: dict[str, tuple[str, tuple[int, ...]]],
    total: int,
    chunk: int,
    builder: DatasetBuilder,
    progress: bool,
    links: bool,
) -> tuple[list[ShardRow], np.ndarray, np.ndarray, dict[str, list[str]]]:
    """The shard layout (:mod:`factory.datasets.shard_layout`): each verified shard placed under ``data.zarr/shards/``,
    the renumbered counters written over all datapoints; returns what :func:`_write_data` returns (blocks of
    the counters only). Shards are read, verified and placed on a few threads (decompression, hashing and file
    I/O release the GIL), numbered in order."""
    for m in manifests:
        for name, (dtype, shape) in fields.items():
            info = m.arrays.get(name)
            if info is None or np.dtype(info.dtype) != np.dtype(dtype) or tuple(info.shape[1:]) != tuple(shape):
                raise MergeError(
                    f"{store.url(manifest_path(m.shard_id))}: array {name!r} is "
                    f"{'missing' if info is None else f'{info.dtype} {info.shape}'}, the dataset's field is "
                    f"{np.dtype(dtype).str} (n, {', '.join(map(str, shape))})"
                )
    handles = builder.zarr_arrays({k: fields[k] for k in RELABELLED}, total, chunk)
    write_group(builder.store, f"{ZARR_DATA}/{DATASET_SHARDS}")

    local = threading.local()  # each thread's decode buffers, reused shard after shard

    def place(m: ShardManifest) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(local, "scratch"):
            local.scratch = {}
        stored = _stored_verified(store, m, ("obj_labels", "image_labels"), local.scratch)
        try:
            place_shard(stored, builder.store, f"{ZARR_DATA}/{shard_folder(m.shard_id)}", links)
        except ValueError as exc:  # a shard file replaced between its verification and its link
            raise MergeError(f"{store.url(shard_path(m.shard_id, 'zarr'))}: {exc}; merge again") from None
        return stored.arrays["obj_labels"].copy(), stored.arrays["image_labels"].copy()  # the buffers are reused

    blocks = _Blocks(
        lambda name, start, block: handles[name].__setitem__(slice(start, start + len(block)), block),
        chunk,
        builder.digest,
    )
    numbering = _Numbering(keeps_files=True)
    threads = max(2, os.cpu_count() or 1)
    with ThreadPoolExecutor(threads) as pool, _progress(progress) as bar:
        task = bar.add_task("", total=len(manifests))
        try:
            for m, (obj, image) in zip(manifests, _in_order(pool, place, manifests, 2 * threads), strict=True):
                blocks.add(numbering.add(m, obj, image))
                bar.advance(task)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        blocks.finish()
    return (numbering.rows, *numbering.labels(), blocks.checksums)


def spec_images(manifest: ShardManifest) -> int:
    """Images rendered for a shard (its image labels run 0 … images − 1)."""
    return int(manifest.config["camera"]["images_per_stable_pose"])
