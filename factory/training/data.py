"""What training reads from a dataset: labels, the normalisation statistics, the noise model, object families.

Everything is read in whole chunks (``Dataset.blocks`` or chunk reads), never a full copy of the images: a
6.7 M-datapoint dataset is scanned with one chunk in memory at a time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from factory.core.spec import NoiseSpec
from factory.core.spec_files import SpecError
from factory.datasets.dataset import Dataset, DatasetError
from factory.datasets.reader import DEFAULT_FIELDS
from factory.datasets.statistics import object_keys, shard_rows, shard_table

IMAGE_FIELD, POSE_FIELD, QUALITY_FIELD = DEFAULT_FIELDS
POSE_COLUMN = 2  # hand_poses column 2: the gripper depth, metres (Dex-Net 2.0's pose input)


class TrainingDataError(DatasetError):
    """A dataset or split that cannot be trained or evaluated on; the message names it and why."""


class EmptyPart(TrainingDataError):
    """A split part with nothing to learn or score: no training datapoints, one class only, no validation
    datapoints (what a job that has committed too little yet gives)."""


@dataclass(frozen=True)
class SplitData:
    """A split's parts with their labels: positions into the merged arrays (sorted) and 0/1 labels."""

    train: np.ndarray  # (n_train,) int64
    val: np.ndarray  # (n_val,) int64
    train_labels: np.ndarray  # (n_train,) int64
    val_labels: np.ndarray  # (n_val,) int64
    threshold: float


def labels_of(ds: Dataset, threshold: float) -> np.ndarray:
    """Labels (N,) int64 of every datapoint: robust ε > δ at the stored precision (as the reader and stats)."""
    eps = ds.read(QUALITY_FIELD)
    if not np.isfinite(eps).all():
        raise TrainingDataError(f"{ds.uri}: {QUALITY_FIELD} holds NaN or infinite values")
    return (eps > eps.dtype.type(threshold)).astype(np.int64)


def load_split(
    ds: Dataset, split: str, *, require_train: bool = True, exclude_families: Sequence[str] = ()
) -> SplitData:
    """The split's train and val parts and labels, without the datapoints of ``exclude_families`` (each must be
    in the dataset), refused when a part needed is empty or single-class."""
    for name in (IMAGE_FIELD, POSE_FIELD, QUALITY_FIELD):
        if name not in ds.fields:
            raise TrainingDataError(f"{ds.uri}: no field {name!r}, needed for training")
    train, val = ds.split(split)
    if exclude_families:
        families = row_families(ds)
        present = sorted(set(families)) if families is not None else []
        unknown = sorted(set(exclude_families) - set(present))
        if unknown:
            raise TrainingDataError(
                f"{ds.uri}: cannot exclude families {', '.join(unknown)}: not in the dataset "
                f"(its families: {', '.join(present) or 'none recorded'})"
            )
        assert families is not None  # every excluded family was found in it
        kept = ~np.isin(families, list(exclude_families))
        train, val = train[kept[train]], val[kept[val]]
    threshold = ds.label_threshold
    labels = labels_of(ds, threshold)
    data = SplitData(train, val, labels[train], labels[val], threshold)
    if require_train:
        if not len(train):
            raise EmptyPart(f"{ds.uri}: split {split!r} has no training datapoints")
        if len(np.unique(data.train_labels)) < 2:
            only = "positive" if data.train_labels[0] else "negative"
            raise EmptyPart(
                f"{ds.uri}: the training part of split {split!r} is single-class (all {len(train):,} {only} at "
                f"δ = {threshold}); a classifier cannot be trained on it"
            )
    if not len(val):
        raise EmptyPart(f"{ds.uri}: split {split!r} has no validation datapoints")
    return data


def sample_chunks(indices: np.ndarray, chunk: int, limit: int | None, rng: np.random.Generator) -> np.ndarray:
    """``indices`` (sorted, int64), or when ``limit`` is below their count, those of whole randomly chosen chunks
    (in random order, until at least ``limit`` are taken), returned sorted."""
    if limit is None or limit >= len(indices):
        return indices
    chunks = indices // chunk
    ids, counts = np.unique(chunks, return_counts=True)
    order = rng.permutation(len(ids))
    taken = order[: int(np.searchsorted(np.cumsum(counts[order]), limit)) + 1]
    return indices[np.isin(chunks, ids[taken])]


