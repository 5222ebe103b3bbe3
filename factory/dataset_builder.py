"""Building a dataset folder (:mod:`factory.dataset`), for ``factory merge`` and ``factory import`` alike.

A :class:`DatasetBuilder` works in a new sibling of the target, ``.<name>.partial-<random>``, and in this order:
the arrays (:meth:`~DatasetBuilder.zarr_arrays`, with :data:`MERGED_CODEC`; merge's HDF5 files are its own), the
shard manifests and rows, the block checksums, the splits (:meth:`~DatasetBuilder.seeded_splits` or
:meth:`~DatasetBuilder.store_split`), then :meth:`~DatasetBuilder.finish`: ``checksums.json``, ``dataset.json``
last of the records, the Zarr metadata consolidated once, the report, and the rename into place. Used as a
context manager, it removes the partial folder when anything fails before the rename, so a dataset folder either
exists whole or not at all.
"""

from __future__ import annotations

import shutil
import uuid
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import zarr
import zarr.codecs

from factory.dataset import SPLIT_NAMES, block_digest, save_split, split_checksum
from factory.errors import AlreadyExists
from factory.formats import ChecksumsRecord, DatasetRecord, ShardManifest, SplitInfo, write_file
from factory.layout import CHECKSUMS_FILE, DATASET_FILE, MANIFEST_DIR, ZARR_DATA
from factory.seeding import rng_for

# Merged data is written once and read many times: Blosc with zstd at a low level and bit-shuffle compresses
# 32×32 float depth patches about as well as plain zstd and decompresses several times faster.
MERGED_CODEC = zarr.codecs.BloscCodec(cname="zstd", clevel=1, shuffle="bitshuffle")
SPLIT_UNITS = {"image_wise": "datapoint", "stable_pose_wise": "stable pose", "object_wise": "object"}


def partial_folder(target: Path) -> Path:
    """A new, empty sibling of ``target`` to build a dataset folder in, renamed onto ``target`` when complete."""
    work = target.with_name(f".{target.name}.partial-{uuid.uuid4().hex[:8]}")
    work.mkdir(parents=True)
    return work


class DatasetBuilder:
    """One dataset folder under construction (module docstring).

    Parameters
    ----------
    target : Path
        The folder to create; it must not exist when :meth:`finish` renames the partial folder onto it.
    format_version : int
        The dataset format (``dataset.json``'s): it chooses the block and split digest (:attr:`digest`).
    """

    def __init__(self, target: Path, format_version: int) -> None:
        self.target = Path(target)
        self.format_version = format_version
        self.digest = block_digest(format_version)
        self.work = partial_folder(self.target)
        self._zarr = False

    def __enter__(self) -> DatasetBuilder:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if kind is not None:
            shutil.rmtree(self.work, ignore_errors=True)

    def zarr_arrays(self, fields: Mapping[str, tuple[Any, Sequence[int]]], total: int, chunk: int) -> dict[str, Any]:
        """Create ``data.zarr`` with one array per field, shape ``(total, *shape)``, in chunks of ``chunk`` rows,
        compressed with :data:`MERGED_CODEC`; ``fields`` maps a name to (dtype, per-datapoint shape)."""
        self._zarr = True
        group = zarr.open_group(str(self.work / ZARR_DATA), mode="w")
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

    def write_manifests(self, manifests: Iterable[ShardManifest]) -> None:
        """Copy the shard manifests into ``manifests/`` (created even when there are none, as for an import)."""
        folder = self.work / MANIFEST_DIR
        folder.mkdir()
        for m in manifests:
            write_file(folder / f"{m.shard_id}.json", m)

    def store_split(self, name: str, train: np.ndarray, val: np.ndarray, **info: Any) -> SplitInfo:
        """Store one split (sorted int64 indices) and return its record: sizes, ``info`` (train_pct, unit and
        perhaps field_name) and its checksum in this format."""
        save_split(self.work, name, train, val)
        return SplitInfo(train=len(train), val=len(val), **info, sha256=split_checksum(train, val, self.format_version))

    def seeded_splits(
        self,
        seed: int,
        train_pct: float,
        total: int,
        obj: np.ndarray | None,
        pose: np.ndarray | None,
        field_names: Mapping[str, str] | None = None,
    ) -> dict[str, SplitInfo]:
        """The seeded splits by datapoint, by (object, stable pose) label ``pose`` and by object label ``obj``: the
        first ``int(train_pct × groups)`` groups of a seeded permutation go to train. A split whose labels are
        None is not made; each draws from its own generator, so the others do not change. ``field_names`` (split
        → grouping field) are recorded where given."""
        groups = {"image_wise": np.arange(total), "stable_pose_wise": pose, "object_wise": obj}
        out = {}
        for name in SPLIT_NAMES:
            labels = groups[name]
            if labels is None:
                continue
            unique = np.unique(labels)
            order = rng_for(seed, "split", name).permutation(len(unique))
            in_train = np.isin(labels, unique[order[: int(train_pct * len(unique))]])
            info: dict[str, Any] = {"train_pct": train_pct, "unit": SPLIT_UNITS[name]}
            if field_names is not None:
                info["field_name"] = field_names[name]
            out[name] = self.store_split(name, np.flatnonzero(in_train), np.flatnonzero(~in_train), **info)
        return out

    def finish(self, record: DatasetRecord, blocks: Mapping[str, Sequence[str]], report: bool = True) -> Path:
        """Write ``checksums.json`` (``blocks``: field → digest of each ``record.storage.chunk``-row block) and
        ``dataset.json``, consolidate the Zarr metadata, write the report (stats, plots, card) when ``report``,
        and rename the folder into place; returns the target."""
        if record.format_version != self.format_version:
            raise ValueError(f"dataset.json says format {record.format_version}, built as {self.format_version}")
        checksums = ChecksumsRecord(
            format_version=self.format_version,
            block_rows=record.storage.chunk,
            blocks={k: tuple(v) for k, v in blocks.items()},
        )
        write_file(self.work / CHECKSUMS_FILE, checksums)
        write_file(self.work / DATASET_FILE, record)
        if self._zarr:
            with warnings.catch_warnings():
                # zarr warns that consolidated metadata is not in the v3 spec yet; it is written once, here.
                warnings.simplefilter("ignore", UserWarning)
                zarr.consolidate_metadata(str(self.work / ZARR_DATA))
        if report:
            from factory.report.writer import write_report  # the report reads the finished folder

            write_report(self.work)
        if self.target.exists():
            raise AlreadyExists(f"{self.target} already exists; datasets are never overwritten (choose a new folder)")
        self.work.rename(self.target)
        return self.target
