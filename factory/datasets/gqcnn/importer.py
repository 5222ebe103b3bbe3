"""`factory import`: a gqcnn tensor dataset (or the flat 2017 layout) read into a dataset folder
(:mod:`factory.datasets.gqcnn.layout`).

Import also reads the June-2017 flat layout: ``<field>_<NNNNN>.npz`` directly in the folder, no config.json; a
field is the file name up to its last "_", the number of datapoints per file is the first file's row count. The
released names are mapped to ours (``binary_ims_tf`` → ``obj_masks``, ``object_labels`` → ``obj_labels``) unless
the source also has our name, so our own exports import under our names again, and so do our older exports,
which wrote ``obj_masks`` and ``obj_labels``; other fields keep their names, dtypes and shapes (e.g. 6-column
``hand_poses``).
With a config.json, only the fields it declares are read (other files in ``tensors/`` are ignored, as
autolab_core ignores them), and every file must match its declared dtype and shape.
Fields the source lacks (often ``grasp_ids``, ``camera_intrs``, ``camera_poses``) are simply absent from the
dataset. The imported dataset is a Zarr dataset folder as ``factory merge`` writes it, with one chunk per source
file; ``config: null``; a version id that hashes its arrays' block checksums and its splits; an empty
``manifests/``; and one pseudo-shard row (``"pseudo": true``, no manifest) per run of equal (object, stable pose)
labels, so that the statistics and the card, which work on shard row ranges, work on imported data too. The
stats report and card are written as merge writes them when ``robust_ferrari_canny`` and ``collision_free``
exist. An export records object ids, families and pose indices in its metadata.json, and an import reads them.
Splits are imported when the source has a ``splits/`` folder; otherwise the seeded 80/20 splits of ``merge`` are
made, each only where its grouping field exists (``stable_pose_wise`` needs ``pose_labels``, ``object_wise``
needs ``obj_labels``).

Nothing is unpickled: every ``np.load`` has ``allow_pickle=False``, and object arrays are refused from their
header. Both directions build the target under a temporary name and rename it into place when complete.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from factory.core.formats import (
    DATASET_FORMAT,
    DamagedRecord,
    DatasetRecord,
    ExportMetadata,
    FieldInfo,
    ImportSource,
    ShardRow,
    StorageInfo,
    dump,
    read_file,
)
from factory.core.hashing import canonical_json, sha256_hex
from factory.core.layout import SPLITS_DIR, ZARR_DATA
from factory.core.npy_files import read_npy_header
from factory.core.storage import OutputStore
from factory.datasets.dataset import DatasetLocation, as_target, dataset_store
from factory.datasets.dataset_builder import DatasetBuilder, check_new_target, target_building
from factory.datasets.gqcnn.layout import (
    BLOCK_BYTES,
    CONFIG_FILE,
    METADATA_FILE,
    NUMERIC_KINDS,
    RELEASED_NAMES,
    REPORT_FIELDS,
    SPLIT_FIELDS,
    TENSOR_FILE,
    TENSORS_DIR,
    UNITS,
    GqcnnFormatError,
    GqcnnTargetExists,
    check_field_name,
    config_shape,
    progress_bar,
    worker_count,
)


@dataclass(frozen=True)
class _Layout:
    """A scanned gqcnn folder: source field name → its files in index order, and what config.json declares."""

    root: Path
    kind: str  # "tensor" (config.json + tensors/) or "legacy" (flat, no config.json)
    files: dict[str, list[Path]]
    declared: dict[str, tuple[np.dtype, tuple[int, ...]]]
    datapoints_per_file: int | None


def _scan(src: Path) -> _Layout:
    if not src.is_dir():
        raise GqcnnFormatError(f"{src}: not a folder")
    config_path = src / CONFIG_FILE
    if config_path.is_file():
        try:
            config = json.loads(config_path.read_text())
        except ValueError as exc:
            raise GqcnnFormatError(f"{config_path}: unreadable ({exc})") from None
        if not isinstance(config, dict) or not isinstance(config.get("fields"), dict) or not config["fields"]:
            raise GqcnnFormatError(f'{config_path}: no "fields" mapping')
        per_file = config.get("datapoints_per_file")
        if not isinstance(per_file, int) or per_file < 1:
            raise GqcnnFormatError(f"{config_path}: datapoints_per_file must be a positive integer, got {per_file!r}")
        tensors = src / TENSORS_DIR
        if not tensors.is_dir():
            raise GqcnnFormatError(f"{src}: has {CONFIG_FILE} but no {TENSORS_DIR}/ folder")
        found = _tensor_files(tensors, src)
        for name in config["fields"]:
            check_field_name(name, config_path)
        declared = {name: config_shape(name, spec, config_path) for name, spec in config["fields"].items()}
        for name in declared:
            if name not in found:
                raise GqcnnFormatError(f"{config_path}: declares field {name!r}, but {tensors} has no {name}_*.npz")
        return _Layout(src, "tensor", _ordered(tensors, {k: found[k] for k in declared}), declared, per_file)
    found = _tensor_files(src, src)
    for name, files in found.items():
        check_field_name(name, next(iter(files.values()))[1])
    if not found:
        raise GqcnnFormatError(
            f"{src}: not a gqcnn dataset (no {CONFIG_FILE} with {TENSORS_DIR}/, and no <field>_NNNNN.npz files)"
        )
    return _Layout(src, "legacy", _ordered(src, found), {}, None)


def _tensor_files(folder: Path, root: Path) -> dict[str, dict[int, tuple[str, Path]]]:
    """field → {file index: (digits, path)} of the ``<field>_<digits>.npz`` files in ``folder``; refuses one that
    resolves outside the source folder ``root`` (a symlink out of it), as the mesh loader does."""
    found: dict[str, dict[int, tuple[str, Path]]] = {}
    inside = root.resolve()
    for path in sorted(folder.iterdir()):
        match = TENSOR_FILE.match(path.name)
        if match and not path.resolve().is_relative_to(inside):
            raise GqcnnFormatError(f"{path} resolves to {path.resolve()}, outside the source folder {inside}")
        if match and path.is_file():
            digits = match["index"]
            found.setdefault(match["field"], {})[int(digits)] = (digits, path)
    return found


def _ordered(folder: Path, found: dict[str, dict[int, tuple[str, Path]]]) -> dict[str, list[Path]]:
    """Files of every field as a list by index; refuses gaps, unequal file counts and mixed digit counts."""
    first = min((digits, path) for by_index in found.values() for digits, path in by_index.values())[1]
    match = TENSOR_FILE.match(first.name)
    assert match is not None  # every file in ``found`` was found by this pattern
    width = len(match["index"])  # the number of digits, from the first file
    count = max(len(by_index) for by_index in found.values())
    out = {}
    for name, by_index in sorted(found.items()):
        for index, (digits, path) in sorted(by_index.items()):
            if len(digits) != width:
                raise GqcnnFormatError(f"{path}: file number has {len(digits)} digits, {first.name} has {width}")
            if index >= count:
                raise GqcnnFormatError(f"{path}: file number {index} is past the last file ({count - 1})")
        for index in range(count):
            if index not in by_index:
                raise GqcnnFormatError(
                    f"{folder / f'{name}_{index:0{width}d}.npz'}: missing ({name} has {len(by_index)} of {count} "
                    "files; every field needs one file per file number)"
                )
        out[name] = [by_index[i][1] for i in range(count)]
    return out


def _npz_header(path: Path) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) of ``arr_0`` in an npz file from its header: nothing is decompressed or unpickled."""
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if "arr_0.npy" not in names:
                keys = ", ".join(n.removesuffix(".npy") for n in names) or "none"
                raise GqcnnFormatError(f"{path}: no array under key arr_0 (keys: {keys})")
            with z.open("arr_0.npy") as f:
                shape, dtype = read_npy_header(f)
    except GqcnnFormatError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise GqcnnFormatError(f"{path}: not a readable npz file ({exc})") from None
    if dtype.hasobject or dtype.kind not in NUMERIC_KINDS or dtype.fields is not None:
        raise GqcnnFormatError(f"{path}: arr_0 has dtype {dtype}; only numeric arrays are read (no pickles)")
    if not shape:
        raise GqcnnFormatError(f"{path}: arr_0 is a 0-d array; expected one row per datapoint")
    return tuple(shape), dtype


