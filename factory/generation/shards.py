"""Shards: the named numpy arrays of one (object, stable pose), written whole, read back and verified against their
records (:class:`ArrayInfo`: dtype, shape and sha256), in an :class:`factory.core.storage.OutputStore`. The commit rule
is in :mod:`factory.core.storage`."""

from __future__ import annotations

import io
import json
import os
import re
import tempfile
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numcodecs
import numpy as np
import zarr
import zarr.codecs
from zarr.abc.store import Store
from zarr.storage import FsspecStore, LocalStore

from factory.core.formats import StoredFiles
from factory.core.hashing import array_digest, sha256_hex
from factory.core.layout import FORMATS, TMP_DIR, shard_path
from factory.core.spec import StorageSpec
from factory.core.storage import DamagedFile, OutputError, OutputStore, os_reason

_ARRAY_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]{0,99}$")
# Numeric and boolean arrays only: both formats store them natively and hash them byte for byte.
_ARRAY_KINDS = "biufc"


# -- array records --------------------------------------------------------------------------------------------


def _canonical(a: np.ndarray) -> np.ndarray:
    """``a`` as a C-ordered little-endian array: the one byte layout both formats store and hashes cover."""
    a = np.asarray(a)
    return np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))


@dataclass(frozen=True)
class ArrayInfo:
    """What a manifest records about one array of a shard.

    Attributes
    ----------
    shape : tuple of int
        Array shape, first dimension N.
    dtype : str
        Little-endian numpy dtype string, e.g. ``"<f4"``, ``"|u1"``.
    sha256 : str
        :func:`factory.core.hashing.array_digest` of the array.
    nbytes : int
        Uncompressed size in bytes.
    """

    shape: tuple[int, ...]
    dtype: str
    sha256: str
    nbytes: int

    @classmethod
    def of(cls, a: np.ndarray) -> ArrayInfo:
        """The record of array ``a``."""
        c = _canonical(a)
        return cls(shape=tuple(int(d) for d in c.shape), dtype=c.dtype.str, sha256=array_digest(c), nbytes=c.nbytes)

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable dict with keys shape, dtype, sha256, nbytes."""
        return {"shape": list(self.shape), "dtype": self.dtype, "sha256": self.sha256, "nbytes": self.nbytes}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ArrayInfo:
        """Inverse of :meth:`to_json`; ValueError if a field is missing or malformed."""
        try:
            return cls(
                shape=tuple(int(d) for d in data["shape"]),
                dtype=np.dtype(data["dtype"]).str,
                sha256=str(data["sha256"]),
                nbytes=int(data["nbytes"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not an array record ({type(exc).__name__}: {exc}): {data!r}") from None


# -- shards ---------------------------------------------------------------------------------------------------


def _checked_arrays(shard_id: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``arrays`` in canonical layout (C order, little-endian); refuses what a shard cannot hold."""
    if not arrays:
        raise ValueError(f"shard {shard_id}: no arrays to write")
    out = {}
    for name, a in sorted(arrays.items()):
        a = np.asarray(a)
        if not _ARRAY_NAME.match(name):
            raise ValueError(f"shard {shard_id}: invalid array name {name!r}")
        if a.dtype.kind not in _ARRAY_KINDS:
            raise ValueError(f"shard {shard_id}: array {name!r} has dtype {a.dtype}; only numeric or bool arrays")
        if a.ndim == 0:
            raise ValueError(f"shard {shard_id}: array {name!r} is a scalar; arrays need a first dimension N")
        out[name] = _canonical(a)
    lengths = {name: a.shape[0] for name, a in out.items()}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"shard {shard_id}: arrays disagree on the first dimension N: {lengths}")
    return out


def _zarr_store(store: OutputStore, rel: str, read_only: bool) -> Store:
    if store.is_local:
        return LocalStore(store.local_path(rel), read_only=read_only)
    return FsspecStore.from_url(store.url(rel), read_only=read_only)


# The chunk encoders of zarr-python's ZstdCodec and GzipCodec (numcodecs, with the configuration they write
# into zarr.json): chunks this module encodes are byte for byte the ones zarr would store.
_ENCODERS: dict[str, Callable[[int], Callable[[bytes], bytes]]] = {
    "zstd": lambda level: numcodecs.Zstd(level=level, checksum=False).encode,
    "gzip": lambda level: numcodecs.GZip(level=level).encode,
    "none": lambda level: bytes,
}


