"""gqcnn's tensor dataset layout: its files, field declarations and the names Dex-Net 2.0 released.

The gqcnn layout (autolab_core ``TensorDataset``; dexnet2-facts.md §5)::

    config.json                     {"datapoints_per_file": 1000, "fields": {name: {"dtype", "height"?, ...}}}
    metadata.json                   free-form; ours names the dataset version the export came from
    tensors/<field>_<NNNNN>.npz     an .npz (a zip of arr_0.npy, deflated or stored), 1000 rows (the last fewer)
    splits/<name>/train_indices.npz, val_indices.npz (sorted int64, key arr_0), metadata.json
                                    {"field_name": "index" | <label field>, "train_pct": 0.8}

A field of per-datapoint shape (H, W, C) is declared with height, width and channels, a vector (K,) with height
only, a scalar with neither. Global datapoint i is row i % 1000 of file i // 1000.
"""

from __future__ import annotations

import os
import re
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from factory.core.errors import AlreadyExists, BadInput
from factory.core.layout import EXPORT_METADATA_FILE
from factory.core.progress import progress as progress_on_stderr

CONFIG_FILE = "config.json"
METADATA_FILE = EXPORT_METADATA_FILE
TENSORS_DIR = "tensors"
DATAPOINTS_PER_FILE = 1000
# Export reads, and import writes, each field in runs of whole chunks (files) of up to this many bytes: one Zarr read
# or write costs milliseconds whatever its size (its event loop), which per 1000-row chunk of a scalar field would
# cost more than the data itself; a chunk of 1000 depth images (4 MB) is one run, not copied into a larger one.
BLOCK_BYTES = 4 << 20
# The released Dex-Net 2.0 name → ours, for the fields whose names differ (dexnet2-facts.md §5.2); export maps back.
RELEASED_NAMES = {"binary_ims_tf": "obj_masks", "object_labels": "obj_labels"}
# Our split names and the field of our dataset each groups by ("index": datapoints); an export writes the field's
# released name in the split's metadata.json, as autolab_core's split metadata names it.
SPLIT_FIELDS = {"image_wise": "index", "stable_pose_wise": "pose_labels", "object_wise": "obj_labels"}
UNITS = {"index": "datapoint", "pose_labels": "stable pose", "obj_labels": "object", "object_labels": "object"}
_SHAPE_KEYS = ("height", "width", "channels")
TENSOR_FILE = re.compile(r"^(?P<field>.+)_(?P<index>\d+)\.npz$")
NUMERIC_KINDS = "biufc"
# Field names become array names in the dataset's Zarr group: letters, digits and '_' only (every gqcnn field is so).
_FIELD_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,127}$")


def check_field_name(name: object, where: Path) -> None:
    if not isinstance(name, str) or not _FIELD_NAME.match(name):
        raise GqcnnFormatError(
            f"{where}: field name {name!r} is not allowed (letters, digits and '_', starting with a letter or '_')"
        )


REPORT_FIELDS = {"robust_ferrari_canny", "collision_free"}  # what factory.datasets.statistics needs to write the report


class GqcnnFormatError(BadInput, ValueError):
    """A gqcnn layout that cannot be read or written as asked; the message names the file and why."""


class GqcnnTargetExists(AlreadyExists, GqcnnFormatError):
    """The export or import target already exists."""


def worker_count(workers: int | None) -> int:
    return max(1, workers if workers else min(8, os.cpu_count() or 1))


