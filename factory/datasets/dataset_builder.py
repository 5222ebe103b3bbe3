"""Building a dataset folder (:mod:`factory.datasets.dataset`), for ``factory merge`` and ``factory import`` alike.

A :class:`DatasetBuilder` writes, in this order: the arrays (:meth:`~DatasetBuilder.zarr_arrays`, with
:data:`MERGED_CODEC`; merge's HDF5 files are its own), the shard manifests and rows, the block checksums, the
splits (:meth:`~DatasetBuilder.seeded_splits` or :meth:`~DatasetBuilder.store_split`), then
:meth:`~DatasetBuilder.finish`: ``checksums.json``, the Zarr metadata consolidated once, the report and
``dataset.json`` last, the commit: a folder without it is not a dataset
(:class:`factory.datasets.dataset.DatasetNotFound`).

Where. A local target is built in a new sibling, ``.<name>.partial-<random>``, renamed into place when complete.
An object store cannot rename a prefix, so a remote target (an fsspec URL) is built at its final prefix, which
must be empty; only the dataset.json-last rule keeps a half-built one from counting. Used as a context manager, the
builder removes what it wrote when anything fails before the commit, so a dataset exists whole or not at all.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import uuid
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np
import zarr
import zarr.codecs

from factory.core.errors import AlreadyExists
from factory.core.formats import (
    ChecksumsRecord,
    DatasetRecord,
    ExportedFrom,
    ExportedObject,
    ExportMetadata,
    ShardManifest,
    SplitInfo,
    dump,
    encode_file,
)
from factory.core.layout import CHECKSUMS_FILE, DATASET_FILE, MANIFEST_DIR, SPLITS_DIR, ZARR_DATA
from factory.core.locking import DriverLock
from factory.core.seeding import rng_for
from factory.core.storage import OutputError, OutputStore, os_reason
from factory.datasets.dataset import (
    SPLIT_NAMES,
    Dataset,
    DatasetLocation,
    as_target,
    block_digest,
    dataset_store,
    save_split,
    split_checksum,
)

if TYPE_CHECKING:
    from factory.datasets.peer import PeerReport

# Merged data is written once and read many times: Blosc with zstd at a low level and bit-shuffle compresses
# 32×32 float depth patches about as well as plain zstd and decompresses several times faster.
MERGED_CODEC = zarr.codecs.BloscCodec(cname="zstd", clevel=1, shuffle="bitshuffle")
SPLIT_UNITS = {"image_wise": "datapoint", "stable_pose_wise": "stable pose", "object_wise": "object"}


class TargetExists(AlreadyExists):
    """The dataset (or export) location already holds something; datasets are never overwritten."""


def partial_folder(target: Path) -> Path:
    """A new, empty sibling of ``target`` to build a dataset folder in, renamed onto ``target`` when complete."""
    work = target.with_name(f".{target.name}.partial-{uuid.uuid4().hex[:8]}")
    work.mkdir(parents=True)
    return work


@contextmanager
def target_building(target: DatasetLocation, command: str) -> Iterator[None]:
    """Hold the lock of a dataset (or export) location while it is built: ``.<name>.lock.json`` beside it, so
    that a second build into the same location is refused while the first runs (:class:`OutputLocked` naming
    it). A local build's partial folders (:func:`partial_folder`) are made only under this lock, so any there when
    it is taken are leftovers of a killed build: they are removed, each named on stderr."""
    parent, name = dataset_store(target).parent()
    with DriverLock(parent, command, name=f".{name}.lock.json"):
        if parent.is_local:
            for leftover in sorted(Path(parent.local_path("")).glob(f".{name}.partial-*")):
                shutil.rmtree(leftover, ignore_errors=True)
                print(f"removed {leftover}: the partial folder of a build that was stopped", file=sys.stderr)
        yield


@contextmanager
def folder_built(
    target: Path | str, command: str, remote: OutputStore | None, exists: type[AlreadyExists], last: str
) -> Iterator[Path]:
    """A new folder at ``target`` built whole or not at all (exports): the body writes it into the yielded local
    folder, under the location's lock (:func:`target_building`). A local target: a partial sibling renamed into
    place when the body returns (refused with ``exists`` if one appeared meanwhile). A remote one (``remote``, from
    :func:`check_new_target`): a local temporary folder copied to it with ``last`` last, and removed from it again
    if the copy fails. On any error the work folder is removed and nothing is left at ``target``."""
    with target_building(target, command):
        if isinstance(target, Path) and target.exists():
            raise exists(f"{target} already exists; exports are never overwritten (choose a new folder)")
        work = partial_folder(target) if isinstance(target, Path) else Path(tempfile.mkdtemp(prefix="export-"))
        try:
            yield work
            if remote is None:
                work.rename(target)
            else:
                try:
                    remote.put_tree(work, "", last=last)
                except BaseException:
                    remote.remove("")  # the prefix was empty: everything under it is this copy's
                    raise
        finally:
            shutil.rmtree(work, ignore_errors=True)


def check_new_target(
    location: DatasetLocation, what: str = "datasets", exists: type[AlreadyExists] = TargetExists
) -> OutputStore:
    """The store of a location a dataset (or an export) is about to be written to, refused before anything is
    written: ``exists`` (:class:`TargetExists`) when it holds anything, :class:`~factory.core.storage.OutputError` for
    an unknown protocol or a remote location that cannot be written (no bucket, no credentials, read-only). A local
    folder's writability is left to the build itself, which fails before anything is visible."""
    store = dataset_store(location)
    if store.is_local:
        occupied = store.exists("")
    else:
        try:
            occupied = bool(store.list_dir(""))
        # Not only OSError: botocore's NoCredentialsError is not one.
        except Exception as exc:
            raise OutputError(store.uri, f"cannot be read: {os_reason(exc)}") from exc
    if occupied:
        raise exists(f"{store.url('')} already exists; {what} are never overwritten (choose a new location)")
    if not store.is_local:
        store.check_writable()
    return store


