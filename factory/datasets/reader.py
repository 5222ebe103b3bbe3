"""PyTorch reader over a merged dataset folder and one of its splits, for GQ-CNN training.

What the trainer is fed (Dex-Net 2.0, GQ ``cfg/train_dex-net_2.0.yaml``): the 32x32 depth image with the table
(``depth_ims_tf_table``, stored (N, 32, 32, 1), handed out channels-first), the gripper depth (``hand_poses`` column 2)
and the label ``robust_ferrari_canny > δ`` (δ = the job's ``quality.label_threshold``, 0.002).

Reading is chunk-local by design. The merged arrays are stored in compressed chunks of ``Dataset.chunk`` rows (1000):
reading one row decompresses its whole chunk, so 128 random rows cost 128 chunk decodes. Here

* :class:`GraspDataset` decodes whole chunks (all requested fields at once) into a small per-process LRU cache, and
  gathers whole batches (``dataset[list_of_items]``) chunk by chunk;
* :class:`ChunkShuffleSampler` shuffles the order of chunks and the order inside each window of ``mix_chunks``
  consecutive chunks (seeded by seed and epoch), so consecutive indices come from a window's chunks yet every
  epoch's order is random;
* :class:`GroupBatchSampler` cuts that order into batches, in one order that does not depend on the number of
  workers, resumable mid-epoch, handed to workers in small groups that stay inside one window;
* :func:`make_grasp_loader` puts them together with spawned, persistent workers, each batch passed through the
  dataset's seeded ``transform`` (noise, symmetries) keyed by its place in the epoch, so the augmented data are the
  same with 0, 2 or 8 workers; :func:`make_loader` is the same loader opened from a dataset folder and a split.

A worker keeps about one window of decoded chunks, and decodes each chunk of the windows it serves once an epoch.
"""

from __future__ import annotations

import math
import multiprocessing
import re
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler

from factory.datasets.dataset import MIX_CHUNKS, Dataset, DatasetError, DatasetLocation, default_cache_dir
from factory.datasets.statistics import positive_labels

DEFAULT_FIELDS = ("depth_ims_tf_table", "hand_poses", "robust_ferrari_canny")
PARTS = ("train", "val")

# A batch transform: (batch of numpy arrays as GraspDataset.batch gives them, key) -> batch. The key,
# (epoch, rank, batch number), names the batch's place in training, so a transform that seeds its draws from it gives
# the same result in any process.
Transform = Callable[[dict[str, np.ndarray], tuple[int, int, int]], dict[str, np.ndarray]]


@dataclass(frozen=True)
class BatchRequest:
    """One batch to gather: its key (epoch, rank, batch number in the epoch), item positions (B,), and the shuffle
    window its first item is in (:meth:`ChunkShuffleSampler.windows`)."""

    key: tuple[int, int, int]
    items: np.ndarray
    window: int = 0


# A part with an optional slice of its sorted indices, as TFDS and Hugging Face write them: train[:10%], val[100:].
PART_SLICE = re.compile(r"^(?P<part>[a-z]+)(?:\[(?P<start>-?\d+%?)?:(?P<stop>-?\d+%?)?\])?$")


def parse_part(part: str) -> tuple[str, slice]:
    """(the part, the slice of its sorted indices) of ``part``: 'train', 'val', or either with a slice of
    positions or percentages, ``train[:10%]``, ``val[100:200]``, ``train[-5%:]``. A percentage of n rows is
    round(n × p / 100), halves rounded up. ValueError, naming the forms, for anything else."""
    match = PART_SLICE.match(part)
    if match is None or match["part"] not in PARTS:
        raise ValueError(f"part must be one of {PARTS}, optionally sliced (train[:10%], val[100:200]), not {part!r}")
    bounds = [match["start"], match["stop"]]
    return match["part"], slice(*bounds)  # resolved against the part's size by slice_positions


def slice_positions(n: int, bounds: slice) -> slice:
    """``bounds`` (ints or 'p%' strings or None, from :func:`parse_part`) as a slice of positions 0 … n."""

    def at(bound: str | None) -> int | None:
        if bound is None:
            return None
        if bound.endswith("%"):
            p = int(bound[:-1])
            return (abs(p) * n * 2 + 100) // 200 * (1 if p >= 0 else -1)  # round half up, in integers
        return int(bound)

    return slice(at(bounds.start), at(bounds.stop))


