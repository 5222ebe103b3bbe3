"""`factory export`: a dataset folder written in gqcnn's tensor layout (:mod:`factory.datasets.gqcnn.layout`).

Export writes every field and every split of our dataset under the released Dex-Net 2.0 names, so that gqcnn's
own trainer reads it: ``obj_masks`` → ``binary_ims_tf`` and ``obj_labels`` → ``object_labels`` (config.json,
``tensors/`` file names and the object-wise split's ``field_name``); every other field of ours already has its
released name (``depth_ims_tf_table``, ``hand_poses``, ``robust_ferrari_canny``, ``ferrari_canny``,
``force_closure``, ``collision_free``, ``pose_labels``, ``image_labels``, ``camera_intrs``, ``camera_poses``) or
has none (``grasp_ids``, which the trainer ignores). A dataset that already holds a released name next to ours
(an import of a source that had both) keeps both names as they are. metadata.json records the renaming.

Nothing is pickled; the target is built under a temporary name and renamed into place when complete (a remote
target: built in a local temporary folder, then copied, metadata.json last).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
from rich.progress import Progress, TaskID

from factory.core.formats import write_file
from factory.core.layout import SPLITS_DIR
from factory.datasets.dataset import Dataset, DatasetError, DatasetLocation, as_target, write_json
from factory.datasets.dataset_builder import check_new_target, export_metadata, folder_built
from factory.datasets.gqcnn.layout import (
    BLOCK_BYTES,
    CONFIG_FILE,
    DATAPOINTS_PER_FILE,
    DEFAULT_COMPRESSION,
    METADATA_FILE,
    RELEASED_NAMES,
    SPLIT_FIELDS,
    TENSORS_DIR,
    UNITS,
    GqcnnFormatError,
    GqcnnTargetExists,
    auto_compression,
    check_compression,
    export_names,
    field_config,
    progress_bar,
    save_npz,
    worker_count,
)


def export_gqcnn(
    dataset_dir: DatasetLocation,
    out_dir: DatasetLocation,
    datapoints_per_file: int = DATAPOINTS_PER_FILE,
    progress: bool = True,
    workers: int | None = None,
    verify: bool = True,
    on_built: Callable[[Path], None] | None = None,
    compression: str = DEFAULT_COMPRESSION,
) -> Path | str:
    """Write the dataset at ``dataset_dir`` as a gqcnn tensor dataset in ``out_dir`` (which must not exist).

    Either may be an fsspec URL. A remote ``out_dir`` is refused before anything is written if it holds anything
    or cannot be written; the export is built in a local temporary folder, then copied there with
    ``metadata.json`` last (an export without it is incomplete). The dataset is read one field after another,
    each chunk once, in runs of whole chunks of about :data:`~factory.datasets.gqcnn.layout.BLOCK_BYTES`; the files are
    written on ``workers`` threads while the next run is read. With ``verify``
    (:class:`~factory.datasets.dataset.Dataset`'s), every chunk is checked against its digest as it is decoded, and the
    records and splits as they are read.

    ``compression`` is one of :data:`~factory.datasets.gqcnn.layout.COMPRESSIONS`: "none" (stored), "deflate-1" …
    "deflate-9" (zlib levels; np.savez_compressed writes deflate-6), or "auto", the default: each field deflated at
    level 1 where that at least halves its first file, else stored (on the m14 dataset 4.2 kB per datapoint for 1.2
    times the CPU time of "none", which writes 5.2 kB; deflate-6 writes 3.1 kB for 8 times that of "auto"; figures
    in :data:`~factory.datasets.gqcnn.layout.DEFAULT_COMPRESSION`). Every choice is a plain .npz that np.load reads.

    Raises :class:`DatasetError` for an unreadable or damaged dataset, :class:`GqcnnFormatError` otherwise (an
    unknown ``compression`` among them). Returns ``out_dir`` (a ``Path``, or the URL). ``on_built`` is called with
    the complete local build folder before it is renamed into place or uploaded (e.g. to describe it
    without reading a remote export back).
    """
    target = as_target(out_dir)
    if isinstance(target, Path) and target.exists():
        raise GqcnnTargetExists(f"{target} already exists; exports are never overwritten (choose a new folder)")
    check_compression(compression)
    remote = None if isinstance(target, Path) else check_new_target(target, "exports", GqcnnTargetExists)
    ds = Dataset(dataset_dir, verify=verify)
    if datapoints_per_file < 1:
        raise GqcnnFormatError(f"datapoints per file must be at least 1, got {datapoints_per_file}")
    if ds.num_datapoints == 0:
        raise GqcnnFormatError(f"{ds.uri}: the dataset has no datapoints; gqcnn cannot read an empty layout")
    names = export_names(ds.fields)  # ours → the name gqcnn's trainer and the released data use
    fields = {names[name]: field_config(name, f["dtype"], f["shape"]) for name, f in ds.fields.items()}
    files = -(-ds.num_datapoints // datapoints_per_file)
    if files > 100_000:
        raise GqcnnFormatError(
            f"{files:,} files per field: autolab_core reads 5-digit file numbers (at most 100,000 files); "
            "raise the datapoints per file"
        )
    # One build per location: a second export into it is refused while this one runs; leftovers of a killed one
    # are removed.
    with folder_built(target, "factory export", remote, GqcnnTargetExists, METADATA_FILE) as work:
        try:
            (work / TENSORS_DIR).mkdir()
            write_json(work / CONFIG_FILE, {"datapoints_per_file": datapoints_per_file, "fields": fields})
            threads = worker_count(workers)
            with ThreadPoolExecutor(threads) as pool, progress_bar("export", progress) as bar:
                task = bar.add_task("", total=files * len(fields))
                try:
                    for name, out_name in names.items():
                        sink = _FileSink(pool, 2 * threads, work / TENSORS_DIR, out_name, compression, bar, task)
                        _export_field(ds, name, datapoints_per_file, sink)
                except BaseException:
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise
            for name in ds.split_names():
                _export_split(ds, name, work, names)
            write_file(work / METADATA_FILE, export_metadata(ds, names))
        finally:
            ds.close()
        if on_built is not None:
            on_built(work)
    return target


class _FileSink:
    """Writes ``<field>_<NNNNN>.npz`` files in order, and runs chunk checks, on a thread pool, with at most ``limit``
    tasks in flight; the first file of a field resolves "auto" compression for all of them."""

    def __init__(
        self,
        pool: ThreadPoolExecutor,
        limit: int,
        folder: Path,
        name: str,
        compression: str,
        bar: Progress,
        task: TaskID,
    ) -> None:
        self.pool, self.limit, self.folder, self.name, self.compression = pool, limit, folder, name, compression
        self.bar, self.task = bar, task
        self.in_flight: deque[Future] = deque()
        self.index = 0

    def submit(self, fn: Callable[..., object], *args: object) -> Future:
        while len(self.in_flight) >= self.limit:
            self.in_flight.popleft().result()
        future = self.pool.submit(fn, *args)
        self.in_flight.append(future)
        return future

    def write(self, rows: np.ndarray) -> None:
        if self.compression == "auto":
            self.compression = auto_compression(rows)
        path = self.folder / f"{self.name}_{self.index:05d}.npz"
        self.submit(save_npz, path, rows, self.compression).add_done_callback(lambda _: self.bar.advance(self.task))
        self.index += 1

    def finish(self) -> None:
        while self.in_flight:
            self.in_flight.popleft().result()


def _export_field(ds: Dataset, name: str, per_file: int, sink: _FileSink) -> None:
    """Stream one field in runs of whole chunks (each chunk read once, checked as it is decoded: the dataset's
    reads are verified) into files of ``per_file`` rows."""
    dtype, shape = np.dtype(ds.fields[name]["dtype"]), tuple(ds.fields[name]["shape"])
    row_bytes = dtype.itemsize * int(np.prod(shape, dtype=np.int64))
    step = ds.chunk * max(1, BLOCK_BYTES // max(1, ds.chunk * row_bytes))
    rest: np.ndarray | None = None
    for start in range(0, ds.num_datapoints, step):
        stop = min(start + step, ds.num_datapoints)
        block = ds.read(name, start, stop)
        if block.dtype != dtype or block.shape[1:] != shape or len(block) != stop - start:
            raise DatasetError(
                f"{ds.uri}: field {name!r} rows {start}–{stop} are {block.dtype} {block.shape}, but dataset.json "
                f"declares {dtype} {shape}"
            )
        rows = block if rest is None or not len(rest) else np.concatenate([rest, block])
        while len(rows) >= per_file:
            sink.write(rows[:per_file])
            rows = rows[per_file:]
        rest = rows
    if rest is not None and len(rest):
        sink.write(rest)
    sink.finish()


def _export_split(ds: Dataset, name: str, work: Path, names: dict[str, str]) -> None:
    """One split as autolab_core stores it; its ``field_name`` is the grouping field's name in the export."""
    train, val = ds.split(name)
    info = ds.record.splits.get(name)
    unit_fields = {unit: field for field, unit in UNITS.items() if field not in RELEASED_NAMES}  # unit → ours
    recorded = (info.field_name or unit_fields.get(info.unit)) if info is not None else None
    field_name = recorded or SPLIT_FIELDS.get(name, "index")
    field_name = names.get(field_name, field_name)
    total = len(train) + len(val)
    train_pct = info.train_pct if info is not None else (round(len(train) / total, 6) if total else 0.0)
    folder = work / SPLITS_DIR / name
    folder.mkdir(parents=True)
    for part, idx in (("train", train), ("val", val)):
        save_npz(folder / f"{part}_indices.npz", np.sort(np.asarray(idx, dtype=np.int64)))
    write_json(folder / METADATA_FILE, {"field_name": field_name, "train_pct": train_pct})