def _write_zarr(
    store: OutputStore, rel: str, arrays: dict[str, np.ndarray], storage: StorageSpec, attrs: dict
) -> dict[str, bytes]:
    """Write the shard as a Zarr group; returns, for a local store, every chunk file written (its path under
    the shard → its bytes), else {} (zarr wrote the chunks).

    zarr-python writes the metadata; on a local store the chunks are encoded and written here, as zarr
    would (default "/" chunk keys, edge chunks padded with the fill value 0, all-zero chunks not stored): its
    write path costs several milliseconds of Python an array, and the encoded bytes kept here let
    :func:`_written_chunk_problems` verify the files without decoding them.
    """
    compressors = {
        "zstd": zarr.codecs.ZstdCodec(level=storage.compression_level),
        "gzip": zarr.codecs.GzipCodec(level=storage.compression_level),
        "none": None,
    }[storage.codec]
    encode = _ENCODERS[storage.codec](storage.compression_level)
    zstore = _zarr_store(store, rel, read_only=False)
    written: dict[str, bytes] = {}
    try:
        group = zarr.open_group(store=zstore, mode="w", attributes=attrs)
        for name, a in arrays.items():
            # Zarr refuses zero-length chunks: every chunk dimension is at least 1, even for N = 0.
            chunks = (storage.datapoints_per_chunk, *(max(1, d) for d in a.shape[1:]))
            z = group.create_array(
                name, shape=a.shape, dtype=a.dtype, chunks=chunks, compressors=compressors, fill_value=0
            )
            if store.is_local:
                written.update(_write_chunk_files(store.local_path(rel), name, a, chunks[0], encode))
            else:
                z[...] = a
    finally:
        zstore.close()
    return written


def _write_chunk_files(
    path: str, name: str, a: np.ndarray, rows: int, encode: Callable[[bytes], bytes]
) -> dict[str, bytes]:
    """Encode and write the chunks of array ``name`` (canonical ``a``, ``rows`` datapoints a chunk) under the
    local shard ``path``; returns chunk file path relative to ``path`` → bytes written."""
    written: dict[str, bytes] = {}
    if a.size == 0:  # no chunk of an empty array is stored
        return written
    tail = ["0"] * (a.ndim - 1)
    for i, start in enumerate(range(0, len(a), rows)):
        block = a[start : start + rows]
        if len(block) < rows:
            block = np.concatenate([block, np.zeros((rows - len(block), *a.shape[1:]), dtype=a.dtype)])
        raw = block.tobytes()
        if not np.frombuffer(raw, dtype=np.uint8).any():  # zarr leaves out a chunk of fill values
            continue
        key = os.path.join(name, "c", str(i), *tail)
        os.makedirs(os.path.dirname(os.path.join(path, key)), exist_ok=True)
        data = encode(raw)
        with open(os.path.join(path, key), "wb") as f:
            f.write(data)
        written[key] = data
    return written


