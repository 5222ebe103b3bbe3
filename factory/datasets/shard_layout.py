"""The shard layout of a dataset (format 3): every shard's Zarr arrays kept as the job wrote them.

Layout of ``data.zarr`` (a Zarr v3 hierarchy; see :mod:`factory.datasets.dataset` for the rest of the folder)::

    zarr.json                      the group
    pose_labels/  image_labels/    the counters merge renumbers: one array each over all datapoints, with blocks
                                   in checksums.json, written with the merged codec
    shards/zarr.json               a group
    shards/<shard id>/             the shard exactly as the job wrote it (its group, one array per field, its
                                   chunks and codec); the rows ``[start, start + count)`` of dataset.json's row

Why. A merge into one array per field decodes, hashes, concatenates and re-encodes every byte, and writes the
whole dataset again: bound by the codec on two cores and by the disk twice over. In this layout a merge reads
and verifies each shard once (by the sha256 of its files where its manifest records them, decoding only the
counters it renumbers; else by decoding it) and places its files: by hard link when the job output is on
the same file system (nothing is written; shards and datasets are never modified in place, only replaced by
rename, so a shared file never changes under either name), else by writing the bytes it has just verified.

Reading. :class:`ShardedField` serves rows ``[start, stop)`` of a field from the shards that hold them; a shard's
array is checked against its row's digest (dtype, shape, sha256) when it is decoded, so a read never returns
unverified data.
"""

from __future__ import annotations

import errno
import json
import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from factory.core.formats import ShardRow
from factory.core.hashing import array_digest
from factory.core.layout import DATASET_SHARDS
from factory.core.storage import OutputStore
from factory.generation.shards import chunk_keys, decode_array, fast_layout

RELABELLED = ("pose_labels", "image_labels")  # renumbered over the whole dataset by merge (factory.datasets.merge)
_GROUP = (json.dumps({"zarr_format": 3, "node_type": "group", "attributes": {}}, indent=2) + "\n").encode()
# Link failures after which the bytes are written instead: another file system, no hard links there, or too many.
_NO_LINK = {errno.EXDEV, errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK, errno.EACCES}


def shard_folder(shard_id: str) -> str:
    """Where a shard's arrays are inside ``data.zarr``: ``shards/<shard id>``."""
    return f"{DATASET_SHARDS}/{shard_id}"


@dataclass(frozen=True)
class StoredShard:
    """A local Zarr shard as read from disk: every file's bytes and identity, and its decoded arrays.

    Attributes
    ----------
    folder : str
        The shard's folder.
    files : dict of str to bytes
        Every file, by path relative to ``folder`` ('/'-separated).
    inodes : dict of str to (int, int)
        (st_dev, st_ino) of each file as it was read, so that a hard link can be checked to be that file.
    arrays : dict of str to numpy.ndarray
        The arrays asked to be decoded, decoded from ``files``.
    """

    folder: str
    files: dict[str, bytes]
    inodes: dict[str, tuple[int, int]]
    arrays: dict[str, np.ndarray]


def read_stored_shard(
    folder: str,
    names: Iterable[str],
    scratch: dict[str, np.ndarray] | None = None,
    decode: Iterable[str] | None = None,
) -> StoredShard:
    """Read the files of arrays ``names`` of the local Zarr shard ``folder`` once (the group's zarr.json, each
    array's zarr.json and the chunk files it names; nothing else is kept) and decode the arrays ``decode``
    (default: all of ``names``) from those bytes. With ``scratch`` (array name → a buffer it may grow; one per
    thread) the arrays are decoded into those buffers and are valid until the next call with the same scratch.

    Raises ValueError when an array is not in the layout :mod:`factory.generation.shards` writes (then the shard cannot
    be kept as it is) or its bytes do not decode, OSError when a file cannot be read."""
    files: dict[str, bytes] = {}
    inodes: dict[str, tuple[int, int]] = {}

    def read(rel: str, missing_ok: bool = False) -> bytes | None:
        try:
            with open(os.path.join(folder, *rel.split("/")), "rb") as f:
                st = os.fstat(f.fileno())
                files[rel] = f.read()
        except FileNotFoundError:
            if missing_ok:  # an all-fill chunk is not stored
                return None
            raise
        inodes[rel] = (st.st_dev, st.st_ino)
        return files[rel]

    read("zarr.json")
    names = sorted(names)
    decoded = set(names if decode is None else decode)
    arrays = {}
    for name in names:
        meta = json.loads(read(f"{name}/zarr.json") or b"")
        if not fast_layout(meta):
            raise ValueError(f"{folder}: array {name!r} is not in the layout the factory writes")
        chunks = [read(f"{name}/{key}", missing_ok=True) for key in chunk_keys(meta)]
        if name not in decoded:
            continue
        buffer = None
        if scratch is not None:
            size = (
                int(np.prod(meta["chunk_grid"]["configuration"]["chunk_shape"])) * np.dtype(meta["data_type"]).itemsize
            )
            if name not in scratch or len(scratch[name]) < size:
                scratch[name] = np.empty(size, dtype=np.uint8)
            buffer = scratch[name]
        arrays[name] = decode_array(meta, chunks, buffer)
    return StoredShard(folder, files, inodes, arrays)