@dataclass
class _Field:
    source: str
    name: str
    dtype: np.dtype
    shape: tuple[int, ...]
    files: list[Path]


def file_budget() -> int:
    """Bytes one tensor file may decompress to: a quarter of the memory available now, at most 2 GiB (import holds a
    few files at once, one per copying thread)."""
    try:
        available = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        available = 8 << 30
    return int(min(2 << 30, available // 4))


def _check_budget(path: Path, shape: tuple[int, ...], dtype: np.dtype, budget: int) -> None:
    """Refuse a file whose header declares more than ``budget`` bytes (a decompression bomb, or a wrong shape)."""
    declared = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    if declared > budget:
        raise GqcnnFormatError(
            f"{path}: arr_0 declares {dtype} {shape}, {declared / 2**30:.2f} GiB uncompressed, from a "
            f"{path.stat().st_size / 2**20:.1f} MiB file; more than the {budget / 2**30:.2f} GiB a tensor file may "
            "take in memory here (a damaged or hostile header?)"
        )


def _validate(layout: _Layout) -> tuple[list[_Field], list[int], int]:
    """The fields (renamed), the row count of every file number and the datapoints per file; refuses
    inconsistent dtypes, shapes and row counts, and files that would decompress past :func:`file_budget`, naming
    the file."""
    headers = {name: [_npz_header(p) for p in paths] for name, paths in layout.files.items()}
    budget = file_budget()
    for name, paths in layout.files.items():
        for (shape, dtype), path in zip(headers[name], paths, strict=True):
            _check_budget(path, shape, dtype, budget)
    fields = []
    for name, paths in layout.files.items():
        (shape0, dtype0), path0 = headers[name][0], paths[0]
        want = layout.declared.get(name)
        if want is not None and (want[0].newbyteorder("=") != dtype0.newbyteorder("=") or want[1] != shape0[1:]):
            raise GqcnnFormatError(
                f"{path0}: arr_0 is {dtype0} with rows of shape {shape0[1:]}, but {CONFIG_FILE} declares {name} as "
                f"{want[0]} {want[1]}"
            )
        for (shape, dtype), path in zip(headers[name], paths, strict=True):
            if dtype != dtype0 or shape[1:] != shape0[1:]:
                raise GqcnnFormatError(
                    f"{path}: arr_0 is {dtype} with rows of shape {shape[1:]}, but {path0.name} has {dtype0} "
                    f"{shape0[1:]} (every file of a field must agree)"
                )
        fields.append(_Field(name, name, dtype0.newbyteorder("="), shape0[1:], paths))
    names = {f.source for f in fields}
    for f in fields:  # released names → ours, unless the source also has our name
        if f.source in RELEASED_NAMES and RELEASED_NAMES[f.source] not in names:
            f.name = RELEASED_NAMES[f.source]
    reference = fields[0]
    rows = [shape[0] for shape, _ in headers[reference.source]]
    for f in fields[1:]:
        for i, ((shape, _), path) in enumerate(zip(headers[f.source], f.files, strict=True)):
            if shape[0] != rows[i]:
                raise GqcnnFormatError(
                    f"{path}: {shape[0]} rows, but {reference.files[i].name} has {rows[i]} (the files of every field "
                    "with the same number must hold the same datapoints)"
                )
    per_file = layout.datapoints_per_file or rows[0]
    for i, n in enumerate(rows):
        last = i == len(rows) - 1
        if n == 0 or n > per_file or (not last and n != per_file):
            want_rows = f"1 to {per_file}" if last else str(per_file)
            raise GqcnnFormatError(
                f"{reference.files[i]}: {n} rows; expected {want_rows} ({per_file} datapoints per file, the last "
                "file may hold fewer)"
            )
    return sorted(fields, key=lambda f: f.name), rows, per_file


def import_gqcnn(
    src_dir: DatasetLocation,
    dataset_dir: DatasetLocation,
    progress: bool = True,
    seed: int = 0,
    train_pct: float = 0.8,
    workers: int | None = None,
    report: bool = True,
) -> Path | str:
    """Read a gqcnn tensor dataset (or the flat legacy layout) at ``src_dir`` into a new Zarr dataset
    ``dataset_dir`` (which must not exist). Either may be an fsspec URL: a remote source is first copied into a
    local temporary folder; a remote target is refused before anything is written if it holds anything or cannot
    be written. ``seed`` and ``train_pct`` make the splits when the source has none.
    With ``report``, the stats report and dataset card are written as ``merge`` writes them (when the dataset has
    the label fields they need). Raises :class:`GqcnnFormatError` naming the offending file; writes nothing
    unless everything checks out. Returns the dataset's location (a ``Path``, or the URL).
    """
    target = as_target(dataset_dir)
    if isinstance(target, Path) and target.exists():
        raise GqcnnTargetExists(f"{target} already exists; datasets are never overwritten (choose a new folder)")
    if isinstance(target, str):
        check_new_target(target, exists=GqcnnTargetExists)
    with local_copy(src_dir) as (src, where):
        return _import(src, where, target, progress, seed, train_pct, workers, report)


def _import(
    src: Path,
    where: str,
    target: Path | str,
    progress: bool,
    seed: int,
    train_pct: float,
    workers: int | None,
    report: bool,
) -> Path | str:
    """:func:`import_gqcnn` from the local folder ``src``, which came from ``where`` (a path or a URL)."""
    layout = _scan(src)
    fields, rows, per_file = _validate(layout)
    total = int(sum(rows))
    renamed = {f.source: f.name for f in fields if f.source != f.name}
    source_splits = _read_splits(src, total, renamed)
    by_name = {f.name: f for f in fields}
    # The label fields first (4 bytes a datapoint): their runs are the pseudo-shards, digested as the data is copied.
    obj, pose = (_read_field(by_name[n], rows) if n in by_name else None for n in ("obj_labels", "pose_labels"))
    for f, labels in ((by_name.get("obj_labels"), obj), (by_name.get("pose_labels"), pose)):
        if f is not None and labels is not None:
            _check_labels(f, labels, rows)
    runs = _RunDigests(obj, pose, total)
    with target_building(target, "factory import"), DatasetBuilder(target, DATASET_FORMAT) as builder:
        checksums = _write_arrays(builder, fields, rows, per_file, progress, workers, runs)
        if source_splits is not None:
            splits = {
                name: builder.store_split(name, train, val, **info)
                for name, (train, val, info) in source_splits.items()
            }
        else:
            splits = builder.seeded_splits(seed, train_pct, total, obj, pose, field_names=SPLIT_FIELDS)
        builder.write_manifests(())
        split_sums = {name: [builder.digest(a) for a in _stored_split(builder.store, name)] for name in sorted(splits)}
        field_meta = {f.name: FieldInfo(dtype=f.dtype.name, shape=f.shape) for f in fields}
        content = {"fields": {k: dump(v) for k, v in field_meta.items()}, "blocks": checksums, "splits": split_sums}
        exported = _export_metadata(src)
        exported_from = dump(exported.exported_from) if exported is not None else None
        record = DatasetRecord(
            format_version=DATASET_FORMAT,
            version_id=sha256_hex(canonical_json(content))[:16],
            name=where.rstrip("/").rsplit("/", 1)[-1],
            source=ImportSource(
                format="gqcnn",
                path=where,
                layout=layout.kind,
                renamed=renamed,
                split_seed=None if source_splits is not None else seed,
                exported_from=exported_from,
            ),
            parent_version=exported.exported_from.version_id if exported is not None else None,
            config=None,
            num_datapoints=total,
            fields=field_meta,
            storage=StorageInfo(format="zarr", path=ZARR_DATA, chunk=per_file, virtual=False),
            shards=tuple(_pseudo_shards(runs, obj, pose, exported)),
            splits=splits,
            missing=(),
            quarantined=(),
            imported_with=_provenance(),
        )
        return builder.finish(record, checksums, report=report and REPORT_FIELDS <= set(field_meta))


class _RunDigests:
    """The runs of equal (obj_labels, pose_labels) of a dataset of ``total`` datapoints (one run when it has neither
    label), and the digest of every field's rows in each run (as a shard manifest's ``arrays`` holds them),
    computed from each field's rows fed in order by :meth:`feed`."""

    def __init__(self, obj: np.ndarray | None, pose: np.ndarray | None, total: int) -> None:
        change = np.zeros(total, dtype=bool)
        change[0] = True
        for labels in (obj, pose):
            if labels is not None:
                change[1:] |= labels[1:] != labels[:-1]
        self.starts = np.flatnonzero(change)
        self.stops = np.append(self.starts[1:], total)
        self.hashes: list[dict[str, str]] = [{} for _ in self.starts]
        self._state: dict[str, tuple[int, list[np.ndarray]]] = {}  # field → (its current run, its rows so far)

    def feed(self, name: str, start: int, block: np.ndarray) -> None:
        """Rows [start, start + len(block)) of field ``name``, which continue the rows fed before (a run may span
        blocks)."""
        from factory.core.hashing import array_digest

        run, parts = self._state.get(name, (0, []))
        at, end = start, start + len(block)
        while at < end:
            take = min(int(self.stops[run]), end) - at
            parts.append(block[at - start : at - start + take])
            at += take
            if at == self.stops[run]:
                self.hashes[run][name] = array_digest(np.concatenate(parts) if len(parts) > 1 else parts[0])
                run, parts = run + 1, []
        self._state[name] = (run, parts)


def _pseudo_shards(
    runs: _RunDigests, obj: np.ndarray | None, pose: np.ndarray | None, hints: ExportMetadata | None
) -> list[ShardRow]:
    """One shard row per run of equal (obj_labels, pose_labels), in the shape merge writes, so that row-range
    tools (stats, the card) work: the layout records no shards, so these rows have no manifests (``pseudo``).

    ``arrays`` holds the digest of each field's rows in the run (as a shard manifest would); object ids,
    families and pose indices come from the source's metadata.json when an export of ours wrote it, else
    the object id is ``label-<obj_labels>`` and the family and pose index are null.
    """
    objects = hints.objects if hints is not None else {}
    poses = hints.poses if hints is not None else {}
    rows = []
    for i, (start, stop) in enumerate(zip(runs.starts.tolist(), runs.stops.tolist(), strict=True)):
        label = None if obj is None else int(obj[start])
        pose_label = i if pose is None else int(pose[start])
        known = objects.get(str(label))
        fallback = f"label-{label}" if label is not None else "unknown"
        rows.append(
            ShardRow(
                shard_id=f"gqcnn-{i:06d}",
                pseudo=True,
                object_id=(known.object_id if known else None) or fallback,
                object_label=label,
                family=known.family if known else None,
                pose_index=poses.get(str(pose_label)),
                pose_label=pose_label,
                start=start,
                count=stop - start,
                arrays=runs.hashes[i],
            )
        )
    return rows


def _stored_split(work: OutputStore, name: str) -> tuple[np.ndarray, np.ndarray]:
    folder = f"{SPLITS_DIR}/{name}"
    return tuple(
        np.load(io.BytesIO(work.read_bytes(f"{folder}/{p}_indices.npy")), allow_pickle=False) for p in ("train", "val")
    )


def _provenance() -> dict[str, Any]:
    from factory.core.provenance import code_version, package_versions

    return {"code_version": code_version(), "packages": package_versions()}


def _export_metadata(src: Path) -> ExportMetadata | None:
    """The metadata.json an export of ours wrote, or None: the layout leaves the file free-form, so another tool's
    (or a damaged one) only means there is nothing to name objects and poses by."""
    path = src / METADATA_FILE
    if not path.is_file():
        return None
    try:
        return read_file(ExportMetadata, path)
    except DamagedRecord:
        return None


def _split_metadata(folder: Path) -> dict[str, Any]:
    """A source split's metadata.json (autolab_core's, free-form: ``field_name``, ``train_pct``), or {}."""
    path = folder / METADATA_FILE
    try:
        meta = json.loads(path.read_text()) if path.is_file() else {}
    except ValueError:
        return {}
    return meta if isinstance(meta, dict) else {}


def _load_file(f: _Field, i: int, rows: int) -> np.ndarray:
    """File ``i`` of field ``f``, checked: ``rows`` rows of the field's dtype (native byte order, C order) and
    shape, finite where floating; :class:`GqcnnFormatError` naming the file otherwise."""
    path = f.files[i]
    try:
        with np.load(path, allow_pickle=False) as npz:
            a = npz["arr_0"]
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise GqcnnFormatError(f"{path}: unreadable ({exc})") from None
    except MemoryError:
        raise GqcnnFormatError(f"{path}: not enough memory to decompress it") from None
    if a.shape != (rows, *f.shape) or a.dtype.newbyteorder("=") != f.dtype:
        raise GqcnnFormatError(f"{path}: arr_0 is {a.dtype} {a.shape}, its header said {f.dtype}")
    a = np.ascontiguousarray(a, dtype=f.dtype)
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise GqcnnFormatError(f"{path}: {bad} NaN or infinite value(s) in {f.name}; refusing to import them")
    return a


# A stretch of generation order of N datapoints has at most this many labels per datapoint (objects or poses
# with no datapoints, e.g. quarantined ones, keep their numbers): more is not a gqcnn dataset's numbering.
MAX_LABEL_SPAN_PER_DATAPOINT = 10


def _check_labels(f: _Field, labels: np.ndarray, rows: list[int]) -> None:
    """Refuse object or pose labels that are not Dex-Net's numbering, naming the file of the first offending row:
    one integer per datapoint, non-negative, non-decreasing in storage order (each object's and pose's rows
    together: the splits and statistics group by runs of them) and spanning at most
    :data:`MAX_LABEL_SPAN_PER_DATAPOINT` values per datapoint. ``rows`` is the row count of each file."""
    if f.shape or f.dtype.kind not in "iu":
        raise GqcnnFormatError(f"{f.files[0]}: {f.source} must be one integer per datapoint, not {f.dtype} {f.shape}")
    if not len(labels):
        return
    ends = np.cumsum(rows)

    def at(row: int) -> str:
        i = int(np.searchsorted(ends, row, side="right"))
        return f"{f.files[i]}: {f.source} of row {row - (int(ends[i - 1]) if i else 0)} of the file"

    values = labels.astype(np.int64)
    if values.min() < 0:
        row = int(np.argmax(values < 0))
        raise GqcnnFormatError(f"{at(row)} is {values[row]}; labels are non-negative")
    back = np.flatnonzero(np.diff(values) < 0)
    if len(back):
        row = int(back[0]) + 1
        raise GqcnnFormatError(
            f"{at(row)} is {values[row]}, after {values[row - 1]}: labels must be in generation order, each one's "
            "rows together (interleaved labels would put one object on both sides of a split)"
        )
    span = int(values[-1] - values[0]) + 1
    if span > MAX_LABEL_SPAN_PER_DATAPOINT * len(values):
        row = int(np.argmax(values - values[0] >= MAX_LABEL_SPAN_PER_DATAPOINT * len(values)))
        raise GqcnnFormatError(
            f"{at(row)} is {values[row]}: the labels span {values[0]}…{values[-1]} ({span:,} values) over "
            f"{len(values):,} datapoints, not a numbering of objects or stable poses"
        )


def _read_field(f: _Field, rows: list[int]) -> np.ndarray:
    """All of field ``f``, every file checked by :func:`_load_file` (for the small label fields)."""
    return np.concatenate([_load_file(f, i, n) for i, n in enumerate(rows)])


def _write_arrays(
    builder: DatasetBuilder,
    fields: list[_Field],
    rows: list[int],
    per_file: int,
    progress: bool,
    workers: int | None,
    runs: _RunDigests,
) -> dict[str, list[str]]:
    """Copy every file into its chunk of the dataset's Zarr arrays, digesting each block; returns the checksums.

    Each field is copied in runs of consecutive files of about :data:`BLOCK_BYTES`, one Zarr write each (a write
    costs milliseconds whatever its size), on ``workers`` threads; the runs are fed to ``runs`` in order as they
    complete, so the pseudo-shards' digests need no second read.
    """
    handles = builder.zarr_arrays({f.name: (f.dtype, f.shape) for f in fields}, int(sum(rows)), per_file)
    checksums = {f.name: [""] * len(rows) for f in fields}

    def copy(f: _Field, first: int, last: int) -> np.ndarray:
        """Files [first, last) of ``f`` into the dataset; returns their rows."""
        parts = []
        for i in range(first, last):
            a = _load_file(f, i, rows[i])
            checksums[f.name][i] = builder.digest(a)
            parts.append(a)
        block = np.concatenate(parts) if len(parts) > 1 else parts[0]
        handles[f.name][first * per_file : first * per_file + len(block)] = block
        return block

    tasks = []
    for f in fields:
        row_bytes = f.dtype.itemsize * int(np.prod(f.shape, dtype=np.int64))
        step = max(1, BLOCK_BYTES // max(1, per_file * row_bytes))
        tasks += [(f, first, min(first + step, len(rows))) for first in range(0, len(rows), step)]
    threads = worker_count(workers)
    in_flight: deque[tuple[_Field, int, int, Future]] = deque()
    with ThreadPoolExecutor(threads) as pool, progress_bar("import", progress) as bar:
        task = bar.add_task("", total=len(rows) * len(fields))

        def collect() -> None:
            f, first, last, future = in_flight.popleft()
            runs.feed(f.name, first * per_file, future.result())
            bar.advance(task, last - first)

        try:
            for f, first, last in tasks:  # in order within each field, as runs.feed needs them
                while len(in_flight) >= 2 * threads:
                    collect()
                in_flight.append((f, first, last, pool.submit(copy, f, first, last)))
            while in_flight:
                collect()
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return checksums


def _load_indices(path: Path, total: int) -> np.ndarray:
    try:
        with np.load(path, allow_pickle=False) as npz:
            if "arr_0" not in npz.files:
                raise GqcnnFormatError(f"{path}: no array under key arr_0 (keys: {', '.join(npz.files) or 'none'})")
            idx = npz["arr_0"]
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        if isinstance(exc, GqcnnFormatError):
            raise
        raise GqcnnFormatError(f"{path}: unreadable ({exc})") from None
    if idx.ndim != 1 or (idx.size and idx.dtype.kind not in "iu"):
        raise GqcnnFormatError(f"{path}: expected a 1-d integer index array, got {idx.dtype} {idx.shape}")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= total):
        raise GqcnnFormatError(f"{path}: indices must lie in [0, {total}), got {idx.min()} … {idx.max()}")
    if len(np.unique(idx)) != len(idx):
        raise GqcnnFormatError(f"{path}: repeats datapoint indices")
    return np.sort(idx)


def _read_splits(
    src: Path, total: int, renamed: dict[str, str]
) -> dict[str, tuple[np.ndarray, np.ndarray, dict[str, Any]]] | None:
    """Every split under ``src/splits`` as (train, val, dataset.json info), or None when there is none; a
    ``field_name`` is renamed as its field was (``renamed``: source name → ours), so it names a field we hold."""
    folder = src / SPLITS_DIR
    names = sorted(p.name for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else []
    if not names:
        return None
    out = {}
    for name in names:
        train, val = (_load_indices(folder / name / f"{p}_indices.npz", total) for p in ("train", "val"))
        if np.intersect1d(train, val).size:
            raise GqcnnFormatError(f"{folder / name}: train and val indices overlap")
        meta = _split_metadata(folder / name)
        field_name = meta.get("field_name", "index")
        field_name = renamed.get(field_name, field_name) if isinstance(field_name, str) else "index"
        pct = meta.get("train_pct")
        info = {
            "train_pct": pct if isinstance(pct, int | float) else round(len(train) / max(len(train) + len(val), 1), 6),
            "unit": UNITS.get(field_name, field_name),
            "field_name": field_name,
        }
        out[name] = (train, val, info)
    return out


def describe(path: DatasetLocation) -> dict[str, Any]:
    """Counts of a gqcnn layout for summaries, read as autolab_core does (config.json, file names and the last
    file's header): datapoints, fields, files per field, splits and bytes on disk. Does not validate. A remote
    layout is copied into a temporary folder first."""
    with local_copy(path) as (root, _):
        layout = _scan(root)
        files = next(iter(layout.files.values()))
        per_file = layout.datapoints_per_file or _npz_header(files[0])[0][0]
        last = _npz_header(files[-1])[0][0]
        folder = root / SPLITS_DIR
        return {
            "datapoints": int(per_file * (len(files) - 1) + last),
            "fields": sorted(layout.files),
            "files_per_field": len(files),
            "datapoints_per_file": int(per_file),
            "splits": sorted(p.name for p in folder.iterdir() if p.is_dir()) if folder.is_dir() else [],
            "bytes": sum(p.stat().st_size for p in root.rglob("*") if p.is_file()),
            "layout": layout.kind,
        }


@contextmanager
def local_copy(location: DatasetLocation) -> Iterator[tuple[Path, str]]:
    """(a local folder holding ``location``, how to name it): a local folder itself; a URL copied into a temporary
    folder, removed afterwards. :class:`GqcnnFormatError` when there is no folder at the URL."""
    target = as_target(location)
    if isinstance(target, Path):
        yield target, str(target.resolve())
        return
    store = dataset_store(target)
    with tempfile.TemporaryDirectory(prefix="gqcnn-src-") as tmp:
        try:
            store.get_tree("", tmp)
        except FileNotFoundError:
            raise GqcnnFormatError(f"{target}: no such folder") from None
        yield Path(tmp), target