def _written_chunk_problems(
    path: str, where: str, arrays: dict[str, np.ndarray], written: dict[str, bytes]
) -> list[str]:
    """The ways the local Zarr shard at ``path`` just written by :func:`_write_zarr` differs from what was
    meant: each array's metadata (shape, dtype and this module's chunk layout, as :func:`_read_local_zarr`
    reads it), and its chunk files, which must be exactly the encoded bytes of ``written``, no more, no fewer.

    The digests of the manifest are those of the canonical arrays these bytes were encoded from, so comparing
    stored bytes with encoded bytes verifies the shard in one pass without decoding it.
    """
    problems = []
    on_disk: set[str] = set()
    for name in sorted(os.listdir(path)):
        if os.path.isdir(os.path.join(path, name)):
            for d, _, files in os.walk(os.path.join(path, name, "c")):
                on_disk.update(os.path.relpath(os.path.join(d, f), path) for f in files)
            if name not in arrays:
                problems.append(f"{where}: unexpected array {name!r}")
    for name, a in arrays.items():
        try:
            meta = _local_array_meta(path, name)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            problems.append(f"{where}: array {name!r} unreadable ({type(exc).__name__}: {exc})")
            continue
        if meta is None:
            problems.append(f"{where}: array {name!r} is not in this module's chunk layout")
        elif tuple(meta["shape"]) != a.shape or np.dtype(meta["data_type"]).newbyteorder("<") != a.dtype:
            problems.append(
                f"{where}: array {name!r} is {meta['data_type']} {meta['shape']}, expected {a.dtype.str} {a.shape}"
            )
    for key in sorted(on_disk - set(written)):
        problems.append(f"{where}: array {_array_of(key)!r} has an unexpected chunk {key}")
    for key, data in sorted(written.items()):
        try:
            with open(os.path.join(path, key), "rb") as f:
                stored = f.read()
        except FileNotFoundError:
            problems.append(f"{where}: array {_array_of(key)!r} chunk {key} missing")
            continue
        except OSError as exc:
            problems.append(f"{where}: array {_array_of(key)!r} chunk {key} unreadable ({os_reason(exc)})")
            continue
        if stored != data:
            problems.append(
                f"{where}: array {_array_of(key)!r} chunk {key} differs from the bytes written "
                f"({len(stored)} bytes stored, {len(data)} written)"
            )
    return problems


def _array_of(chunk_key: str) -> str:
    """The array a chunk file path (relative to the shard) belongs to."""
    return chunk_key.split(os.sep, 1)[0]


def _write_hdf5_file(path: str, arrays: dict[str, np.ndarray], storage: StorageSpec, attrs: dict) -> None:
    compression, opts = {
        "gzip": ("gzip", storage.compression_level),
        "lzf": ("lzf", None),
        "none": (None, None),
    }[storage.codec]
    with h5py.File(path, "w") as f:
        for name, a in arrays.items():
            if a.size:
                chunks = (min(storage.datapoints_per_chunk, a.shape[0]), *a.shape[1:])
                f.create_dataset(name, data=a, chunks=chunks, compression=compression, compression_opts=opts)
            else:
                # HDF5 chunks (and so filters) need every dimension > 0: empty arrays are stored contiguous.
                f.create_dataset(name, data=a)
        f.attrs["attrs"] = json.dumps(attrs, sort_keys=True)


def _write_hdf5(store: OutputStore, rel: str, arrays: dict[str, np.ndarray], storage: StorageSpec, attrs: dict) -> None:
    if store.is_local:
        path = store.local_path(rel)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        _write_hdf5_file(path, arrays, storage, attrs)
        return
    # h5py writes through the C library to a real file: build it locally, then upload it in one PUT.
    with tempfile.TemporaryDirectory(prefix="grasp-shard-") as tmp:
        local = os.path.join(tmp, "shard.h5")
        _write_hdf5_file(local, arrays, storage, attrs)
        store.write_bytes_atomic(rel, Path(local).read_bytes())


@contextmanager
def _open_arrays(store: OutputStore, rel: str, fmt: str) -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    """Open the shard at ``rel`` (format ``fmt``, already validated) for reading: yields (array handles by name, attrs).

    Handles are zarr arrays or h5py datasets; both have ``shape``, ``dtype`` and ``[...]``. A remote HDF5 shard
    is downloaded whole, since h5py reads real files.
    """
    if fmt == "zarr":
        zstore = _zarr_store(store, rel, read_only=True)
        try:
            group = zarr.open_group(store=zstore, mode="r")
            yield dict(group.arrays()), group.attrs.asdict()
        finally:
            zstore.close()
    else:
        source = store.local_path(rel) if store.is_local else io.BytesIO(store.read_bytes(rel))
        with h5py.File(source, "r") as f:
            handles = {name: item for name, item in f.items() if isinstance(item, h5py.Dataset)}
            yield handles, json.loads(f.attrs.get("attrs", "{}"))