def place_shard(shard: StoredShard, store: OutputStore, rel: str, links: bool = True) -> int:
    """Put the files of ``shard`` at ``rel`` (a folder of ``store``, which must not exist yet): locally with
    ``links`` by hard link where the file system allows (each link checked to be the very file that was read),
    else by writing the bytes that were read. Returns how many files were linked."""
    if not store.is_local:
        for name, data in shard.files.items():
            store.write_bytes_atomic(f"{rel}/{name}", data)
        return 0
    root = store.local_path(rel)
    linked = 0
    # Every folder the files need, parents first (sorted: a parent is a prefix): one mkdir each, no existence
    # checks (``rel`` is new).
    folders = {name.rsplit("/", k)[0] for name in shard.files for k in range(1, name.count("/") + 1)}
    os.makedirs(root)
    for folder in sorted(folders):
        os.mkdir(os.path.join(root, *folder.split("/")))
    for name, data in sorted(shard.files.items()):
        target = os.path.join(root, *name.split("/"))
        if links and _link(os.path.join(shard.folder, *name.split("/")), target, shard.inodes[name]):
            linked += 1
            continue
        with open(target, "xb") as f:
            f.write(data)
    return linked


def _link(source: str, target: str, inode: tuple[int, int]) -> bool:
    """Hard-link ``source`` to ``target`` if that is the file read as ``inode``; False where links cannot be made
    (then the caller writes the bytes). A different file at ``source`` (replaced since it was read) is unlinked
    again and refused: what is placed must be what was verified."""
    try:
        os.link(source, target)
    except OSError as exc:
        if exc.errno in _NO_LINK:
            return False
        raise
    st = os.stat(target)
    if (st.st_dev, st.st_ino) != inode:
        os.unlink(target)
        raise ValueError(f"{source} was replaced while the merge read it")
    return True


def write_group(store: OutputStore, rel: str) -> None:
    """A Zarr v3 group's zarr.json at ``rel`` (a folder of ``store``)."""
    store.write_bytes_atomic(f"{rel}/zarr.json" if rel else "zarr.json", _GROUP)


class ShardedField:
    """One field of a dataset in the shard layout, read like an array: ``field[start:stop]`` gathers its rows from
    the shards that hold them.

    Parameters
    ----------
    name, dtype, shape
        The field as dataset.json declares it (``shape`` per datapoint).
    rows : sequence of ShardRow
        dataset.json's shard rows, in row order.
    load : callable (shard_id, field) -> numpy.ndarray
        Decodes a shard's stored array (raising for unreadable bytes).
    error : callable (check, message) -> Exception
        What a mismatch or an unreadable shard raises: check is "schema" for a stored dtype or shape other than
        dataset.json's, "checksums" for unreadable bytes or a digest mismatch.
    where : str
        How messages name the dataset.
    cache : int
        Decoded shard arrays kept (the most recently used), so that consecutive reads decode a shard once.
    """

    def __init__(
        self,
        name: str,
        dtype: str,
        shape: Sequence[int],
        rows: Sequence[ShardRow],
        load: Callable[[str, str], np.ndarray],
        error: Callable[[str, str], Exception],
        where: str,
        cache: int = 4,
    ) -> None:
        self.name, self.dtype, self.row_shape = name, np.dtype(dtype), tuple(shape)
        self.rows = [r for r in rows if r.count]
        self._starts = np.array([r.start for r in self.rows], dtype=np.int64)
        total = self.rows[-1].start + self.rows[-1].count if self.rows else 0
        self.shape = (total, *self.row_shape)
        self._load, self._error, self._where, self._size = load, error, where, cache
        self._cache: OrderedDict[str, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()  # audit reads shards on several threads

    def shard(self, row: ShardRow, cache: bool = True, verify: bool = True) -> np.ndarray:
        """The rows of shard ``row``, (count, *shape): its stored array checked against the row's dtype, shape and
        (with ``verify``; audit checks the digest itself) digest. Raises ``error`` naming the shard and the field
        otherwise."""
        with self._lock:
            hit = self._cache.get(row.shard_id)
            if hit is not None:
                self._cache.move_to_end(row.shard_id)
                return hit
        what = f"{self._where}: shard {row.shard_id} field {self.name!r}"
        try:
            a = self._load(row.shard_id, self.name)
        except Exception as exc:  # noqa: BLE001 - decoders raise anything on damaged bytes
            raise self._error("checksums", f"{what}: unreadable ({type(exc).__name__}: {exc})") from None
        want = (row.count, *self.row_shape)
        if a.dtype != self.dtype or a.shape != want:
            raise self._error("schema", f"{what}: stored as {a.dtype} {a.shape}, dataset.json says {self.dtype} {want}")
        if verify and array_digest(a) != row.arrays.get(self.name):
            raise self._error("checksums", f"{what}: does not match its digest in dataset.json (run `factory audit`)")
        if cache:
            with self._lock:
                self._cache[row.shard_id] = a
                while len(self._cache) > self._size:
                    self._cache.popitem(last=False)
        return a

    def __getitem__(self, key: slice) -> np.ndarray:
        if not isinstance(key, slice) or key.step not in (None, 1):
            raise TypeError(f"{self._where}: field {self.name!r} is read by contiguous row ranges only")
        start, stop, _ = key.indices(self.shape[0])
        out = np.empty((max(0, stop - start), *self.row_shape), dtype=self.dtype)
        i = max(0, int(np.searchsorted(self._starts, start, side="right")) - 1)
        at = start
        while at < stop:
            row = self.rows[i] if i < len(self.rows) else None
            if row is None or not row.start <= at < row.start + row.count:
                raise self._error(
                    "schema", f"{self._where}: no shard row holds row {at} (dataset.json's rows have a gap)"
                )
            a = self.shard(row)
            lo, hi = at - row.start, min(stop, row.start + row.count) - row.start
            out[at - start : at - start + hi - lo] = a[lo:hi]
            at += hi - lo
            i += 1
        return out
