"""`factory export --format parquet`: one split of a dataset as Parquet files in the Hugging Face layout.

The target folder holds ``data/train-00000-of-0000N.parquet`` and ``data/validation-…`` (the split's two parts,
each in storage order), a dataset card (README.md) whose front matter names them (so that
``datasets.load_dataset("parquet", data_files=…)`` and ``load_dataset(folder)`` both find the splits), and
metadata.json (what the export came from, written last: a folder without it is incomplete).

Every field of the dataset is a column, under its own name, plus ``datapoint_index`` (the row in the merged
arrays). A field with per-datapoint shape (32, 32, 1) is a column of nested fixed-size lists of that shape, so that
``Dataset.with_format("numpy")`` gives (N, 32, 32, 1) arrays; the schema's metadata records each field's dtype and
shape under ``grasp_factory``. The dataset is read once, in runs of whole chunks, every block checked against its
digest as it is decoded (the dataset's verified reads); files are zstd-compressed.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn

from factory.core.errors import AlreadyExists, BadInput
from factory.core.formats import write_file
from factory.core.layout import EXPORT_METADATA_FILE
from factory.core.progress import progress as progress_on_stderr
from factory.datasets.dataset import Dataset, DatasetError, DatasetLocation, as_target
from factory.datasets.dataset_builder import check_new_target, export_metadata, folder_built
from factory.datasets.report.card import DEXNET2_BIBTEX, front_matter

DATAPOINTS_PER_FILE = 50_000  # about 200 MB of rows before compression: the size dataset hubs prefer
BLOCK_BYTES = 64 * 2**20  # rows read at a time (whole chunks): bounded memory on any dataset
PARTS = {"train": "train", "val": "validation"}  # our part → the Hugging Face split name
INDEX_COLUMN = "datapoint_index"
DATA_DIR = "data"


class ParquetExportError(BadInput, ValueError):
    """A dataset or an argument the Parquet export cannot take; the message names it."""


class ParquetTargetExists(AlreadyExists):
    """The export's target already exists; exports are never overwritten."""


def column(rows: np.ndarray) -> pa.Array:
    """``rows`` (N, *shape) as an Arrow column: N values, or N nested fixed-size lists of ``shape``."""
    values: pa.Array = pa.array(np.ascontiguousarray(rows).reshape(-1))
    for size in reversed(rows.shape[1:]):
        values = pa.FixedSizeListArray.from_arrays(values, int(size))
    return values


def file_names(split_name: str, count: int) -> list[str]:
    """The Hugging Face names of ``count`` files of one split: ``data/train-00000-of-00002.parquet`` …"""
    return [f"{DATA_DIR}/{split_name}-{i:05d}-of-{count:05d}.parquet" for i in range(count)]


class _PartFiles:
    """The files of one part, written in order, ``per_file`` rows each (the last one the rest)."""

    def __init__(self, work: Path, names: list[str], per_file: int, schema: pa.Schema) -> None:
        self.work, self.names, self.per_file, self.schema = work, names, per_file, schema
        self.pending: list[pa.Table] = []
        self.rows = 0
        self.written = 0

    def add(self, table: pa.Table) -> None:
        while table.num_rows:
            take = min(table.num_rows, self.per_file - self.rows)
            self.pending.append(table.slice(0, take))
            self.rows += take
            table = table.slice(take)
            if self.rows == self.per_file:
                self.flush()

    def flush(self) -> None:
        if not self.rows:
            return
        path = self.work / self.names[self.written]
        pq.write_table(pa.concat_tables(self.pending), path, compression="zstd")
        written = pq.read_metadata(path).num_rows  # read back: a short file is never renamed into place
        if written != self.rows:
            raise ParquetExportError(f"{path}: {written} rows read back, {self.rows} written")
        self.written += 1
        self.pending, self.rows = [], 0