def _compare(where: str, handles: dict[str, Any], expected: dict[str, ArrayInfo]) -> list[str]:
    """The ways the arrays ``handles`` (zarr arrays, h5py datasets or numpy arrays: ``shape``, ``dtype`` and
    ``[...]``) differ from ``expected``; empty when they match exactly."""
    problems = []
    for name in sorted(set(handles) - set(expected)):
        problems.append(f"{where}: unexpected array {name!r}")
    for name, want in sorted(expected.items()):
        if name not in handles:
            problems.append(f"{where}: array {name!r} missing")
            continue
        h = handles[name]
        shape, dtype = tuple(h.shape), np.dtype(h.dtype).newbyteorder("<").str
        if shape != want.shape or dtype != np.dtype(want.dtype).str:
            problems.append(f"{where}: array {name!r} is {dtype} {shape}, expected {want.dtype} {want.shape}")
            continue
        try:
            digest = array_digest(h[...])
        except Exception as exc:  # any codec or I/O failure means the data is unreadable
            problems.append(f"{where}: array {name!r} unreadable ({type(exc).__name__}: {exc})")
            continue
        if digest != want.sha256:
            problems.append(f"{where}: array {name!r} checksum mismatch (sha256 {digest}, expected {want.sha256})")
    return problems


def _problems(store: OutputStore, rel: str, fmt: str, expected: dict[str, ArrayInfo]) -> list[str]:
    """The ways the shard at ``rel`` differs from ``expected``; empty when it matches exactly."""
    where = store.url(rel)
    if not store.exists(rel):
        return [f"{where}: shard missing"]
    try:
        with _open_arrays(store, rel, fmt) as (handles, _):
            return _compare(where, handles, expected)
    except Exception as exc:  # zarr and h5py raise many types for corrupt metadata or truncated files
        return [f"{where}: unreadable ({type(exc).__name__}: {exc})"]


def _fsync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# fsync waits on the disk, not the CPU: issued together, the file system commits them in fewer journal
# transactions (a shard's 86 files and directories: 29 ms one after another, 14 ms from 16 threads, ext4).
_FSYNC_THREADS = 16


def _fsync_tree(path: str) -> None:
    """fsync every file and directory under ``path``, so a manifest written later never names lost data."""
    paths = [path]
    if os.path.isdir(path):
        for d, _, files in os.walk(path):
            paths += [d] + [os.path.join(d, f) for f in files]
    with ThreadPoolExecutor(min(_FSYNC_THREADS, len(paths))) as pool:
        list(pool.map(_fsync, paths))  # list() re-raises the first OSError


@dataclass(frozen=True)
class WrittenShard:
    """What :func:`write_shard` verified of a shard it wrote.

    Attributes
    ----------
    arrays : dict of str to ArrayInfo
        The record of every array.
    stored : StoredFiles or None
        For a local Zarr shard, the sha256 of every file as stored and the non-finite values of its float arrays
        (a format-2 manifest's ``stored``); None for the others.
    """

    arrays: dict[str, ArrayInfo]
    stored: StoredFiles | None


def _stored_files(path: str, arrays: dict[str, np.ndarray], written: dict[str, bytes]) -> StoredFiles:
    """The :class:`StoredFiles` of the local Zarr shard at ``path`` that :func:`_written_chunk_problems` has just
    found to be ``arrays`` encoded as ``written``: its metadata files hashed as they are on disk, its chunk files
    as the bytes compared with them."""
    files = {key.replace(os.sep, "/"): sha256_hex(data) for key, data in written.items()}
    for rel in ["zarr.json", *(f"{name}/zarr.json" for name in arrays)]:
        with open(os.path.join(path, *rel.split("/")), "rb") as f:
            files[rel] = sha256_hex(f.read())
    nonfinite = {
        name: int(a.size - np.count_nonzero(np.isfinite(a))) for name, a in arrays.items() if a.dtype.kind in "fc"
    }
    return StoredFiles(files=dict(sorted(files.items())), nonfinite=nonfinite)


