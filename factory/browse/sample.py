"""What the browser shows of a dataset's datapoints and objects: a seeded sample, never every datapoint.

A dataset of millions of datapoints cannot go into a page. The gallery holds ``count`` datapoints drawn uniformly
without replacement with a fixed seed (so the same dataset version gives the same page); the objects are the first
few of each family in id order, each with every stable pose it was rendered in.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from factory.core.errors import CorruptDataError
from factory.datasets.dataset import Dataset
from factory.datasets.report.gallery import IMAGE_FIELD, rows_at
from factory.datasets.statistics import (
    COLLISION_FIELD,
    EPSILON_FIELD,
    NO_FAMILY,
    object_keys,
    positive_labels,
    shard_rows,
)
from factory.planning.benchmark import BenchmarkObject

SAMPLE_SEED = 0
DEFAULT_SAMPLE = 600
DEFAULT_OBJECTS_PER_FAMILY = 4
POSE_FIELD = "hand_poses"
GRIPPER_DEPTH_COLUMN = 2  # hand_poses column 2: the gripper depth the GQ-CNN takes beside the image


@dataclass(frozen=True)
class GraspSample:
    """The gallery's datapoints, in dataset order.

    indices : (n,) int64 global datapoint indices, sorted
    images : (n, H, W) float32 grasp images (``depth_ims_tf_table``), metres
    epsilon : (n,) robust Ferrari–Canny ε at the stored dtype
    positive : (n,) bool, ε > the threshold (:func:`positive_labels`)
    collision_free : (n,) bool
    gripper_depth : (n,) float32, metres (hand_poses column 2)
    object_ids, families : per datapoint, from the shard rows (families without one are :data:`NO_FAMILY`)
    pose_indices : per datapoint, the stable pose's index in its object (None for an import's rows)
    """

    indices: np.ndarray
    images: np.ndarray
    epsilon: np.ndarray
    positive: np.ndarray
    collision_free: np.ndarray
    gripper_depth: np.ndarray
    object_ids: tuple[str, ...]
    families: tuple[str, ...]
    pose_indices: tuple[int | None, ...]

    def __len__(self) -> int:
        return len(self.indices)


def sample_indices(num_datapoints: int, count: int, seed: int = SAMPLE_SEED) -> np.ndarray:
    """(min(count, num_datapoints),) sorted int64 indices drawn uniformly without replacement from
    [0, num_datapoints) with ``seed``."""
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(num_datapoints, size=min(count, num_datapoints), replace=False)).astype(np.int64)


def sample_grasps(ds: Dataset, threshold: float, count: int = DEFAULT_SAMPLE, seed: int = SAMPLE_SEED) -> GraspSample:
    """The gallery's sample of ``ds`` (see the module docstring); reads only the chunks that hold a sampled row."""
    indices = sample_indices(ds.num_datapoints, count, seed)
    rows = shard_rows(ds)
    starts = np.array([r.start for r in rows], dtype=np.int64)
    owner = [rows[k] for k in np.searchsorted(starts, indices, side="right") - 1] if rows else []
    images = rows_at(ds, IMAGE_FIELD, indices)
    epsilon = rows_at(ds, EPSILON_FIELD, indices).reshape(-1)
    return GraspSample(
        indices=indices,
        images=images.reshape(images.shape[0], images.shape[1], images.shape[2]),
        epsilon=epsilon,
        positive=positive_labels(epsilon, threshold),
        collision_free=rows_at(ds, COLLISION_FIELD, indices).reshape(-1) != 0,
        gripper_depth=rows_at(ds, POSE_FIELD, indices)[:, GRIPPER_DEPTH_COLUMN].astype(np.float32),
        object_ids=tuple(r.object_id for r in owner),
        families=tuple(r.family or NO_FAMILY for r in owner),
        pose_indices=tuple(r.pose_index for r in owner),
    )


def chosen_objects(ds: Dataset, per_family: int = DEFAULT_OBJECTS_PER_FAMILY) -> list[str]:
    """The object ids the page shows: the first ``per_family`` of each family, in id order."""
    by_family: dict[str, list[str]] = {}
    for row in shard_rows(ds):
        ids = by_family.setdefault(row.family or NO_FAMILY, [])
        if row.object_id not in ids:
            ids.append(row.object_id)
    return sorted(oid for ids in by_family.values() for oid in sorted(ids)[:per_family])


def load_objects(
    ds: Dataset, loaders: dict[str, Callable[[], BenchmarkObject]], object_ids: list[str], where: str
) -> dict[str, BenchmarkObject]:
    """The objects ``object_ids`` from a job output's records (``loaders``, as
    :func:`factory.planning.benchmark.job_output_objects` gives them, at ``where``), each checked to be the object the
    dataset holds: its prepared mesh's content hash must be the one the dataset's shard manifests record.
    :class:`CorruptDataError` naming both sides otherwise, or when the job output lacks one of them."""
    keys = object_keys(ds)
    found = {}
    for object_id in object_ids:
        if object_id not in loaders:
            raise CorruptDataError(f"{where}: no object record {object_id!r}, which {ds.uri} holds")
        obj = loaders[object_id]()
        expected = keys.get(object_id, "")
        if expected.startswith("sha256:") and expected != f"sha256:{obj.content_hash}":
            raise CorruptDataError(
                f"{where}: object {object_id} has content hash {obj.content_hash[:16]}…, but {ds.uri} records "
                f"{expected.removeprefix('sha256:')[:16]}… for it (not the job this dataset was merged from?)"
            )
        found[object_id] = obj
    return found