def progress_bar(label: str, enabled: bool) -> Progress:
    columns = (TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    return progress_on_stderr(*columns, enabled=enabled)


def field_config(name: str, dtype: str, shape: tuple[int, ...] | list[int]) -> dict[str, Any]:
    """The config.json entry of a field with per-datapoint ``shape``: dtype, then height, width, channels."""
    if len(shape) > len(_SHAPE_KEYS):
        raise GqcnnFormatError(f"field {name!r} has per-datapoint shape {tuple(shape)}: gqcnn allows at most 3 dims")
    return {"dtype": np.dtype(dtype).name, **{k: int(d) for k, d in zip(_SHAPE_KEYS, shape, strict=False)}}


def config_shape(name: str, spec: Any, where: Path) -> tuple[np.dtype, tuple[int, ...]]:
    """(dtype, per-datapoint shape) of a config.json field entry, read as autolab_core does."""
    if not isinstance(spec, dict) or "dtype" not in spec:
        raise GqcnnFormatError(f"{where}: field {name!r} has no dtype")
    try:
        dtype = np.dtype(spec["dtype"])
    except TypeError:
        raise GqcnnFormatError(f"{where}: field {name!r} has an unknown dtype {spec['dtype']!r}") from None
    shape: list[int] = []
    for key in _SHAPE_KEYS:  # width counts only with height, channels only with both
        if key not in spec:
            break
        shape.append(int(spec[key]))
    return dtype, tuple(shape)


def export_names(fields) -> dict[str, str]:
    """Our field name → its name in an export, for every name in ``fields``: the released name where ours differs,
    unless ``fields`` also holds that released name (then both keep theirs, so that import, which renames only
    where our name is absent, gives the same fields back)."""
    released = {ours: theirs for theirs, ours in RELEASED_NAMES.items()}
    names = set(fields)
    return {n: released[n] if n in released and released[n] not in names else n for n in fields}


# How an export stores its tensor files. Every choice is a plain .npz that np.load(allow_pickle=False) reads: a zip
# holding arr_0.npy, stored ("none") or deflated at zlib level N ("deflate-N"; np.savez_compressed is deflate-6).
# "auto" deflates a field at level 1 only where a probe of its first file shows that deflate at least halves it.
DEFLATE_LEVELS = tuple(range(1, 10))
COMPRESSIONS = ("auto", "none", *(f"deflate-{n}" for n in DEFLATE_LEVELS))
# Measured on the m14 dataset (58,396 datapoints; bench/bench_export.py, CPU seconds of the whole export): "none"
# 5.23 kB per datapoint, 1.8 s; "auto" 4.18 kB, 2.2 s; "deflate-1" 3.16 kB, 7.9 s; "deflate-6" 3.13 kB, 17.4 s.
# depth_ims_tf_table (float32 with sensor noise, 79 % of the bytes) deflates only to 74 % of its size at ~30 MB/s
# per core, and hand_poses to 71 %, while obj_masks and the label fields deflate to under 5 % at over 300 MB/s:
# "auto" stores the two and deflates the rest, a third more bytes than deflate-6 for an eighth of its CPU time.
DEFAULT_COMPRESSION = "auto"
AUTO_PROBE_BYTES = 1 << 16  # the probe deflates this much of a field's first file: a sample, not the whole file
AUTO_MAX_RATIO = 0.5  # "auto" deflates a field whose probe deflates to at most this fraction of its size


def check_compression(compression: str) -> str:
    """``compression`` itself when it is one of :data:`COMPRESSIONS`, else :class:`GqcnnFormatError` naming them."""
    if compression not in COMPRESSIONS:
        raise GqcnnFormatError(f"unknown compression {compression!r}; choose one of {', '.join(COMPRESSIONS)}")
    return compression


def auto_compression(rows: np.ndarray) -> str:
    """What "auto" writes a field as, from its first file's ``rows``: "deflate-1" where deflating the first
    :data:`AUTO_PROBE_BYTES` bytes gives at most :data:`AUTO_MAX_RATIO` of them, else "none". Deterministic: the same
    rows give the same choice."""
    sample = np.ascontiguousarray(rows).reshape(-1).view(np.uint8)[:AUTO_PROBE_BYTES]
    if not len(sample):
        return "none"
    return "deflate-1" if len(zlib.compress(sample.data, 1)) <= AUTO_MAX_RATIO * len(sample) else "none"


def save_npz(path: Path, array: np.ndarray, compression: str = "deflate-6") -> None:
    """Write ``array`` as ``path``, an .npz holding it as arr_0 (what np.savez_compressed writes at "deflate-6"),
    stored ("none") or deflated at a level ("deflate-N"); "auto" is resolved per field by :func:`auto_compression`
    before this. zlib and the zip CRC release the GIL, so files can be written on several threads at once."""
    if compression == "none":
        method, level = zipfile.ZIP_STORED, None
    elif compression.startswith("deflate-") and compression in COMPRESSIONS:
        method, level = zipfile.ZIP_DEFLATED, int(compression.removeprefix("deflate-"))
    else:
        raise GqcnnFormatError(f"{path}: compression {compression!r} cannot be written (resolve 'auto' first)")
    a = np.ascontiguousarray(array)
    if a.dtype.hasobject:
        raise GqcnnFormatError(f"{path}: {a.dtype} arrays cannot be written without pickles")
    with zipfile.ZipFile(path, "w", compression=method, compresslevel=level, allowZip64=True) as z:
        # force_zip64 as numpy writes it: the entry's size is unknown until it is written.
        with z.open("arr_0.npy", "w", force_zip64=True) as f:
            # The .npy header, then the array's own buffer: np.lib.format.write_array would copy it first.
            np.lib.format.write_array_header_1_0(f, np.lib.format.header_data_from_array_1_0(a))
            f.write(a.reshape(-1).view(np.uint8).data)