def stored_problems(where: str, files: dict[str, bytes], stored: StoredFiles) -> list[str]:
    """The ways a shard's files as read (path in the shard, '/'-separated → bytes) differ from ``stored``: a file
    missing, one not recorded, one whose sha256 differs. Empty when they are the very files that were written."""

    def named(rel: str) -> str:
        return f"array {rel.split('/', 1)[0]!r} file {rel}" if "/" in rel else f"file {rel}"

    problems = [f"{where}: {named(rel)} missing" for rel in sorted(set(stored.files) - set(files))]
    extra = sorted(set(files) - set(stored.files))
    problems += [f"{where}: {named(rel)} was not written with the shard" for rel in extra]
    problems += [
        f"{where}: {named(rel)} does not match its sha256 in the manifest ({len(data)} bytes)"
        for rel, data in sorted(files.items())
        if rel in stored.files and sha256_hex(data) != stored.files[rel]
    ]
    return problems


def write_shard(
    store: OutputStore, shard_id: str, arrays: dict[str, np.ndarray], storage: StorageSpec, attrs: dict[str, Any]
) -> WrittenShard:
    """Write one shard, verify it by reading it back, and put it at :func:`shard_path`.

    A local Zarr shard is verified in one pass over what was just encoded: its metadata, and its chunk files
    against the encoded bytes (:func:`_written_chunk_problems`), then its files are hashed for the manifest
    (:class:`WrittenShard`); any other is decoded and hashed again.

    Parameters
    ----------
    store : OutputStore
        The job's output root.
    shard_id : str
        Stable shard id (letters, digits, ``.``, ``_``, ``-``).
    arrays : dict of str to ndarray
        Numeric or bool arrays sharing the first dimension N (N may be 0), e.g. ``depth (N, 32, 32, 1) float32``,
        ``label (N,) uint32``. Stored little-endian, C order.
    storage : StorageSpec
        Format, compression (``storage.codec``), level and datapoints per chunk.
    attrs : dict
        JSON-serialisable shard attributes (stored as Zarr group attributes or the HDF5 attribute ``attrs``).

    Returns
    -------
    WrittenShard
        The record of every array and, for a local Zarr shard, of every stored file, for the manifest.

    Raises
    ------
    ValueError
        For arrays or attrs a shard cannot hold.
    OutputError
        If writing fails with an OS error or the read-back differs; nothing is left at the shard path.
    """
    fmt = storage.format
    final = shard_path(shard_id, fmt)
    arrays = _checked_arrays(shard_id, arrays)
    try:
        # The JSON round trip makes both formats return the same attrs (tuples come back as lists).
        attrs = json.loads(json.dumps(attrs, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"shard {shard_id}: attrs are not JSON-serialisable: {exc}") from None
    infos = {name: ArrayInfo.of(a) for name, a in arrays.items()}
    # A stale target is a previous attempt that never got a manifest (the caller writes only those).
    rel = f"{TMP_DIR}/{shard_id}.{uuid.uuid4().hex}{FORMATS[fmt]}" if store.is_local else final
    if not store.is_local:
        store.remove(final)
    stored = None
    try:
        if fmt == "zarr" and store.is_local:
            written = _write_zarr(store, rel, arrays, storage, attrs)
            problems = _written_chunk_problems(store.local_path(rel), store.url(rel), arrays, written)
            if not problems:
                stored = _stored_files(store.local_path(rel), arrays, written)
        else:
            (_write_zarr if fmt == "zarr" else _write_hdf5)(store, rel, arrays, storage, attrs)
            problems = _problems(store, rel, fmt, infos)
        if problems:
            raise OutputError(store.url(final), "read-back verification failed: " + "; ".join(problems))
        if store.is_local:
            _fsync_tree(store.local_path(rel))
            store.remove(final)
            os.replace(store.local_path(rel), store.local_path(final))
    except BaseException as exc:
        store.remove(rel)
        if isinstance(exc, OSError):
            raise OutputError(store.url(final), f"cannot write shard: {os_reason(exc)}") from exc
        raise
    return WrittenShard(infos, stored)


def read_shard(store: OutputStore, shard_id: str, fmt: str) -> dict[str, np.ndarray]:
    """All arrays of a shard, by name (sorted), as numpy arrays. A shard that cannot be decoded (a truncated or
    damaged chunk, broken metadata) raises :class:`DamagedFile` naming it and the decoder's reason."""
    rel = shard_path(shard_id, fmt)
    try:
        if fmt == "zarr" and store.is_local:
            fast = _read_local_zarr(store.local_path(rel))
            if fast is not None:
                return fast
        with _open_arrays(store, rel, fmt) as (handles, _):
            return {name: np.asarray(handles[name][...]) for name in sorted(handles)}
    except Exception as exc:  # noqa: BLE001 - decoders raise anything on damaged bytes; this is where they end
        raise DamagedFile(
            store.url(rel), f"unreadable ({type(exc).__name__}: {exc}); `factory resume` regenerates it"
        ) from None


# The Zarr v3 arrays this module writes: regular chunks split along the first axis only, default "/" chunk
# keys, little-endian bytes, then zstd or gzip or nothing.
_FAST_CODECS = {("bytes",), ("bytes", "zstd"), ("bytes", "gzip")}
_DECODERS: dict[str, Callable[..., Any]] = {"zstd": numcodecs.Zstd().decode, "gzip": numcodecs.GZip().decode}


def fast_layout(meta: dict[str, Any]) -> bool:
    """Whether a zarr.json (parsed) describes an array in the layout this module writes: regular chunks split
    along the first axis only, default "/" chunk keys, little-endian bytes, then zstd or gzip or nothing."""
    codecs = tuple(c["name"] for c in meta.get("codecs", ()))
    chunks = meta["chunk_grid"]["configuration"]["chunk_shape"]
    return (
        meta.get("node_type") == "array"
        and codecs in _FAST_CODECS
        and meta["codecs"][0].get("configuration", {}).get("endian", "little") == "little"
        and meta["chunk_key_encoding"].get("configuration", {}).get("separator", "/") == "/"
        and list(chunks[1:]) == [max(1, d) for d in meta["shape"][1:]]
    )


def chunk_keys(meta: dict[str, Any]) -> list[str]:
    """The chunk file of every chunk of an array in :func:`fast_layout`, relative to the array folder, in order."""
    rows = meta["chunk_grid"]["configuration"]["chunk_shape"][0]
    tail = "".join("/0" for _ in meta["shape"][1:])
    return [f"c/{i}{tail}" for i in range(-(-meta["shape"][0] // rows))]


def decode_array(meta: dict[str, Any], chunks: Sequence[bytes | None], scratch: np.ndarray | None = None) -> np.ndarray:
    """The array of a zarr.json in :func:`fast_layout` from its stored chunks (in :func:`chunk_keys` order; None
    for a chunk that is not stored, which reads as the fill value). Raises ValueError on damaged bytes. A
    one-chunk array is a read-only view of the decoded bytes: with ``scratch`` (a uint8 buffer of at least one
    chunk's bytes) a view into it, valid until the buffer is reused. (Decoding into a buffer that is reused
    lets zstd run in parallel on several threads: a new multi-megabyte output per call serialises them on page
    faults and allocation, 1.3x on two threads against 1.8x.)"""
    codecs = tuple(c["name"] for c in meta["codecs"])
    chunk_shape = meta["chunk_grid"]["configuration"]["chunk_shape"]
    shape = meta["shape"]
    dtype = np.dtype(meta["data_type"]).newbyteorder("<")
    if len(chunks) == 1 and chunks[0] is not None:  # the usual shard: one chunk, decoded without a copy
        raw: Any = chunks[0]
        if len(codecs) == 2:
            size = int(np.prod(chunk_shape)) * dtype.itemsize
            out = scratch[:size] if scratch is not None and codecs[1] == "zstd" and len(scratch) >= size else None
            raw = _DECODERS[codecs[1]](raw, out) if out is not None else _DECODERS[codecs[1]](raw)
        return np.frombuffer(raw, dtype=dtype).reshape(chunk_shape)[: shape[0]]
    array = np.full(shape, meta["fill_value"], dtype=dtype)
    rows = chunk_shape[0]
    for i, raw in enumerate(chunks):
        if raw is None:
            continue
        if len(codecs) == 2:
            raw = _DECODERS[codecs[1]](raw)
        block = np.frombuffer(raw, dtype=dtype).reshape(chunk_shape)
        start = i * rows
        stop = min(start + rows, shape[0])
        array[start:stop] = block[: stop - start]
    return array


def _local_array_meta(path: str, name: str) -> dict[str, Any] | None:
    """The zarr.json of array ``name`` of the local shard ``path`` when it is in :func:`fast_layout`, else None.
    Raises OSError or ValueError when it cannot be read."""
    with open(os.path.join(path, name, "zarr.json"), encoding="utf-8") as f:
        meta = json.load(f)
    return meta if fast_layout(meta) else None


def read_local_array(folder: str) -> np.ndarray | None:
    """The array of a local Zarr array folder in :func:`fast_layout`, read straight from its chunk files; None
    when its layout is another (then zarr reads it). Raises OSError or ValueError when it cannot be read."""
    meta = _local_array_meta(os.path.dirname(folder), os.path.basename(folder))
    if meta is None:
        return None
    chunks: list[bytes | None] = []
    for key in chunk_keys(meta):
        try:
            with open(os.path.join(folder, key), "rb") as f:
                chunks.append(f.read())
        except FileNotFoundError:  # an all-fill chunk is not stored
            chunks.append(None)
    return decode_array(meta, chunks)


def _read_local_zarr(path: str) -> dict[str, np.ndarray] | None:
    """Read a local shard written by :func:`write_shard` straight from its chunk files, or None when its layout
    is not the one this module writes (then zarr reads it).

    zarr-python's per-array Python overhead (opening and decoding each of a shard's 13 arrays) costs several times
    the decompression itself (bench/bench_merge.py); merges read every shard, so they take this path. What it returns is
    checked by the callers against the manifest's sha256 like any other read.
    """
    out: dict[str, np.ndarray] = {}
    for name in sorted(os.listdir(path)):
        if not os.path.isfile(os.path.join(path, name, "zarr.json")):
            continue
        array = read_local_array(os.path.join(path, name))
        if array is None:
            return None
        out[name] = array
    return out or None


def read_shard_attrs(store: OutputStore, shard_id: str, fmt: str) -> dict[str, Any]:
    """The attrs a shard was written with."""
    with _open_arrays(store, shard_path(shard_id, fmt), fmt) as (_, attrs):
        return attrs


def stored_shard_problems(store: OutputStore, rel: str, stored: StoredFiles) -> list[str]:
    """The ways the Zarr shard folder ``rel`` of ``store`` differs from ``stored`` (:func:`stored_problems` over
    every file it holds); empty when it holds exactly the files that were written."""
    where = store.url(rel)
    if not store.is_dir(rel):
        return [f"{where}: shard missing"]
    try:
        files = {name: store.read_bytes(f"{rel}/{name}") for name in store.files(rel)}
    except OSError as exc:
        return [f"{where}: unreadable ({os_reason(exc)})"]
    except OutputError as exc:  # a file that is not a regular file
        return [str(exc)]
    return stored_problems(where, files, stored)


def verify_shard(
    store: OutputStore, shard_id: str, fmt: str, expected: dict[str, ArrayInfo], stored: StoredFiles | None = None
) -> list[str]:
    """Check a stored shard against its manifest records: a Zarr shard with ``stored`` (a format-2 manifest's)
    by hashing every file it holds, any other by decoding its arrays against ``expected``.

    Returns
    -------
    list of str
        One readable line per problem, each naming the shard: missing, unreadable (corrupt or truncated data),
        an array missing or unexpected, a shape or dtype mismatch, a checksum mismatch. Empty means the shard
        is exactly what was written. A deleted Zarr chunk reads as fill value, so it shows as a checksum mismatch
        (or, with ``stored``, as a missing file).
    """
    rel = shard_path(shard_id, fmt)
    if stored is None or fmt != "zarr":
        return _problems(store, rel, fmt, expected)
    return stored_shard_problems(store, rel, stored)


def clean_temporaries(store: OutputStore) -> int:
    """Remove what interrupted writers left under ``shards/.tmp``; returns how many entries were removed.

    Call it from the driver before scheduling. A task of a driver that was killed can still be writing there;
    an entry that changes while it is removed is left for the next clean-up (its writer's rename is harmless:
    shards are deterministic and only a manifest commits one).
    """
    removed = 0
    for name in store.list_dir(TMP_DIR):
        try:
            store.remove(f"{TMP_DIR}/{name}")
            removed += 1
        except OSError:
            continue
    return removed
