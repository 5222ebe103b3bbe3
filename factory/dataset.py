"""Merged datasets on disk: one folder, read by stats, audit, export and training.

Layout of a dataset folder::

    dataset.json      what it is: version id, counts, fields, shards and their row ranges, splits, lineage
    checksums.json    the digest of every block of ``chunk`` rows of every field, to localise damage
    data.zarr/        Zarr v3 group, one array per field over all datapoints (consolidated metadata)
      or data.h5      HDF5 with virtual datasets over the job's shard files (no copy)
    splits/<name>/    train_indices.npy, val_indices.npy (sorted int64 datapoint indices)
    manifests/        the shard manifests the dataset was merged from
    stats.json, plots/*.png, README.md    label statistics and the dataset card

Datapoints are in Dex-Net's generation order: object, stable pose, image, grasp. The JSON files are the models of
:mod:`factory.formats`; the folder is built by :mod:`factory.dataset_builder`.

Format versions (``dataset.json``'s ``format_version``; none means 1). Format 2 digests blocks and splits with
:func:`factory.hashing.array_digest`, the digest of shard manifests; format 1 with :func:`legacy_block_sha256`,
which hashes the same dtype, shape and bytes in another framing. A merged dataset has its job's format (a format-1
job keeps the config hash, the digests and so the version id it always had); an import has the current one.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import zarr

from factory.errors import BadInput, NotFound
from factory.formats import (
    DATASET_FORMAT,
    ChecksumsRecord,
    DamagedRecord,
    DatasetRecord,
    ShardManifest,
    ShardRow,
    SplitInfo,
    StatsRecord,
    dump,
    read_file,
)
from factory.hashing import array_digest, canonical_json, sha256_hex
from factory.layout import CHECKSUMS_FILE, DATASET_FILE, HDF5_DATA, MANIFEST_DIR, SPLITS_DIR, STATS_FILE, ZARR_DATA
from factory.storage import write_file_atomic

SPLIT_NAMES = ("image_wise", "stable_pose_wise", "object_wise")
FORMAT_VERSION = DATASET_FORMAT  # what merge and import write (a merge of a format-1 job: 1)


class DatasetError(BadInput, ValueError):
    """A folder that is not a readable dataset; the message names it and why."""


class DatasetNotFound(NotFound, DatasetError):
    """No dataset at that path (no folder, or no dataset.json)."""


class DamagedDataset(DamagedRecord, DatasetError):
    """A record of a dataset folder (dataset.json, checksums.json, stats.json, a manifest) that does not parse."""


def legacy_block_sha256(a: np.ndarray) -> str:
    """The block digest of format-1 datasets only (checksums.json blocks and split checksums written before format
    2): sha256 of ``[dtype, shape]`` as JSON, then the C-order little-endian bytes. Kept to verify them."""
    a = np.ascontiguousarray(a)
    a = a.astype(a.dtype.newbyteorder("<"), copy=False)
    h = hashlib.sha256(json.dumps([a.dtype.str, list(a.shape)]).encode())
    h.update(a.tobytes())
    return h.hexdigest()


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


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically (temporary name, then rename), sorted keys."""
    write_file_atomic(path, (json.dumps(obj, sort_keys=True, indent=2, allow_nan=False) + "\n").encode("utf-8"))


def save_split(root: Path, name: str, train: np.ndarray, val: np.ndarray) -> None:
    """Store a split as sorted int64 index arrays (``np.save``, no pickles)."""
    folder = root / SPLITS_DIR / name
    for part, idx in (("train", train), ("val", val)):
        buffer = io.BytesIO()
        np.save(buffer, np.sort(np.asarray(idx, dtype=np.int64)), allow_pickle=False)
        write_file_atomic(folder / f"{part}_indices.npy", buffer.getvalue())