# Item positions in a part, as a sequence of ints or an integer array (N,).
Items = Sequence[int] | np.ndarray


class GraspDataset(torch.utils.data.Dataset):
    """Datapoints of one part (train or val) of one split of a merged dataset, as dicts of tensors. A part may be
    sliced as TFDS and Hugging Face write it (``train[:10%]``, ``val[100:200]``: :func:`parse_part`); the slice is
    of the part's sorted indices, so a prefix holds whole objects (storage is in generation order).

    Item ``i`` (0 <= i < len) is the i-th datapoint of the part (or of ``rows``, a sorted subset of it: the part
    without some families, :func:`factory.training.data.load_split`), in the split's sorted order::

        image    float32 (C, H, W)  fields[0] (depth_ims_tf_table, stored (H, W, C)) channels-first: (1, 32, 32)
        pose     float32 (k,)       fields[1][pose_column] (hand_poses column 2, the gripper depth): (1,)
        label    int64 ()           1 when fields[2] (robust_ferrari_canny) > threshold (at its stored dtype), else 0
        quality  float32 ()         fields[2] itself
        index    int64 ()           the global datapoint index (row of the merged arrays)

    Fields after the third are returned too, under their own names (unsigned integers widened to int64).

    ``transform`` (a picklable callable, see :data:`Transform`) is applied to the batches of :meth:`requested` (what
    the loaders of :func:`make_grasp_loader` deliver), never to plain items or batches.

    ``dataset_dir`` may be an fsspec URL (``s3://bucket/ds``): its chunks are then cached on local disk under
    ``cache_dir`` (default :func:`factory.datasets.dataset.default_cache_dir`: ``$GRASP_FACTORY_CACHE``, else
    ``~/.cache/grasp-factory``), keyed by version id and shared by every process, so only the first epoch reads
    them from the store.

    Rows are read whole chunks at a time: the first request that touches a chunk decodes all of its rows of every
    field and keeps them in an LRU cache of ``cache_chunks`` chunks (per process; :attr:`chunk_loads` counts the
    decodes). The on-disk arrays are opened lazily, in the process that reads them: a pickled copy (what a spawned
    DataLoader worker receives) carries neither open handles nor the cache.
    """

    def __init__(
        self,
        dataset_dir: DatasetLocation,
        split: str = "image_wise",
        part: str = "train",
        fields: Sequence[str] = DEFAULT_FIELDS,
        threshold: float | None = None,
        pose_column: int | Sequence[int] = 2,
        cache_chunks: int = 2,
        transform: Transform | None = None,
        cache_dir: str | Path | None = None,
        rows: np.ndarray | None = None,
    ) -> None:
        base, bounds = parse_part(part)
        fields = tuple(fields)
        if len(fields) < 3 or len(set(fields)) != len(fields):
            raise ValueError(f"fields must name image, pose and quality fields (distinct), got {fields!r}")
        if cache_chunks < 1:
            raise ValueError(f"cache_chunks must be >= 1, got {cache_chunks}")
        # Reads dataset.json only; arrays open on first read, per process, a remote one's through the chunk cache.
        self._ds = Dataset(dataset_dir, cache_dir=cache_dir or default_cache_dir())
        self.root = self._ds.uri
        self.split, self.part, self.fields = split, part, fields
        self.chunk = self._ds.chunk
        self.cache_chunks = int(cache_chunks)
        self.transform = transform
        self.threshold = self._ds.label_threshold if threshold is None else float(threshold)
        train, val = self._ds.split(split)
        self.indices: np.ndarray = np.asarray(train if base == "train" else val, dtype=np.int64)
        # A slice is of the sorted indices, so of storage order: a prefix holds whole objects, in generation order.
        self.indices = self.indices[slice_positions(len(self.indices), bounds)]
        if len(self.indices) and (self.indices[0] < 0 or self.indices[-1] >= self._ds.num_datapoints):
            raise DatasetError(f"{self.root}: split {split!r} {part} indices outside 0…{self._ds.num_datapoints - 1}")
        if rows is not None:  # a subset of the part (training without some families): checked, never trusted
            rows = np.asarray(rows, dtype=np.int64)
            if rows.ndim != 1 or (len(rows) > 1 and (np.diff(rows) <= 0).any()):
                raise ValueError("rows must be a sorted 1-D array of distinct datapoint indices")
            outside = np.setdiff1d(rows, self.indices, assume_unique=True)
            if len(outside):
                raise DatasetError(
                    f"{self.root}: {len(outside)} of the rows asked for (e.g. {int(outside[0])}) are not in the "
                    f"{part} part of split {split!r}"
                )
            self.indices = rows

        for name in fields:
            if name not in self._ds.fields:
                raise DatasetError(f"{self.root}: no field {name!r} (fields: {', '.join(sorted(self._ds.fields))})")
        image_shape = tuple(self._ds.fields[fields[0]]["shape"])
        pose_shape = tuple(self._ds.fields[fields[1]]["shape"])
        if len(image_shape) not in (2, 3):
            raise DatasetError(f"{self.root}: image field {fields[0]!r} has per-datapoint shape {image_shape}")
        if len(pose_shape) != 1:
            raise DatasetError(f"{self.root}: pose field {fields[1]!r} has per-datapoint shape {pose_shape}")
        if tuple(self._ds.fields[fields[2]]["shape"]):
            raise DatasetError(f"{self.root}: quality field {fields[2]!r} is not one value per datapoint")
        columns = [pose_column] if isinstance(pose_column, int) else list(pose_column)
        if not columns or any(not -pose_shape[0] <= c < pose_shape[0] for c in columns):
            raise ValueError(f"pose_column {pose_column!r} out of range for {fields[1]!r} of width {pose_shape[0]}")
        self.pose_columns = np.asarray(columns, dtype=np.int64)

        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        self.chunk_loads = 0  # chunks decoded by this process (not shared with DataLoader workers)

    def __len__(self) -> int:
        return len(self.indices)

    @property
    def chunk_ids(self) -> np.ndarray:
        """Chunk number of every item, (len,) int64 (non-decreasing: the split's indices are sorted)."""
        return self.indices // self.chunk

    def __getstate__(self) -> dict[str, Any]:
        # A copy for another process: no decoded chunks, a fresh counter; Dataset drops its own handles.
        state = dict(self.__dict__)
        state["_cache"], state["chunk_loads"] = OrderedDict(), 0
        return state

    def _load_chunk(self, c: int) -> dict[str, np.ndarray]:
        """All requested fields of rows [c·chunk, (c+1)·chunk), converted once to what items hand out."""
        cached = self._cache.get(c)
        if cached is not None:
            self._cache.move_to_end(c)
            return cached
        start = c * self.chunk
        stop = min(start + self.chunk, self._ds.num_datapoints)
        raw = {name: self._ds.read(name, start, stop) for name in self.fields}
        image = raw[self.fields[0]]
        image = image[:, None] if image.ndim == 3 else np.moveaxis(image, -1, 1)  # (n, C, H, W)
        stored = np.asarray(raw[self.fields[2]])
        data: dict[str, np.ndarray] = {
            "image": np.ascontiguousarray(image, dtype=np.float32),
            "pose": np.ascontiguousarray(raw[self.fields[1]][:, self.pose_columns], dtype=np.float32),
            # At the stored precision, as training's labels and the statistics count them: ε == δ is negative.
            "label": positive_labels(stored, self.threshold).astype(np.int64),
            "quality": stored.astype(np.float32),
        }
        for name in self.fields[3:]:
            a = raw[name]
            data[name] = a.astype(np.int64) if a.dtype.kind == "u" and a.dtype.itemsize > 1 else a
        self._cache[c] = data
        self.chunk_loads += 1
        while len(self._cache) > self.cache_chunks:
            self._cache.popitem(last=False)
        return data

    def __getitem__(self, i: int | Items) -> Any:
        """Item ``i``; given a sequence of items, their collated batch (as :meth:`batch`)."""
        positions = np.asarray(i)
        if positions.ndim != 0:
            return self.batch(positions)
        i = int(positions)
        n = len(self.indices)
        if not -n <= i < n:
            raise IndexError(f"item {i} out of range for {n} datapoints")
        g = int(self.indices[i])
        data = self._load_chunk(g // self.chunk)
        r = g - (g // self.chunk) * self.chunk
        item = {k: torch.from_numpy(np.array(v[r])) for k, v in data.items()}  # copies: the cache stays intact
        item["index"] = torch.tensor(g, dtype=torch.int64)
        return item

    def batch(self, items: Items) -> dict[str, torch.Tensor]:
        """The collated batch of ``items`` (each key stacked along a new first axis, as default_collate would).

        Rows are gathered chunk by chunk, each chunk touched decoded at most once for the batch. In a DataLoader
        worker the batch travels to the main process by value (see :class:`_WorkerBatch`).
        """
        return _to_tensors(self.gather(items))

    def requested(self, requests: Sequence[BatchRequest]) -> list[dict[str, torch.Tensor]]:
        """The batches of ``requests``, each gathered as :meth:`batch` and passed through ``transform``."""
        out = []
        for request in requests:
            arrays = self.gather(request.items)
            if self.transform is not None:
                arrays = self.transform(arrays, request.key)
            out.append(_to_tensors(arrays))
        return out

    def gather(self, items: Items) -> dict[str, np.ndarray]:
        """The batch of ``items`` as numpy arrays (the arrays behind :meth:`batch`)."""
        pos = np.asarray(items, dtype=np.int64).reshape(-1)
        n = len(self.indices)
        if len(pos) and (pos.min() < -n or pos.max() >= n):
            raise IndexError(f"items out of range for {n} datapoints")
        glob = self.indices[pos]
        chunks = glob // self.chunk
        out: dict[str, np.ndarray] = {}
        _, first = np.unique(chunks, return_index=True)
        for c in chunks[np.sort(first)].tolist():  # chunks in the order the batch first touches them
            data = self._load_chunk(c)
            if not out:
                out = {k: np.empty((len(pos), *v.shape[1:]), dtype=v.dtype) for k, v in data.items()}
            sel = np.flatnonzero(chunks == c)
            rows = glob[sel] - c * self.chunk
            for k, v in data.items():
                out[k][sel] = v[rows]
        if not out:  # an empty batch: the shapes of chunk 0 with no rows
            out = {k: v[:0].copy() for k, v in self._load_chunk(0).items()}
        out["index"] = glob.copy()
        return out

    def __getitems__(self, items: Items) -> list[dict[str, torch.Tensor]]:
        """The items of a batch as a list (what a DataLoader with automatic batching asks for), read chunk-wise.

        Used by a plain ``DataLoader(dataset, batch_size=…)``: it collates them with the default collate_fn.
        :func:`make_loader` asks for whole batches instead (:meth:`requested`), which skips the per-item step.
        """
        batch = self.batch(items)
        return [{k: v[j] for k, v in batch.items()} for j in range(len(batch["index"]))]


class _WorkerBatch(dict):
    """A batch made in a DataLoader worker: a dict of tensors that pickles its arrays by value.

    A tensor pickled by torch's multiprocessing moves to shared memory and travels as a file descriptor; each one
    costs a socket round trip to the worker's resource-sharer thread, which waits for the busy worker's GIL, and
    with a batch's five small tensors those round trips cap the loader (bench/bench_reader.py). Sending the bytes
    through the worker's pipe (about half a megabyte a batch of 128) is several times cheaper. The main
    process receives a plain dict of tensors.
    """

    def __reduce__(self):
        return _rebuild_batch, ({k: v.numpy() for k, v in self.items()},)

    def __copy__(self) -> _WorkerBatch:  # default_convert copies the batch: keep the type (copy would use __reduce__)
        return _WorkerBatch(self)


def _rebuild_batch(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(v) for k, v in arrays.items()}


def _to_tensors(arrays: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """A batch of numpy arrays as tensors; in a DataLoader worker, as a :class:`_WorkerBatch`."""
    batch = _rebuild_batch(arrays)
    return _WorkerBatch(batch) if torch.utils.data.get_worker_info() is not None else batch


class ChunkShuffleSampler(Sampler[int]):
    """Every item of a :class:`GraspDataset` once per epoch, grouped by chunk, in a seeded random order.

    The order of the chunks and the order of the items inside each chunk are both shuffled by a generator seeded
    from ``(seed, epoch)``; call :meth:`set_epoch` before each epoch (as with ``DistributedSampler``) to get a new
    order. The same (seed, epoch) always gives the same order. ``shuffle=False`` gives the items in storage order.

    ``mix_chunks`` > 1 shuffles the items of each run of that many consecutive chunks (in the shuffled chunk order)
    together, a shuffle buffer: rows are stored in generation order (object, stable pose, image), so with 1 every
    stretch of a chunk's items (every batch) is a few images of one object, and with k a batch mixes about k chunks.
    A reader then needs about 2k chunks in memory to decode each chunk once. 1 gives the order of earlier versions.

    ``data_source`` is a :class:`GraspDataset` or, for other datasets, the chunk number of each item.

    Distributed training (``num_replicas`` > 1): every rank computes the same epoch order and takes a contiguous
    share of it (contiguous, not strided as in DistributedSampler, so that ranks do not decode each other's chunks).
    All ranks get the same number of items. With ``drop_last=False`` (default) the order is PADDED at its end with its
    first items up to a multiple of ``num_replicas``: the shares cover every item and are disjoint except for those
    at most ``num_replicas - 1`` repeated items. With ``drop_last=True`` the last ``len % num_replicas`` items of the
    order are DROPPED instead: the shares are disjoint and miss those few items (different ones each epoch).
    """

    def __init__(
        self,
        data_source: GraspDataset | Sequence[int] | np.ndarray,
        shuffle: bool = True,
        seed: int = 0,
        num_replicas: int | None = None,
        rank: int | None = None,
        drop_last: bool = False,
        mix_chunks: int = 1,
    ) -> None:
        ids = data_source.chunk_ids if hasattr(data_source, "chunk_ids") else data_source
        self.chunk_ids = np.asarray(ids, dtype=np.int64)
        if self.chunk_ids.ndim != 1:
            raise ValueError("chunk ids must be one number per item")
        num_replicas = 1 if num_replicas is None else int(num_replicas)
        rank = 0 if rank is None else int(rank)
        if num_replicas < 1 or not 0 <= rank < num_replicas:
            raise ValueError(f"need num_replicas >= 1 and 0 <= rank < num_replicas (got {num_replicas}, {rank})")
        if int(seed) < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        if int(mix_chunks) < 1:
            raise ValueError(f"mix_chunks must be >= 1, got {mix_chunks}")
        self.shuffle, self.seed, self.drop_last = bool(shuffle), int(seed), bool(drop_last)
        self.mix_chunks = int(mix_chunks)
        self.num_replicas, self.rank = num_replicas, rank
        self.epoch = 0
        _, self._chunk_of = np.unique(self.chunk_ids, return_inverse=True)  # dense chunk number of each item
        self._num_chunks = int(self._chunk_of.max()) + 1 if len(self._chunk_of) else 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        n, r = len(self.chunk_ids), self.num_replicas
        return n // r if self.drop_last else math.ceil(n / r)

    def _epoch(self) -> tuple[np.ndarray, np.ndarray]:
        """The whole epoch's order over all ranks (item positions) and the shuffle window of each item in it."""
        n = len(self.chunk_ids)
        if not self.shuffle:
            order = np.argsort(self._chunk_of, kind="stable")
            return order, self._chunk_of[order] // self.mix_chunks
        rng = np.random.default_rng([self.seed, self.epoch])
        window = rng.permutation(self._num_chunks) // self.mix_chunks
        # Sort by (window of the shuffled chunk order, random key): windows in random order, items shuffled within.
        of_item = window[self._chunk_of]
        order = np.lexsort((rng.random(n), of_item))
        return order, of_item[order]

    def epoch_order(self) -> np.ndarray:
        """The whole epoch's order over all ranks (item positions), before the rank's share is taken."""
        return self._epoch()[0]

    def _share(self, values: np.ndarray) -> np.ndarray:
        per = len(self)
        if self.num_replicas > 1:
            total = per * self.num_replicas
            values = values[:total] if self.drop_last else np.resize(values, total)  # resize repeats from the start
        return values[self.rank * per : (self.rank + 1) * per]

    def order(self) -> np.ndarray:
        """This rank's items for the current epoch, in order (int64 positions)."""
        return self._share(self._epoch()[0])

    def windows(self) -> np.ndarray:
        """The shuffle window of each of :meth:`order`'s items (int64; windows are numbered in no useful order)."""
        return self._share(self._epoch()[1])

    def order_and_windows(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`order` and :meth:`windows` from one pass over the epoch."""
        order, windows = self._epoch()
        return self._share(order), self._share(windows)

    def __iter__(self) -> Iterator[int]:
        return iter(self.order().tolist())


class GroupBatchSampler(Sampler[list[BatchRequest]]):
    """A rank's batches of a :class:`ChunkShuffleSampler`'s order, in one fixed order, in small groups, resumable.

    The epoch's order (this rank's share) is cut into consecutive batches of ``batch_size`` (batch k = positions
    [k·B, (k+1)·B); only the last may be short, and ``drop_last`` drops it), yielded in that plain order. They are
    handed to the DataLoader ``group`` at a time, as a list of :class:`BatchRequest` keyed (epoch, rank, k), so the
    order, and the keys a transform seeds from, do not depend on the number of workers. A group never spans two of
    the order's shuffle windows (``mix_chunks`` chunks): a worker needs the chunks of at most one window and the
    next window's first batch, whatever the window's size, so the unit handed to workers is decoupled from the
    shuffle window. Each worker decodes the chunks of the windows whose groups it gets: with several workers a
    window's chunks are decoded by each of them (decoding is a small part of a training step's cost).

    ``set_epoch(epoch, start)`` begins the epoch at batch ``start`` (resuming mid-epoch: the batches before it are
    skipped, the rest are exactly those an uninterrupted epoch would have yielded).
    """

    def __init__(self, sampler: ChunkShuffleSampler, batch_size: int, drop_last: bool = False, group: int = 16) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if group < 1:
            raise ValueError(f"group must be >= 1, got {group}")
        self.sampler, self.batch_size, self.drop_last = sampler, int(batch_size), bool(drop_last)
        self.group = int(group)
        self.start = 0

    @property
    def batches_per_epoch(self) -> int:
        n = len(self.sampler)
        return n // self.batch_size if self.drop_last else math.ceil(n / self.batch_size)

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        if not 0 <= start <= self.batches_per_epoch:
            raise ValueError(f"start batch {start} outside 0…{self.batches_per_epoch}")
        self.sampler.set_epoch(epoch)
        self.start = int(start)

    def __len__(self) -> int:
        """Batches left in the epoch (from ``start``)."""
        return self.batches_per_epoch - self.start

    def groups(self) -> list[list[BatchRequest]]:
        """The epoch's batches from ``start``, grouped as :meth:`__iter__` yields them."""
        order, windows = self.sampler.order_and_windows()
        b, epoch, rank = self.batch_size, self.sampler.epoch, self.sampler.rank
        out: list[list[BatchRequest]] = []
        for k in range(self.start, self.batches_per_epoch):
            items = order[k * b : (k + 1) * b]
            window = windows[k * b]
            if not out or len(out[-1]) == self.group or out[-1][-1].window != window:
                out.append([])
            out[-1].append(BatchRequest((epoch, rank, k), items, window))
        return out

    def __iter__(self) -> Iterator[list[BatchRequest]]:
        return iter(self.groups())


class _Groups(torch.utils.data.Dataset):
    """What the DataLoader indexes: a group of :class:`BatchRequest` → its batches (:meth:`GraspDataset.requested`)."""

    def __init__(self, data: GraspDataset) -> None:
        self.data = data

    def __getitem__(self, requests: list[BatchRequest]) -> list[dict[str, torch.Tensor]]:
        return self.data.requested(requests)

    def __len__(self) -> int:
        return len(self.data)


class GraspLoader(DataLoader):
    """A DataLoader over a :class:`GraspDataset` (``grasps``) yielding one batch at a time, a dict of tensors as
    :meth:`GraspDataset.batch` gives (after the dataset's ``transform``), in :class:`GroupBatchSampler` order.
    ``len`` is the batches left in the epoch; :meth:`set_epoch` starts an epoch (at a batch, to resume)."""

    grasps: GraspDataset
    batches: GroupBatchSampler

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:  # type: ignore[override]
        for group in super().__iter__():
            yield from group

    def __len__(self) -> int:
        return len(self.batches)

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.batches.set_epoch(epoch, start)


def make_grasp_loader(
    data: GraspDataset,
    batch_size: int = 128,
    num_workers: int = 2,
    seed: int = 0,
    *,
    shuffle: bool = True,
    drop_last: bool = False,
    num_replicas: int | None = None,
    rank: int | None = None,
    group: int = 16,
    mix_chunks: int = 1,
    **loader_kw: Any,
) -> GraspLoader:
    """The loader over ``data`` (its rows and ``transform`` as made): :class:`ChunkShuffleSampler` order with
    shuffle windows of ``mix_chunks`` chunks (``num_replicas``/``rank``: this rank's share for distributed training,
    padded, or dropped with ``drop_last``), cut into batches and handed to workers in groups (:class:`
    GroupBatchSampler`); the dataset's cache is raised to a window and one batch's chunks, so that a worker decodes
    each chunk of a window once. Workers are spawned and persistent (:func:`make_loader`); other keyword arguments
    go to ``DataLoader`` (pin_memory, prefetch_factor, timeout, …). The batches are the same whatever
    ``num_workers``."""
    sampler = ChunkShuffleSampler(data, shuffle, seed, num_replicas, rank, drop_last, mix_chunks)
    data.cache_chunks = max(data.cache_chunks, sampler.mix_chunks + min(batch_size, sampler.mix_chunks))
    batches = GroupBatchSampler(sampler, batch_size, drop_last, group)
    _spawn_workers(num_workers, loader_kw)
    loader = GraspLoader(_Groups(data), sampler=batches, batch_size=None, num_workers=num_workers, **loader_kw)
    # DataLoader refuses new attributes only for the names it guards; these are ours.
    loader.grasps, loader.batches = data, batches
    return loader


def _spawn_workers(num_workers: int, loader_kw: dict[str, Any]) -> None:
    """Set ``loader_kw`` for spawned, persistent workers (see :func:`make_loader` for why never fork)."""
    if num_workers > 0:
        context = loader_kw.get("multiprocessing_context") or "spawn"
        if isinstance(context, str):
            context = multiprocessing.get_context(context)
        if context.get_start_method() == "fork":
            raise ValueError("fork breaks zarr/h5py readers in DataLoader workers; use spawn (the default)")
        loader_kw["multiprocessing_context"] = context
        loader_kw.setdefault("persistent_workers", True)


def make_loader(
    dataset_dir: DatasetLocation,
    split: str = "image_wise",
    part: str = "train",
    batch_size: int = 128,
    num_workers: int = 2,
    seed: int = 0,
    *,
    shuffle: bool | None = None,
    drop_last: bool = False,
    num_replicas: int | None = None,
    rank: int | None = None,
    fields: Sequence[str] = DEFAULT_FIELDS,
    threshold: float | None = None,
    pose_column: int | Sequence[int] = 2,
    cache_chunks: int = 2,
    cache_dir: str | Path | None = None,
    mix_chunks: int | None = None,
    group: int = 16,
    **loader_kw: Any,
) -> GraspLoader:
    """A DataLoader over ``part`` of ``split``: chunk-shuffled batches of whole-chunk reads, spawned persistent workers.

    Each batch is a dict of tensors as :class:`GraspDataset` items, stacked: image (B, 1, 32, 32) float32, pose (B, 1)
    float32, label (B,) int64, quality (B,) float32, index (B,) int64. ``shuffle`` defaults to True for the train
    part and False for val. Call ``loader.set_epoch(epoch)`` before each epoch for a new order; ``len(loader)`` is
    the number of batches. ``num_replicas``/``rank`` give this rank's share for distributed training (padded, or
    dropped with ``drop_last``: see :class:`ChunkShuffleSampler`). Other keyword arguments go to ``DataLoader``
    (pin_memory, prefetch_factor, timeout, …). ``cache_dir``: a remote dataset's local chunk cache
    (:class:`GraspDataset`). ``mix_chunks``: the shuffle window in chunks (:class:`ChunkShuffleSampler`); by default
    training's (``TrainSpec.mix_chunks``, 512) when shuffling, else 1. With 1 every batch holds a few images of one
    object, which a GQ-CNN does not learn from. ``group``: batches handed to a worker at a time
    (:class:`GroupBatchSampler`). The same loader as training's (:func:`make_grasp_loader`).

    Workers are started with ``spawn``, never ``fork``: zarr 3 runs its I/O on an asyncio event loop in a background
    thread, and a forked child inherits the loop object but not the thread, so its reads can hang; h5py/HDF5 state
    is not fork-safe either. Spawned workers import the modules afresh and open the dataset themselves (the pickled
    :class:`GraspDataset` carries no open handles and no cache). Spawning costs a few seconds (each worker imports
    torch), so the workers are persistent: started once, kept across epochs (the sampler runs in this process, so
    ``set_epoch`` still takes effect).
    """
    shuffle = parse_part(part)[0] == "train" if shuffle is None else shuffle
    mix_chunks = (MIX_CHUNKS if shuffle else 1) if mix_chunks is None else mix_chunks
    data = GraspDataset(dataset_dir, split, part, fields, threshold, pose_column, cache_chunks, cache_dir=cache_dir)
    return make_grasp_loader(
        data,
        batch_size,
        num_workers,
        seed,
        shuffle=shuffle,
        drop_last=drop_last,
        num_replicas=num_replicas,
        rank=rank,
        group=group,
        mix_chunks=mix_chunks,
        **loader_kw,
    )
