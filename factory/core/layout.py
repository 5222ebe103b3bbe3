"""Every file and folder name of a job output and of a dataset folder, and the paths built from them.

A job output (``factory run``)::

    job.json  plan.json  ledger.json  .lock.json
    objects/<object id>.npz  objects/<object id>.json      an object's record and its manifest
    shards/<shard id>.zarr | .h5   shards/.tmp/            committed shards; writers' temporaries
    manifests/<shard id>.json                              a shard's manifest, written last

A dataset folder (``factory merge`` / ``import``)::

    dataset.json  checksums.json  data.zarr | data.h5  splits/  manifests/  stats.json  README.md  plots/  gallery.png
"""

from __future__ import annotations

import re

# -- a job output ------------------------------------------------------------------------------------------------

JOB_FILE = "job.json"
PLAN_FILE = "plan.json"
LEDGER_FILE = "ledger.json"
LOCK_FILE = ".lock.json"
OBJECTS_DIR = "objects"
SHARD_DIR = "shards"
TMP_DIR = f"{SHARD_DIR}/.tmp"
MANIFEST_DIR = "manifests"
FORMATS = {"zarr": ".zarr", "hdf5": ".h5"}

# -- an export (``factory export``: gqcnn's layout, Parquet) ----------------------------------------------------------

EXPORT_METADATA_FILE = "metadata.json"  # what the export came from; written last: an export without it is incomplete

_SHARD_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$")


def record_paths(object_id: str) -> tuple[str, str]:
    """(arrays, manifest) paths of an object's record, relative to the output root."""
    return f"{OBJECTS_DIR}/{object_id}.npz", f"{OBJECTS_DIR}/{object_id}.json"


def shard_extension(fmt: str) -> str:
    """'.zarr' or '.h5'; ValueError for any other format."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown shard format {fmt!r}; use one of {', '.join(FORMATS)}")
    return FORMATS[fmt]


def shard_path(shard_id: str, fmt: str) -> str:
    """The path of a shard relative to the output root: ``shards/<shard_id>.zarr`` or ``shards/<shard_id>.h5``."""
    if not _SHARD_ID.match(shard_id):
        raise ValueError(f"invalid shard id {shard_id!r}: letters, digits, '.', '_' and '-', starting alphanumeric")
    return f"{SHARD_DIR}/{shard_id}{shard_extension(fmt)}"


def manifest_path(shard: str) -> str:
    """Where a shard's manifest lives, relative to the output root."""
    return f"{MANIFEST_DIR}/{shard}.json"


# -- a dataset folder --------------------------------------------------------------------------------------------

DATASET_FILE = "dataset.json"
CHECKSUMS_FILE = "checksums.json"
ZARR_DATA = "data.zarr"
DATASET_SHARDS = "shards"  # inside data.zarr, in the shard layout (factory.datasets.shard_layout)
HDF5_DATA = "data.h5"
SPLITS_DIR = "splits"
STATS_FILE = "stats.json"
CARD_FILE = "README.md"
PLOTS_DIR = "plots"
GALLERY_FILE = "gallery.png"