class Dataset:
    """A read-only view of a merged dataset folder. Arrays are opened lazily, once per process."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        meta_path = self.root / DATASET_FILE
        if not meta_path.is_file():
            raise DatasetNotFound(f"{self.root}: no {DATASET_FILE} (not a dataset, or its merge did not finish)")
        self.record: DatasetRecord = read_file(DatasetRecord, meta_path, DamagedDataset)
        # The validated document, for code that reads it by key (the reader, training, the CLI).
        self.meta: dict[str, Any] = dump(self.record)
        self.format: str = self.record.storage.format
        self.num_datapoints: int = self.record.num_datapoints
        self.chunk: int = self.record.storage.chunk
        self.fields: dict[str, dict[str, Any]] = {k: v.model_dump(mode="json") for k, v in self.record.fields.items()}
        self.digest = block_digest(self.record.format_version)
        self._handles: dict[str, Any] | None = None
        self._h5: h5py.File | None = None

    @property
    def version(self) -> str:
        return self.record.version_id

    def checksums(self) -> ChecksumsRecord | None:
        """checksums.json, or None when the folder has none; :class:`DamagedDataset` when damaged."""
        path = self.root / CHECKSUMS_FILE
        return read_file(ChecksumsRecord, path, DamagedDataset) if path.is_file() else None

    def stats(self) -> StatsRecord | None:
        """stats.json, or None when the folder has none; :class:`DamagedDataset` when damaged."""
        path = self.root / STATS_FILE
        return read_file(StatsRecord, path, DamagedDataset) if path.is_file() else None

    def manifest(self, shard_id: str) -> ShardManifest | None:
        """The manifest of a shard the dataset was merged from, or None when it has none (an import's pseudo-shards,
        or a deleted file); :class:`DamagedDataset` when damaged."""
        path = self.root / MANIFEST_DIR / f"{shard_id}.json"
        return read_file(ShardManifest, path, DamagedDataset) if path.is_file() else None

    def manifests(self) -> Iterator[tuple[ShardRow, ShardManifest | None]]:
        """Every shard row with its manifest (None for pseudo-shards and absent files), in row order."""
        for row in self.record.shards:
            yield row, None if row.pseudo else self.manifest(row.shard_id)

    def _open(self) -> dict[str, Any]:
        if self._handles is None:
            if self.format == "zarr":
                group = zarr.open_group(str(self.root / ZARR_DATA), mode="r", use_consolidated=False)
                self._handles = dict(group.arrays())
            else:
                self._h5 = h5py.File(self.root / HDF5_DATA, "r")
                self._handles = {k: v for k, v in self._h5.items() if isinstance(v, h5py.Dataset)}
        return self._handles

    def array(self, field: str):
        """The on-disk array of ``field`` (zarr array or h5py dataset), shape (N, ...)."""
        handles = self._open()
        if field not in handles:
            raise DatasetError(f"{self.root}: no field {field!r} (fields: {', '.join(sorted(handles))})")
        return handles[field]

    def read(self, field: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows [start, stop) of ``field`` as a numpy array."""
        return np.asarray(self.array(field)[start : self.num_datapoints if stop is None else stop])

    def blocks(self, field: str):
        """Yield (start, rows) over ``field`` in blocks of ``chunk`` rows (whole chunks: cheap to read)."""
        for start in range(0, self.num_datapoints, self.chunk):
            yield start, self.read(field, start, min(start + self.chunk, self.num_datapoints))

    def split_names(self) -> list[str]:
        folder = self.root / SPLITS_DIR
        return sorted(p.name for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []

    def split(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(train, val) sorted int64 datapoint indices of a stored split."""
        folder = self.root / SPLITS_DIR / name
        if not folder.is_dir():
            raise DatasetError(f"{self.root}: no split {name!r} (splits: {', '.join(self.split_names()) or 'none'})")
        return tuple(np.load(folder / f"{p}_indices.npy", allow_pickle=False) for p in ("train", "val"))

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


def open_dataset(root: str | Path) -> Dataset:
    """Open a dataset folder; raises :class:`DatasetError` naming the folder and the reason."""
    return Dataset(root)