def normalization(ds: Dataset, indices: np.ndarray) -> dict[str, Any]:
    """Image mean/std (one scalar each, over every pixel) and gripper-depth mean/std of the datapoints ``indices``.

    gqcnn ``_compute_data_metrics``: the image statistics over all pixels of the training datapoints; the pose
    statistics per column of ``hand_poses`` with a zero std replaced by 1, then the depth column taken. Computed
    chunk by chunk in float64 (sums of x and x², so the result does not depend on the chunking beyond rounding).

    Returns ``{"im_mean", "im_std" (metres), "pose_mean", "pose_std" (lists of one value, metres), "count"}``.
    """
    if not len(indices):
        raise TrainingDataError(f"{ds.uri}: no datapoints to compute normalisation statistics from")
    n_pix = int(np.prod(ds.fields[IMAGE_FIELD]["shape"]))
    sums = np.zeros(2)
    pose_sums = np.zeros((2, 1))
    chunks = indices // ds.chunk
    for c in np.unique(chunks):
        rows = indices[chunks == c] - c * ds.chunk
        start = int(c) * ds.chunk
        stop = min(start + ds.chunk, ds.num_datapoints)
        images = ds.read(IMAGE_FIELD, start, stop)[rows].astype(np.float64)
        poses = ds.read(POSE_FIELD, start, stop)[rows][:, [POSE_COLUMN]].astype(np.float64)
        sums += (images.sum(), np.square(images).sum())
        pose_sums += np.stack([poses.sum(axis=0), np.square(poses).sum(axis=0)])
    n = len(indices)
    im_mean = sums[0] / (n * n_pix)
    im_var = max(sums[1] / (n * n_pix) - im_mean**2, 0.0)
    pose_mean = pose_sums[0] / n
    pose_std = np.sqrt(np.maximum(pose_sums[1] / n - pose_mean**2, 0.0))
    pose_std[pose_std == 0] = 1.0
    im_std = float(np.sqrt(im_var)) or 1.0
    if not all(np.isfinite([im_mean, im_std, *pose_mean, *pose_std])):
        raise TrainingDataError(f"{ds.uri}: {IMAGE_FIELD} or {POSE_FIELD} holds NaN or infinite values")
    return {
        "im_mean": float(im_mean),
        "im_std": im_std,
        "pose_mean": [float(v) for v in pose_mean],
        "pose_std": [float(v) for v in pose_std],
        "count": n,
    }


def dataset_noise(ds: Dataset) -> tuple[NoiseSpec, bool]:
    """The noise section of the job that made ``ds`` (Dex-Net defaults when it has none) and whether that job
    already applied it to the stored images (``at_generation``)."""
    config = ds.meta.get("config")
    section = config.get("noise") if isinstance(config, dict) else None
    if section is None:
        return NoiseSpec(), False
    try:
        spec = NoiseSpec.model_validate(section)
    except ValueError as exc:
        raise SpecError(f"{ds.uri}/dataset.json", [f"config.noise: {exc}"]) from None
    return spec, spec.at_generation


def training_noise(ds: Dataset, noise: bool, override: NoiseSpec | None) -> NoiseSpec | None:
    """The noise model training adds: the override, else the dataset job's, and none when the images were
    already made noisy at generation (Dex-Net added noise once, at training) or ``noise`` is off."""
    if not noise:
        return None
    if override is not None:
        return override
    spec, at_generation = dataset_noise(ds)
    return None if at_generation else spec


def images_noise(ds: Dataset, added: NoiseSpec | None) -> dict[str, Any]:
    """What noise the images a run trains on carry (train.json's ``images_noise``): the model (JSON, or None for
    clean images) and where it was added (``generation``: the dataset's job made its images noisy; ``training``:
    ``added``, from :func:`training_noise`; None). A benchmark renders its scenes with the same."""
    spec, at_generation = dataset_noise(ds)
    if at_generation:
        return {"model": spec.model_dump(mode="json"), "added": "generation"}
    if added is not None:
        return {"model": added.model_dump(mode="json"), "added": "training"}
    return {"model": None, "added": None}


def row_families(ds: Dataset) -> np.ndarray | None:
    """The object family of every datapoint (N,) object array, from the shard table; None when no row has one."""
    shards = shard_table(ds)
    if not any(s.get("family") for s in shards):
        return None
    families = np.empty(ds.num_datapoints, dtype=object)
    for s in shards:
        families[int(s["start"]) : int(s["start"]) + int(s["count"])] = s.get("family") or "(none)"
    return families


def row_object_keys(ds: Dataset) -> np.ndarray:
    """Which object every datapoint shows, (N,) object array of keys that name the same object in any dataset: its
    prepared mesh's content hash (``sha256:…``, from the first shard manifest of the object), or ``id:<object_id>``
    where no manifest records one (:func:`factory.datasets.statistics.object_keys`)."""
    keys = np.empty(ds.num_datapoints, dtype=object)
    known = object_keys(ds)
    for row in shard_rows(ds):
        keys[row.start : row.start + row.count] = known[row.object_id]
    return keys


def unseen_positions(keys: np.ndarray, rows: np.ndarray, seen: Sequence[str] | set[str]) -> np.ndarray:
    """Positions (k,) int64 into ``rows`` (datapoint indices) of the datapoints whose object key (``keys``, (N,)
    from :func:`row_object_keys`) is not in ``seen``: the datapoints of objects a model never saw in training."""
    return np.flatnonzero(~np.isin(keys[rows], list(seen))).astype(np.int64)
