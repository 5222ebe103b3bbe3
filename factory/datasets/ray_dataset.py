"""A merged dataset as a Ray Data dataset, for training on a cluster (Ray Train's ``datasets=``).

:func:`read_grasps` gives the rows :class:`factory.datasets.reader.GraspDataset` gives, in the same order (the part's
sorted indices: storage order), with the same columns, as numpy: ``image`` float32 (C, H, W), ``pose`` float32
(k,), ``label`` int64, ``quality`` float32, ``index`` int64 (the global datapoint index) and any further fields.
Each read task decodes one run of the part's rows that lies in one stored chunk, so every chunk is read once,
checked against its digest as :class:`factory.datasets.dataset.Dataset` checks every read; shuffle with Ray Data
(``random_shuffle``, ``randomize_block_order``) as the training needs.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from factory.datasets.dataset import DatasetLocation
from factory.datasets.reader import DEFAULT_FIELDS, GraspDataset


def chunk_runs(chunk_ids: np.ndarray) -> list[tuple[int, int]]:
    """The [start, stop) positions of the runs of equal values of ``chunk_ids`` ((n,) int64, non-decreasing)."""
    if not len(chunk_ids):
        return []
    edges = np.flatnonzero(np.diff(chunk_ids)) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [len(chunk_ids)]])
    return [(int(a), int(b)) for a, b in zip(starts, stops, strict=True)]


def _read_runs(source: GraspDataset, runs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A map_batches function: the rows of each (start, stop) run of ``source``'s positions (``source`` arrives
    pickled without handles or cache: each Ray worker opens the dataset itself)."""
    positions = [np.arange(a, b, dtype=np.int64) for a, b in zip(runs["start"], runs["stop"], strict=True)]
    return source.gather(np.concatenate(positions))


def read_grasps(
    dataset_dir: DatasetLocation,
    split: str = "image_wise",
    part: str = "train",
    fields: Sequence[str] = DEFAULT_FIELDS,
    threshold: float | None = None,
    pose_column: int | Sequence[int] = 2,
    cache_dir: str | Path | None = None,
) -> Any:
    """``part`` of ``split`` of the merged dataset at ``dataset_dir`` (a folder or an fsspec URL) as a
    ``ray.data.Dataset`` of the rows :class:`factory.datasets.reader.GraspDataset` gives (the arguments are its own;
    ``part`` may be sliced: ``train[:10%]``). Runs on the Ray this process has joined, or starts one as
    ``ray.data`` does. The dataset's record, split and fields are checked here, before any task runs."""
    import ray

    source = GraspDataset(dataset_dir, split, part, fields, threshold, pose_column, cache_chunks=1, cache_dir=cache_dir)
    runs = chunk_runs(source.chunk_ids)
    items = [{"start": a, "stop": b} for a, b in runs]
    return ray.data.from_items(items, override_num_blocks=max(1, len(items))).map_batches(
        functools.partial(_read_runs, source), batch_size=1
    )