def export_parquet(
    dataset_dir: DatasetLocation,
    out_dir: DatasetLocation,
    split: str = "image_wise",
    datapoints_per_file: int = DATAPOINTS_PER_FILE,
    progress: bool = True,
    verify: bool = True,
    on_built: Callable[[dict[str, Any]], None] | None = None,
) -> Path | str:
    """Write ``split`` of the dataset at ``dataset_dir`` as Parquet files into ``out_dir``, which must not exist
    (either may be an fsspec URL; a remote target is built locally, then copied there with metadata.json last).
    Returns ``out_dir`` (a ``Path``, or the URL). ``on_built`` is given the export's summary (version_id, rows per
    split, files, columns, bytes) once it is complete, before it is renamed into place or copied. Raises
    :class:`DatasetError` for an unreadable or damaged dataset (``verify``: every block checked as it is read),
    :class:`ParquetExportError` otherwise."""
    target = as_target(out_dir)
    if isinstance(target, Path) and target.exists():
        raise ParquetTargetExists(f"{target} already exists; exports are never overwritten (choose a new folder)")
    remote = None if isinstance(target, Path) else check_new_target(target, "exports", ParquetTargetExists)
    if datapoints_per_file < 1:
        raise ParquetExportError(f"datapoints per file must be at least 1, got {datapoints_per_file}")
    ds = Dataset(dataset_dir, verify=verify)
    try:
        if split not in ds.split_names():
            raise ParquetExportError(f"{ds.uri}: no split {split!r} (splits: {', '.join(ds.split_names()) or 'none'})")
        parts = dict(zip(PARTS, ds.split(split), strict=True))
        if ds.num_datapoints == 0:
            raise ParquetExportError(f"{ds.uri}: the dataset has no datapoints")
        schema = _schema(ds, split)
        with folder_built(target, "factory export", remote, ParquetTargetExists, EXPORT_METADATA_FILE) as work:
            (work / DATA_DIR).mkdir()
            counts = {part: -(-len(idx) // datapoints_per_file) for part, idx in parts.items()}
            files = {
                part: _PartFiles(work, file_names(PARTS[part], counts[part]), datapoints_per_file, schema)
                for part in parts
            }
            _write_rows(ds, parts, files, schema, progress)
            (work / "README.md").write_text(_card(ds, split, {PARTS[p]: len(i) for p, i in parts.items()}, schema))
            write_file(work / EXPORT_METADATA_FILE, export_metadata(ds, {}))
            if on_built is not None:
                on_built(
                    {
                        "version_id": ds.version,
                        "rows": {PARTS[p]: len(i) for p, i in parts.items()},
                        "files": sum(f.written for f in files.values()),
                        "columns": schema.names,
                        "bytes": sum(f.stat().st_size for f in work.rglob("*") if f.is_file()),
                    }
                )
    finally:
        ds.close()
    return target


def _schema(ds: Dataset, split: str) -> pa.Schema:
    fields = []
    for name, f in ds.fields.items():
        kind: pa.DataType = pa.from_numpy_dtype(np.dtype(f["dtype"]))
        for size in reversed(f["shape"]):
            kind = pa.list_(kind, int(size))
        fields.append(pa.field(name, kind, nullable=False))
    fields.append(pa.field(INDEX_COLUMN, pa.int64(), nullable=False))
    described = {
        "version_id": ds.version,
        "split": split,
        "label_threshold": ds.label_threshold,
        "fields": {name: {"dtype": f["dtype"], "shape": list(f["shape"])} for name, f in ds.fields.items()},
    }
    return pa.schema(fields, metadata={"grasp_factory": json.dumps(described, sort_keys=True)})


def _write_rows(
    ds: Dataset, parts: dict[str, np.ndarray], files: dict[str, _PartFiles], schema: pa.Schema, progress: bool
) -> None:
    """Read the dataset once, in runs of whole chunks, and hand each part its rows, in storage order."""
    n = ds.num_datapoints
    owner = np.full(n, -1, dtype=np.int8)
    for code, idx in enumerate(parts.values()):
        owner[idx] = code
    row_bytes = sum(
        np.dtype(f["dtype"]).itemsize * int(np.prod(f["shape"], dtype=np.int64)) for f in ds.fields.values()
    )
    step = ds.chunk * max(1, BLOCK_BYTES // max(1, ds.chunk * row_bytes))
    columns = (TextColumn("export parquet"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with progress_on_stderr(*columns, enabled=progress) as bar:
        task = bar.add_task("", total=n)
        for start in range(0, n, step):
            stop = min(start + step, n)
            block = {name: ds.read(name, start, stop) for name in ds.fields}
            for name, rows in block.items():
                expected = (stop - start, *ds.fields[name]["shape"])
                if rows.shape != expected or rows.dtype != np.dtype(ds.fields[name]["dtype"]):
                    raise DatasetError(
                        f"{ds.uri}: field {name!r} rows {start}–{stop} are {rows.dtype} {rows.shape}, but "
                        f"dataset.json declares {ds.fields[name]['dtype']} {expected}"
                    )
            block[INDEX_COLUMN] = np.arange(start, stop, dtype=np.int64)
            for code, part in enumerate(parts):
                mine = owner[start:stop] == code
                if mine.any():
                    arrays = [column(block[f.name][mine]) for f in schema]
                    files[part].add(pa.Table.from_arrays(arrays, schema=schema))
            bar.advance(task, stop - start)
    for part_files in files.values():
        part_files.flush()


def _card(ds: Dataset, split: str, sizes: dict[str, int], schema: pa.Schema) -> str:
    configs = ["configs:", "- config_name: default", "  data_files:"]
    for name in sizes:
        configs += [f"  - split: {name}", f"    path: {DATA_DIR}/{name}-*.parquet"]
    described: dict[str, Any] = json.loads(schema.metadata[b"grasp_factory"])
    lines = [
        *front_matter(ds, configs),
        f"# {ds.record.name or 'dataset'} (Parquet)",
        "",
        f"The {split} split of dataset version `{ds.version}`, written by `factory export --format parquet`: "
        + ", ".join(f"{name} {count:,} rows" for name, count in sizes.items())
        + ", each in storage order. A grasp is positive when `robust_ferrari_canny` > "
        f"{described['label_threshold']:g}.",
        "",
        "```python",
        "from datasets import load_dataset",
        'ds = load_dataset("parquet", data_files={'
        + ", ".join(f'"{name}": "{DATA_DIR}/{name}-*.parquet"' for name in sizes)
        + '}).with_format("numpy")',
        "```",
        "",
        "| column | dtype | shape per row |",
        "|---|---|---|",
    ]
    for name, f in described["fields"].items():
        lines.append(f"| `{name}` | {f['dtype']} | {tuple(f['shape'])} |")
    lines += [
        f"| `{INDEX_COLUMN}` | int64 | () (the row in the merged arrays) |",
        "",
        "## Citation",
        "",
        "```bibtex",
        DEXNET2_BIBTEX,
        "```",
    ]
    return "\n".join(lines) + "\n"