def _groups(labels: np.ndarray) -> np.ndarray:
    """The distinct values of ``labels`` (N,), sorted, as ``np.unique`` gives them; without a sort when they are
    already in order, as a merge's labels are (generation order)."""
    if len(labels) > 1 and labels.dtype.kind in "iu" and bool((labels[1:] >= labels[:-1]).all()):
        return labels[np.r_[True, labels[1:] != labels[:-1]]]
    return np.unique(labels)


def _members(labels: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """Whether each of ``labels`` (N,) is one of ``chosen``, as ``np.isin``; by a lookup table where the labels are
    small non-negative integers (no sort)."""
    if len(labels) and labels.dtype.kind in "iu" and int(labels.min()) >= 0 and int(labels.max()) < 4 * len(labels):
        table = np.zeros(int(labels.max()) + 1, dtype=bool)
        table[chosen] = True
        return table[labels]
    return np.isin(labels, chosen)


class DatasetBuilder:
    """One dataset under construction (module docstring).

    Parameters
    ----------
    target : DatasetLocation
        The folder or URL to create; a local folder must not exist when :meth:`finish` renames the partial folder
        onto it, a remote prefix must be empty from the start.
    format_version : int
        The dataset format (``dataset.json``'s): it chooses the block and split digest (:attr:`digest`).

    Attributes
    ----------
    target, work : Path | str
        The final location and where it is built: local paths (the partial folder), or both the URL.
    store : OutputStore
        The store of ``work``, which every write goes through.
    """

    def __init__(self, target: DatasetLocation, format_version: int) -> None:
        target_store = check_new_target(target)
        self.format_version = format_version
        self.digest = block_digest(format_version)
        self.target: Path | str = as_target(target)
        self.work: Path | str
        if isinstance(self.target, Path):
            self.work = partial_folder(self.target)
            self.store = OutputStore(str(self.work))
        else:
            self.work = self.target
            self.store = target_store
        self._zarr = False

    def __enter__(self) -> DatasetBuilder:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        # Remotely nothing can fail after the commit (dataset.json, the last write), so this never removes one.
        if kind is not None:
            self.store.remove("")

    def zarr_arrays(self, fields: Mapping[str, tuple[Any, Sequence[int]]], total: int, chunk: int) -> dict[str, Any]:
        """Create ``data.zarr`` with one array per field, shape ``(total, *shape)``, in chunks of ``chunk`` rows,
        compressed with :data:`MERGED_CODEC`; ``fields`` maps a name to (dtype, per-datapoint shape)."""
        self._zarr = True
        group = zarr.open_group(store=self.store.zarr_store(ZARR_DATA, read_only=False), mode="w")
        return {
            name: group.create_array(
                name,
                shape=(total, *shape),
                dtype=dtype,
                # Zarr refuses zero-length chunks: every chunk dimension is at least 1.
                chunks=(chunk, *(max(1, d) for d in shape)),
                compressors=MERGED_CODEC,
                fill_value=0,
            )
            for name, (dtype, shape) in fields.items()
        }

    def write_manifests(self, manifests: Iterable[ShardManifest], raw: Mapping[str, bytes] | None = None) -> None:
        """Copy the shard manifests into ``manifests/`` (locally created even when there are none, as for an
        import; an object store has no empty folders): the bytes in ``raw`` (shard id → the job's file) where
        given, else each encoded. Locally each is a plain write into the partial folder, which nobody sees before
        its rename (an fsync and a rename per file add up to seconds over thousands of shards)."""
        local = self.store.is_local
        if local:
            Path(self.store.local_path(MANIFEST_DIR)).mkdir()
        for m in manifests:
            rel = f"{MANIFEST_DIR}/{m.shard_id}.json"
            data = raw[m.shard_id] if raw is not None and m.shard_id in raw else encode_file(m)
            if local:
                with open(self.store.local_path(rel), "xb") as f:
                    f.write(data)
            else:
                self.store.write_bytes_atomic(rel, data)

    def store_split(self, name: str, train: np.ndarray, val: np.ndarray, **info: Any) -> SplitInfo:
        """Store one split (sorted int64 indices) and return its record: sizes, ``info`` (train_pct, unit and
        perhaps field_name) and its checksum in this format."""
        save_split(self.store, name, train, val)
        return SplitInfo(train=len(train), val=len(val), **info, sha256=split_checksum(train, val, self.format_version))

    def seeded_splits(
        self,
        seed: int,
        train_pct: float,
        total: int,
        obj: np.ndarray | None,
        pose: np.ndarray | None,
        field_names: Mapping[str, str] | None = None,
        held_out: np.ndarray | None = None,
    ) -> dict[str, SplitInfo]:
        """The seeded splits by datapoint, by (object, stable pose) label ``pose`` and by object label ``obj``: the
        first ``int(train_pct × groups)`` groups of a seeded permutation go to train. A split whose labels are
        None is not made; each draws from its own generator, so the others do not change. ``field_names`` (split
        → grouping field) are recorded where given. ``held_out`` (object labels, of ``obj``'s values): the
        object-wise split validates on exactly these objects instead (chosen before the data existed, from the
        job's plan: :func:`factory.datasets.merge.held_out_objects`), recorded as ``held_out: "plan"``."""
        groups = {"image_wise": np.arange(total), "stable_pose_wise": pose, "object_wise": obj}
        out = {}
        for name in SPLIT_NAMES:
            labels = groups[name]
            if labels is None:
                continue
            info: dict[str, Any] = {"train_pct": train_pct, "unit": SPLIT_UNITS[name]}
            if name == "object_wise" and held_out is not None:
                in_train = ~_members(labels, np.asarray(held_out, dtype=labels.dtype))
                info["held_out"] = "plan"
            else:
                unique = _groups(labels)
                order = rng_for(seed, "split", name).permutation(len(unique))
                in_train = _members(labels, unique[order[: int(train_pct * len(unique))]])
            if field_names is not None:
                info["field_name"] = field_names[name]
            out[name] = self.store_split(name, np.flatnonzero(in_train), np.flatnonzero(~in_train), **info)
        return out

    def finish(
        self,
        record: DatasetRecord,
        blocks: Mapping[str, Sequence[str]],
        report: bool = True,
        peer: PeerReport | None = None,
    ) -> Path | str:
        """Write ``checksums.json`` (``blocks``: field → digest of each ``record.storage.chunk``-row block),
        ``dataset.json``, consolidate the Zarr metadata, write the report (stats, plots, card; beside ``peer``'s
        figures when given) when ``report``, and rename the folder into place; remotely ``dataset.json`` comes
        last instead. Returns :attr:`target`."""
        if record.format_version != self.format_version:
            raise ValueError(f"dataset.json says format {record.format_version}, built as {self.format_version}")
        checksums = ChecksumsRecord(
            format_version=self.format_version,
            block_rows=record.storage.chunk,
            blocks={k: tuple(v) for k, v in blocks.items()},
        )
        self.store.write_bytes_atomic(CHECKSUMS_FILE, encode_file(checksums))
        # Locally the rename commits, so dataset.json goes first and the report reads the folder as it will be;
        # remotely dataset.json is the commit and goes last, and the report reads the record it is given.
        remote = not self.store.is_local
        if not remote:
            self.store.write_bytes_atomic(DATASET_FILE, encode_file(record))
        # The shard layout is read shard by shard from known paths: consolidating thousands of shard groups
        # would only make one large JSON file that nothing reads.
        if self._zarr and record.storage.layout == "concatenated":
            with warnings.catch_warnings():
                # zarr warns that consolidated metadata is not in the v3 spec yet; it is written once, here.
                warnings.simplefilter("ignore", UserWarning)
                zarr.consolidate_metadata(self.store.zarr_store(ZARR_DATA, read_only=False))
        if report:
            from factory.datasets.report.writer import write_report  # the report reads the finished folder

            write_report(Dataset(self.store, record=record) if remote else self.work, peer=peer)
        if remote:
            self.store.write_bytes_atomic(DATASET_FILE, encode_file(record))
        if isinstance(self.target, Path) and isinstance(self.work, Path):
            if self.target.exists():
                raise TargetExists(f"{self.target} already exists; datasets are never overwritten (choose another)")
            self.work.rename(self.target)
        return self.target


def seal_dataset(root: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Write ``meta`` as the dataset.json of the hand-made local folder ``root``, whose arrays (``storage.path``)
    and split files are already stored, with the records a reader verifies derived from the stored bytes:
    checksums.json (every block of ``storage.chunk`` rows of each field) and each stored split's sizes and digest
    (``train_pct`` and ``unit`` kept where ``meta`` gives them). For datasets made by other means than merge and
    import (tests, benchmarks, other tools), which write their own. Returns the record as written."""
    import h5py

    from factory.datasets.dataset import write_json

    meta = dict(meta)
    fmt, chunk = meta.get("format_version", 1), meta["storage"]["chunk"]
    digest = block_digest(fmt)
    path, n = root / meta["storage"]["path"], meta["num_datapoints"]

    def digests(a: Any) -> list[str]:  # block by block: memory bounded by one block
        return [digest(np.asarray(a[i : min(i + chunk, n)])) for i in range(0, n, chunk)]

    if meta["storage"]["format"] == "zarr":
        group = zarr.open_group(str(path), mode="r")
        blocks = {name: digests(group[name]) for name in meta["fields"]}
    else:
        with h5py.File(path, "r") as f:
            blocks = {name: digests(f[name]) for name in meta["fields"]}
    splits = dict(meta.get("splits") or {})
    folder = root / SPLITS_DIR
    for name in sorted(p.name for p in folder.iterdir()) if folder.is_dir() else ():
        train, val = (np.load(folder / name / f"{part}_indices.npy", allow_pickle=False) for part in ("train", "val"))
        info = {"train_pct": 80, "unit": SPLIT_UNITS.get(name, "datapoint"), **splits.get(name, {})}
        splits[name] = {**info, "train": len(train), "val": len(val), "sha256": split_checksum(train, val, fmt)}
    meta["splits"] = splits
    DatasetRecord.model_validate(meta)  # refused here, not when a reader opens it
    write_json(root / CHECKSUMS_FILE, {"format_version": fmt, "block_rows": chunk, "blocks": blocks})
    write_json(root / DATASET_FILE, meta)
    return meta


def export_metadata(ds: Dataset, names: dict[str, str]) -> ExportMetadata:
    """An export's metadata.json: the dataset it came from, the code that wrote it, ``names`` (ours → the
    export's, where they differ) and what its rows cannot say (the objects and poses behind the labels)."""
    from factory.core.provenance import code_version

    meta = ds.record
    return ExportMetadata(
        format_version=1,
        # Our field name → its name in the export, where they differ; a gqcnn import maps them back (RELEASED_NAMES).
        renamed={ours: theirs for ours, theirs in names.items() if ours != theirs},
        exported_from=ExportedFrom(
            format="grasp-factory",
            format_version=meta.format_version,
            version_id=meta.version_id,
            name=meta.name,
            source=dump(meta.source) if meta.source is not None else None,
            parent_version=meta.parent_version,
            num_datapoints=ds.num_datapoints,
            path=ds.absolute_uri,
        ),
        exported_with=code_version(),
        # What the tensors cannot say, so that an import can name objects and poses again (see _pseudo_shards).
        objects={
            str(r.object_label): ExportedObject(object_id=r.object_id, family=r.family)
            for r in meta.shards
            if r.object_label is not None
        },
        poses={str(r.pose_label): r.pose_index for r in meta.shards if r.pose_label is not None},
    )
