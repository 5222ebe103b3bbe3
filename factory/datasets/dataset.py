"""Merged datasets: one folder, read by stats, audit, export and training.

A dataset lives in a local folder or under an fsspec URL (``s3://bucket/ds``, ``gs://…``; a
:data:`DatasetLocation`); paths inside it are the same either way. A URL never goes through ``pathlib`` (which
would make ``s3://b`` the local ``s3:/b``). Only Zarr datasets can be remote: HDF5 ones are virtual datasets over
local shard files. Layout of a dataset folder::

    dataset.json      what it is: version id, counts, fields, shards and their row ranges, splits, lineage
    checksums.json    the digest of every block of ``chunk`` rows of every field, to localise damage
    data.zarr/        Zarr v3 group, one array per field over all datapoints (consolidated metadata)
      or data.zarr/   in the shard layout: each shard's arrays as the job wrote them (factory.datasets.shard_layout)
      or data.h5      HDF5 with virtual datasets over the job's shard files (no copy)
    splits/<name>/    train_indices.npy, val_indices.npy (sorted int64 datapoint indices)
    manifests/        the shard manifests the dataset was merged from
    stats.json, plots/*.png, README.md    label statistics and the dataset card

Datapoints are in Dex-Net's generation order: object, stable pose, image, grasp. The JSON files are the models of
:mod:`factory.core.formats`; the folder is built by :mod:`factory.datasets.dataset_builder`.

Format versions (``dataset.json``'s ``format_version``; none means 1). Format 2 digests blocks and splits with
:func:`factory.core.hashing.array_digest`, the digest of shard manifests; format 1 with :func:`legacy_block_sha256`,
which hashes the same dtype, shape and bytes in another framing. Format 3 adds the shard layout
(``storage.layout``), which merge writes from Zarr shards. A merge of a format-1 job is format 1 (it keeps the
config hash, the digests and so the version id it always had); any other merge or import is the current format.
The version id does not depend on the format or layout: the same shards and splits give the same version.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import h5py
import numpy as np
import zarr

from factory.core.errors import BadInput, NotFound
from factory.core.formats import (
    DATASET_FORMAT,
    ChecksumsRecord,
    DamagedRecord,
    DatasetRecord,
    ImportSource,
    MergeSource,
    ShardManifest,
    ShardRow,
    SplitInfo,
    StatsRecord,
    dump,
    parse,
)
from factory.core.hashing import array_digest, canonical_json, sha256_hex
from factory.core.layout import CHECKSUMS_FILE, DATASET_FILE, HDF5_DATA, MANIFEST_DIR, SPLITS_DIR, STATS_FILE, ZARR_DATA
from factory.core.storage import OutputStore, write_file_atomic
from factory.datasets.shard_layout import RELABELLED, ShardedField, shard_folder
from factory.datasets.verified_blocks import VerifiedField
from factory.generation.shards import read_local_array

SPLIT_NAMES = ("image_wise", "stable_pose_wise", "object_wise")
# Chunks a shuffled read mixes into its batches (the reader's default, a training spec's mix_chunks): a batch of 128
# then holds rows of ~120 chunks.
MIX_CHUNKS = 512
DEXNET2_THRESHOLD = 0.002  # δ of Dex-Net 2.0 (GQ metric_thresh): a dataset's when its config does not say
FORMAT_VERSION = DATASET_FORMAT  # what merge and import write (a merge of a format-1 job: 1)
R = TypeVar("R", ChecksumsRecord, StatsRecord, ShardManifest)


class DatasetError(BadInput, ValueError):
    """A folder that is not a readable dataset; the message names it and why."""


class DatasetNotFound(NotFound, DatasetError):
    """No dataset at that path (no folder, or no dataset.json)."""


class DamagedDataset(DamagedRecord, DatasetError):
    """A record of a dataset folder (dataset.json, checksums.json, stats.json, a manifest) that does not parse."""


class DamagedData(DatasetError):
    """Stored arrays that cannot be read or do not match what dataset.json records of them; ``check`` is the audit
    check that finds it ("schema" or "checksums")."""

    def __init__(self, check: str, message: str) -> None:
        super().__init__(message)
        self.check = check


def legacy_block_sha256(a: np.ndarray) -> str:
    """The block digest of format-1 datasets only (checksums.json blocks and split checksums written before format
    2): sha256 of ``[dtype, shape]`` as JSON, then the C-order little-endian bytes. Kept to verify them."""
    a = np.ascontiguousarray(a)
    a = a.astype(a.dtype.newbyteorder("<"), copy=False)
    h = hashlib.sha256(json.dumps([a.dtype.str, list(a.shape)]).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def job_format(dataset_format: int) -> int:
    """The job format (its config hash's) of a merged dataset of ``dataset_format``: a format-1 dataset is a
    format-1 job's; formats 2 and 3 come from format-2 jobs."""
    return 1 if dataset_format == 1 else 2


def block_digest(format_version: int) -> Callable[[np.ndarray], str]:
    """The digest of blocks and split indices in a dataset of ``format_version``."""
    return legacy_block_sha256 if format_version == 1 else array_digest


def split_checksum(train: np.ndarray, val: np.ndarray, format_version: int = FORMAT_VERSION) -> str:
    """The checksum of a split: the digests of its sorted train and val indices (int64), concatenated."""
    digest = block_digest(format_version)
    return digest(np.sort(np.asarray(train, np.int64))) + digest(np.sort(np.asarray(val, np.int64)))


def version_id(config_hash: str, shards: Sequence[ShardRow], splits: Mapping[str, SplitInfo]) -> str:
    """A merged dataset's version: a hash of its content (each shard's id and array checksums, in order), the
    config it was made under and its splits, never of times or places."""
    content = [[s.shard_id, s.arrays] for s in shards]
    split_sums = {name: info.sha256 for name, info in sorted(splits.items())}
    return sha256_hex(canonical_json([config_hash, content, split_sums]))[:16]


DatasetLocation = str | Path | OutputStore
"""Where a dataset is: a local folder (``str`` or ``Path``), an fsspec URL (``s3://bucket/ds``) or a store of one."""


def partitions(train: np.ndarray, val: np.ndarray, n: int) -> bool:
    """Whether index arrays ``train`` and ``val`` hold every datapoint 0 … n − 1 exactly once between them (a count,
    not a sort: there are millions)."""
    both = np.concatenate([train, val]).astype(np.int64, copy=False)
    if len(both) != n or (n and (both.min() < 0 or both.max() >= n)):
        return False
    return bool((np.bincount(both, minlength=n) == 1).all())


def is_url(location: DatasetLocation) -> bool:
    """Whether ``location`` is an fsspec URL rather than a local path (a URL never goes through ``pathlib``)."""
    return not isinstance(location, Path) and "://" in str(location)


def dataset_store(location: DatasetLocation) -> OutputStore:
    """The store of a dataset location; :class:`~factory.core.storage.OutputError` for an unknown protocol."""
    if isinstance(location, OutputStore):
        return location
    return OutputStore(str(location) if is_url(location) else os.fspath(location))


def as_target(location: DatasetLocation) -> Path | str:
    """A location as the commands that create one keep it: a ``Path`` when local, else the URL."""
    if isinstance(location, OutputStore):
        return Path(location.local_path("")) if location.is_local else location.uri
    return str(location) if is_url(location) else Path(location)


def location_text(location: DatasetLocation, rel: str = "") -> str:
    """A location (and a path inside it) as messages name it: the path as given, or the URL."""
    if isinstance(location, OutputStore):
        return location.url(rel)
    if is_url(location):
        return str(location).rstrip("/") + (f"/{rel}" if rel else "")
    return str(Path(location) / rel) if rel else str(Path(location))


def default_cache_dir() -> Path:
    """Where remote datasets' chunks are cached by default: ``$GRASP_FACTORY_CACHE``, else
    ``$XDG_CACHE_HOME/grasp-factory`` (``~/.cache/grasp-factory``)."""
    explicit = os.environ.get("GRASP_FACTORY_CACHE")
    if explicit:
        return Path(explicit)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "grasp-factory"


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (temporary name, then rename), sorted keys."""
    write_file_atomic(path, (json.dumps(obj, sort_keys=True, indent=2, allow_nan=False) + "\n").encode("utf-8"))


def save_split(root: DatasetLocation, name: str, train: np.ndarray, val: np.ndarray) -> None:
    """Store a split as sorted int64 index arrays (``np.save``, no pickles)."""
    store = dataset_store(root)
    for part, idx in (("train", train), ("val", val)):
        buffer = io.BytesIO()
        np.save(buffer, np.sort(np.asarray(idx, dtype=np.int64)), allow_pickle=False)
        store.write_bytes_atomic(f"{SPLITS_DIR}/{name}/{part}_indices.npy", buffer.getvalue())


class Dataset:
    """A read-only view of a merged dataset, in a local folder or at an fsspec URL. Arrays are opened lazily, once
    per process.

    Parameters
    ----------
    root : DatasetLocation
        The dataset's folder or URL.
    cache_dir : str | Path | None
        For a remote dataset: a local folder to cache its chunks in (the reader passes :func:`default_cache_dir`),
        under ``<cache_dir>/<version id>/``. A chunk is fetched once and then read from there, by every process; the
        version id is a content hash, so a cached chunk is never stale. None: every read goes to the store (audit
        must see the stored bytes). Ignored for a local dataset.
    record : DatasetRecord | None
        The dataset.json to use instead of reading it: only for the builder, which writes it last.
    verify : bool
        Check what the dataset says of itself before anything uses it (the default, for every reader): at open,
        that a merged dataset's config hashes to the config its shards were made under and that the version id is
        the hash of its content (:meth:`verify_record`); on use, every split file against its digest
        (:meth:`split`) and every block of the concatenated layout against checksums.json as it is decoded
        (:class:`factory.datasets.verified_blocks.VerifiedField`; the shard layout checks each shard's arrays). A
        mismatch raises :class:`DamagedData` naming both sides. False only for audit, which reports every finding
        instead.
    """

    def __init__(
        self,
        root: DatasetLocation,
        cache_dir: str | Path | None = None,
        record: DatasetRecord | None = None,
        verify: bool = True,
    ) -> None:
        self.store = dataset_store(root)
        self.uri = location_text(root)
        self.is_local = self.store.is_local
        self.cache_dir = None if self.is_local or cache_dir is None else Path(cache_dir)
        if record is None:
            try:
                raw = self.store.read_bytes(DATASET_FILE)
            except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
                raise DatasetNotFound(
                    f"{self.uri}: no {DATASET_FILE} (not a dataset, or its merge did not finish)"
                ) from None
            record = parse(DatasetRecord, raw, self.url(DATASET_FILE), DamagedDataset)
        else:
            verify = False  # the builder's own record, of arrays it has just written and checked
        self.record: DatasetRecord = record
        self.verify = verify
        # The validated document, for code that reads it by key (the reader, training, the CLI).
        self.meta: dict[str, Any] = dump(self.record)
        self.format: str = self.record.storage.format
        if self.format == "hdf5" and not self.is_local:
            raise DatasetError(f"{self.uri}: an HDF5 dataset must be in a local folder (virtual datasets are local)")
        self.num_datapoints: int = self.record.num_datapoints
        self.chunk: int = self.record.storage.chunk
        self.fields: dict[str, dict[str, Any]] = {k: v.model_dump(mode="json") for k, v in self.record.fields.items()}
        self.digest = block_digest(self.record.format_version)
        self._handles: dict[str, Any] | None = None
        self._h5: h5py.File | None = None
        if verify:
            self.verify_record()

    def verify_record(self) -> None:
        """Refuse (:class:`DamagedData`) a dataset.json that contradicts itself where that is cheap to see: a merged
        dataset whose config does not hash to the config its shards were made under (an edited δ would otherwise
        relabel every datapoint under the same version), or whose version id is not the hash of its config, shards
        and splits; an import whose version id is not the hash of its fields, blocks and splits; an HDF5 dataset
        whose virtual datasets read shard files that are not there (HDF5 would read their rows as zeros)."""
        record = self.record
        where = self.url(DATASET_FILE)
        if isinstance(record.source, MergeSource) and record.config is not None:
            from factory.core.spec import parse_recorded_spec
            from factory.core.spec_files import SpecError

            try:
                spec = parse_recorded_spec(record.config, f"{where} config")
                actual = spec.config_hash(job_format(record.format_version))
            except SpecError as exc:
                raise DamagedData(
                    "config hash", f"{where}: its config is not a valid job spec ({exc.problems[0]})"
                ) from None
            if actual != record.source.config_hash:
                raise DamagedData(
                    "config hash",
                    f"{where}: its config hashes to {actual[:16]}…, but its shards were made under config "
                    f"{record.source.config_hash[:16]}…: the config was edited after the merge (factory audit "
                    "lists the rest)",
                )
        if self.format == "hdf5":
            self.check_sources()
        expected = self.expected_version()
        if expected is not None and expected != record.version_id:
            raise DamagedData(
                "version id",
                f"{where}: version id {record.version_id}, but its content hashes to {expected}: dataset.json was "
                "edited after it was written (factory audit lists the rest)",
            )

    def expected_version(self) -> str | None:
        """The version id dataset.json's content gives (:func:`version_id` of a merge; an import's hash of its
        fields, block digests and split digests); None where it cannot be recomputed from the records (no shards
        or no config hash, or an import without checksums.json)."""
        record = self.record
        if isinstance(record.source, ImportSource):
            checksums = self.checksums()
            if checksums is None:
                return None
            half = len(next(iter(record.splits.values())).sha256) // 2 if record.splits else 0
            content = {
                "fields": {k: dump(v) for k, v in record.fields.items()},
                "blocks": dict(checksums.blocks),
                "splits": {n: [i.sha256[:half], i.sha256[half:]] for n, i in sorted(record.splits.items())},
            }
            return sha256_hex(canonical_json(content))[:16]
        if not record.shards or record.config_hash is None:
            return None
        return version_id(record.config_hash, record.shards, record.splits)

    @property
    def root(self) -> Path:
        """The local folder of the dataset; :class:`DatasetError` for a remote one (use :attr:`uri`)."""
        if not self.is_local:
            raise DatasetError(f"{self.uri}: a remote dataset has no local folder")
        return Path(self.uri)

    @property
    def absolute_uri(self) -> str:
        """The dataset's absolute local path (symlinks resolved) or its URL, as records name where data came from."""
        return str(self.root.resolve()) if self.is_local else self.uri

    @property
    def version(self) -> str:
        return self.record.version_id

    @property
    def label_threshold(self) -> float:
        """δ of the dataset's job config (``quality.label_threshold``), checked at open against the config hash
        (:meth:`verify_record`); :data:`DEXNET2_THRESHOLD` when there is no config (an import) or it has no δ."""
        quality = (self.record.config or {}).get("quality") or {}
        return float(quality.get("label_threshold", DEXNET2_THRESHOLD))

    def url(self, rel: str) -> str:
        """Where ``rel`` (a path inside the dataset) is, as messages name it."""
        return location_text(self.uri, rel)

    def _record(self, model: type[R], rel: str) -> R | None:
        try:
            raw = self.store.read_bytes(rel)
        except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
            return None
        return parse(model, raw, self.url(rel), DamagedDataset)

    def checksums(self) -> ChecksumsRecord | None:
        """checksums.json, or None when the folder has none; :class:`DamagedDataset` when damaged."""
        return self._record(ChecksumsRecord, CHECKSUMS_FILE)

    def stats(self) -> StatsRecord | None:
        """stats.json, or None when the folder has none; :class:`DamagedDataset` when damaged."""
        return self._record(StatsRecord, STATS_FILE)

    def manifest(self, shard_id: str) -> ShardManifest | None:
        """The manifest of a shard the dataset was merged from, or None when it has none (an import's pseudo-shards,
        or a deleted file); :class:`DamagedDataset` when damaged."""
        return self._record(ShardManifest, f"{MANIFEST_DIR}/{shard_id}.json")

    def manifests(self) -> Iterator[tuple[ShardRow, ShardManifest | None]]:
        """Every shard row with its manifest (None for pseudo-shards and absent files), in row order."""
        for row in self.record.shards:
            yield row, None if row.pseudo else self.manifest(row.shard_id)

    def _zarr_store(self) -> Any:
        cache = None if self.cache_dir is None else self.cache_dir / self.version
        return self.store.zarr_store(ZARR_DATA, read_only=True, cache_dir=cache)

    @property
    def layout(self) -> str:
        """'concatenated' (one array per field) or 'shards' (:mod:`factory.datasets.shard_layout`)."""
        return self.record.storage.layout

    def _open(self) -> dict[str, Any]:
        if self._handles is None:
            if self.format == "zarr":
                # zarr_format=3: every dataset is v3, and probing for v2 metadata would ask the store each time.
                group = zarr.open_group(store=self._zarr_store(), mode="r", use_consolidated=False, zarr_format=3)
                self._handles = dict(group.arrays())
                if self.layout == "shards":
                    self._handles.update(
                        {
                            name: ShardedField(
                                name, f.dtype, f.shape, self.record.shards, self._shard_array, DamagedData, self.uri
                            )
                            for name, f in self.record.fields.items()
                            if name not in RELABELLED
                        }
                    )
            else:
                self._h5 = h5py.File(self.root / HDF5_DATA, "r")
                self._handles = {k: v for k, v in self._h5.items() if isinstance(v, h5py.Dataset)}
            if self.verify:
                self._handles.update(self._verified(self._handles))
        return self._handles

    def check_sources(self) -> None:
        """Refuse an HDF5 dataset whose virtual datasets point to files that are not there (HDF5 would read their
        rows as zeros), naming them."""
        gone: set[str] = set()
        try:
            with h5py.File(self.root / HDF5_DATA, "r") as h5:
                for d in h5.values():
                    if isinstance(d, h5py.Dataset) and d.is_virtual:
                        for source in d.virtual_sources():
                            path = source.file_name
                            if not os.path.isfile(path if os.path.isabs(path) else self.root / path):
                                gone.add(path)
        except OSError as exc:
            raise DamagedData("schema", f"{self.url(HDF5_DATA)}: not a readable HDF5 file ({exc})") from None
        if gone:
            listed = ", ".join(sorted(gone)[:5]) + (f" and {len(gone) - 5} more" if len(gone) > 5 else "")
            raise DamagedData(
                "checksums",
                f"{self.url(HDF5_DATA)}: {len(gone)} shard file(s) its virtual datasets read are missing (relative "
                f"to {self.uri}): {listed}. The job output moved or lost shards; move it back, or merge again",
            )

    def _verified(self, handles: dict[str, Any]) -> dict[str, VerifiedField]:
        """The one-array fields (every field in the concatenated layout, the relabelled counters in the shard
        layout) wrapped to check each block they decode against checksums.json; refused when it cannot say."""
        names = [n for n in self.fields if n in handles and not isinstance(handles[n], ShardedField)]
        if not names:
            return {}
        where = self.url(CHECKSUMS_FILE)
        recorded = self.checksums()
        if recorded is None:
            raise DamagedData("checksums", f"{where}: missing, so no block of {self.uri} can be checked as it is read")
        if recorded.format_version != self.record.format_version or recorded.block_rows != self.chunk:
            raise DamagedData(
                "checksums",
                f"{where}: format {recorded.format_version} in blocks of {recorded.block_rows} rows, but "
                f"{DATASET_FILE} says format {self.record.format_version} in chunks of {self.chunk}",
            )
        out = {}
        for name in names:
            if name not in recorded.blocks:
                raise DamagedData("checksums", f"{where}: no block digests of field {name!r}")
            out[name] = VerifiedField(
                name, handles[name], recorded.blocks[name], self.chunk, self.digest, DamagedData, self.uri
            )
        return out

    def _shard_array(self, shard_id: str, field: str) -> np.ndarray:
        """A shard's stored array of ``field`` in the shard layout, decoded (unverified: :class:`ShardedField`
        checks it)."""
        rel = f"{shard_folder(shard_id)}/{field}"
        if self.is_local:
            fast = read_local_array(os.path.join(self.store.local_path(ZARR_DATA), *rel.split("/")))
            if fast is not None:
                return fast
        return np.asarray(zarr.open_array(store=self._zarr_store(), path=rel, mode="r", zarr_format=3)[...])

    def array(self, field: str):
        """The stored array of ``field`` (zarr array or h5py dataset), shape (N, ...)."""
        handles = self._open()
        if field not in handles:
            raise DatasetError(f"{self.uri}: no field {field!r} (fields: {', '.join(sorted(handles))})")
        return handles[field]

    def read(self, field: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows [start, stop) of ``field`` as a numpy array."""
        return np.asarray(self.array(field)[start : self.num_datapoints if stop is None else stop])

    def shard_rows(self, field: str, row: ShardRow) -> np.ndarray:
        """The rows of one shard of a field, not cached: in the shard layout its stored array, checked against the
        row's dtype and shape (:class:`DamagedData` otherwise) but not its digest (the caller's to check); in the
        concatenated layout simply rows [start, start + count)."""
        handle = self.array(field)
        if isinstance(handle, ShardedField):
            return handle.shard(row, cache=False, verify=False)
        return self.read(field, row.start, row.start + row.count)

    def blocks(self, field: str):
        """Yield (start, rows) over ``field`` in blocks of ``chunk`` rows (whole chunks: cheap to read)."""
        for start in range(0, self.num_datapoints, self.chunk):
            yield start, self.read(field, start, min(start + self.chunk, self.num_datapoints))

    def split_names(self) -> list[str]:
        return [n for n in self.store.list_dir(SPLITS_DIR) if self.store.is_dir(f"{SPLITS_DIR}/{n}")]

    def split(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(train, val) sorted int64 datapoint indices of a stored split. With :attr:`verify`, refused
        (:class:`DamagedData`, check "splits") unless the files match the digest dataset.json records for the
        split and partition the datapoints: swapped or edited files would train and score on other rows under the
        same version id."""
        folder = f"{SPLITS_DIR}/{name}"
        if not self.store.is_dir(folder):
            raise DatasetError(f"{self.uri}: no split {name!r} (splits: {', '.join(self.split_names()) or 'none'})")
        train, val = (
            np.load(io.BytesIO(self.store.read_bytes(f"{folder}/{p}_indices.npy")), allow_pickle=False)
            for p in ("train", "val")
        )
        if self.verify:
            self._check_split(name, train, val)
        return train, val

    def _check_split(self, name: str, train: np.ndarray, val: np.ndarray) -> None:
        where = self.url(f"{SPLITS_DIR}/{name}")
        info = self.record.splits.get(name)
        if info is None:
            recorded = ", ".join(sorted(self.record.splits)) or "none"
            raise DamagedData("splits", f"{where}: not a split {DATASET_FILE} records (it records: {recorded})")
        for part, idx in (("train", train), ("val", val)):
            if idx.dtype != np.int64 or idx.ndim != 1 or (len(idx) > 1 and (np.diff(idx) <= 0).any()):
                raise DamagedData("splits", f"{where}/{part}_indices.npy: not sorted distinct int64 indices")
        actual = split_checksum(train, val, self.record.format_version)
        if actual != info.sha256:
            swapped = split_checksum(val, train, self.record.format_version) == info.sha256
            raise DamagedData(
                "splits",
                f"{where}: "
                + (
                    "train_indices.npy and val_indices.npy are swapped"
                    if swapped
                    else f"the index files digest to {actual[:16]}…, {DATASET_FILE} records {info.sha256[:16]}…"
                )
                + f" ({len(train)} train, {len(val)} val rows; recorded {info.train} and {info.val})",
            )
        if not partitions(train, val, self.num_datapoints):
            raise DamagedData("splits", f"{where}: does not partition the {self.num_datapoints} datapoints")

    def close(self) -> None:
        if self._h5 is not None:
            self._h5.close()
        self._h5, self._handles = None, None

    def __enter__(self) -> Dataset:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        # Open handles never travel to another process (zarr's event loop and h5py break under fork).
        state = dict(self.__dict__)
        state["_handles"], state["_h5"] = None, None
        return state


def open_dataset(root: DatasetLocation, cache_dir: str | Path | None = None) -> Dataset:
    """Open a dataset (a folder or an fsspec URL, see :class:`Dataset`); raises :class:`DatasetError` naming it
    and the reason."""
    return Dataset(root, cache_dir)
