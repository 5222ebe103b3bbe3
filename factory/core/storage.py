"""The output store: a job output's root (a local path or an fsspec URL), atomic file and JSON writes, and the errors
of reading it back. The shards written under it are :mod:`factory.generation.shards`.

A shard holds the datapoints of one (object, stable pose): named numpy arrays that share their first
dimension N (N may be 0), stored as one Zarr v3 group (``shards/<id>.zarr``) or one HDF5 file
(``shards/<id>.h5``).

Commit rule. A shard counts only once its manifest exists, and the manifest is written after the shard
(manifest-last; the manifests are written by the caller). :func:`write_shard` makes each shard whole before
it becomes visible: on a local root it writes under ``shards/.tmp/``, reads everything back, checks every
array's sha256 and renames the shard into place. Object stores cannot rename a directory atomically, so on a
remote root the shard is written at its final path and read back there, and only the manifest-last rule
keeps a half-written shard from counting. One writer per shard is the caller's guarantee; unique temporary
names only keep two attempts from writing into the same files.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import stat
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import fsspec
from fsspec.implementations.local import LocalFileSystem

from factory.core.errors import CorruptDataError, Refused


class OutputError(Refused, RuntimeError):
    """An output that cannot be used: unwritable, full, an unknown protocol, or data that did not read back.

    ``uri`` is the location concerned and ``reason`` says why; ``str()`` names both.
    """

    def __init__(self, uri: str, reason: str):
        # Both go to args so the exception survives the pickling Ray applies to task errors.
        super().__init__(uri, reason)
        self.uri = uri
        self.reason = reason

    def __str__(self) -> str:
        return f"output {self.uri}: {self.reason}"


class DamagedFile(CorruptDataError, OutputError, ValueError):
    """A file that is not what the factory wrote: a record that does not parse as its model
    (:class:`factory.core.formats.DamagedRecord`), or a shard that cannot be decoded or does not match its manifest.
    Also a ValueError, so code that treats an unreadable manifest as missing keeps doing so."""


def os_reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


def local_reason(path: str, exc: OSError) -> str:
    """Why a local ``path`` could not be made or written, in words: a component of it that is a file, not a folder
    (what ENOTDIR and EEXIST mean for a ``makedirs``), else the error's own text (no space left on device,
    read-only file system, permission denied)."""
    if exc.errno in (errno.ENOTDIR, errno.EEXIST):
        probe = os.path.abspath(path)
        while probe != os.path.dirname(probe):
            if os.path.lexists(probe) and not os.path.isdir(probe):
                return f"{probe} is a file, not a folder"
            probe = os.path.dirname(probe)
    return os_reason(exc)


def write_file_atomic(path: str | Path, data: bytes) -> None:
    """Write a local file so that readers see the old file or the whole new one, never a part: the data goes to
    ``<name>.<uuid>.partial`` in the same directory, is flushed and fsynced, then renamed over ``path``.
    Raises OSError (nothing is left behind)."""
    path = os.fspath(path)
    partial = f"{path}.{uuid.uuid4().hex}.partial"
    try:
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        fd = os.open(partial, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(partial, path)
    except BaseException:
        with _suppress_missing():
            os.remove(partial)
        raise


class OutputStore:
    """The root of a job's outputs: a local directory or an fsspec URL (``s3://bucket/job``, ``memory://job``).

    Every method takes a path relative to the root, with ``/`` separators; ``""`` is the root itself.

    Parameters
    ----------
    uri : str
        A local path (relative paths are made absolute) or an fsspec URL.

    Raises
    ------
    OutputError
        If the protocol is unknown or its fsspec backend is not installed.
    """

    def __init__(self, uri: str):
        self.uri = uri
        try:
            self._fs, root = fsspec.core.url_to_fs(uri)
        except (ValueError, ImportError) as exc:
            raise OutputError(uri, f"unusable location: {exc}") from None
        self._root = root.rstrip("/") or root

    @property
    def is_local(self) -> bool:
        """Whether the root is a directory of the local file system."""
        return isinstance(self._fs, LocalFileSystem)

    def _path(self, rel: str) -> str:
        parts = rel.split("/") if rel else []
        if rel.startswith("/") or any(p in ("", ".", "..") for p in parts):
            raise ValueError(f"not a relative path inside the output {self.uri}: {rel!r}")
        return "/".join([self._root, *parts])

    def local_path(self, rel: str) -> str:
        """The absolute local path of ``rel``; only for local stores."""
        if not self.is_local:
            raise ValueError(f"output {self.uri} is not local: {rel!r} has no local path")
        return self._path(rel)

    def url(self, rel: str) -> str:
        """Where ``rel`` lives, in the form the root was given: a local path, or a URL under the root URL."""
        if self.is_local:
            return self._path(rel)
        self._path(rel)  # validates rel
        return self.uri.rstrip("/") + "/" + rel if rel else self.uri

    def exists(self, rel: str) -> bool:
        """Whether a file or directory exists at ``rel``."""
        return os.path.exists(self._path(rel)) if self.is_local else self._fs.exists(self._path(rel))

    def read_bytes(self, rel: str) -> bytes:
        """The content of the file at ``rel``; FileNotFoundError if there is none, :class:`OutputError` naming it
        when it is a directory or not a regular file (a FIFO would block the reader for ever)."""
        if self.is_local:
            path = Path(self._path(rel))
            mode = path.stat().st_mode
            if stat.S_ISDIR(mode):
                raise OutputError(self.url(rel), "is a directory, not a file")
            if not stat.S_ISREG(mode):
                raise OutputError(self.url(rel), "is not a regular file (a FIFO, socket or device), so it is not read")
            return path.read_bytes()
        return self._fs.cat_file(self._path(rel))

    def write_bytes_atomic(self, rel: str, data: bytes) -> None:
        """Write ``data`` to ``rel`` so that readers see the old file or the whole new one, never a part.

        Locally the data goes to ``<name>.<uuid>.partial`` in the same directory, is flushed and fsynced,
        then renamed over ``rel`` (the rename is atomic within one file system). On an object store one PUT
        makes the object visible whole or not at all; a commit that spans several objects is atomic only
        through the manifest-last rule.

        Raises
        ------
        OutputError
            If the file cannot be written (the reason names the OS error, e.g. no space left on device).
        """
        path = self._path(rel)
        if not self.is_local:
            try:
                self._fs.pipe_file(path, data)
            except OSError as exc:
                raise OutputError(self.url(rel), f"cannot write: {os_reason(exc)}") from exc
            return
        try:
            write_file_atomic(path, data)
        except OSError as exc:
            raise OutputError(self.url(rel), f"cannot write: {os_reason(exc)}") from exc

    def write_json_atomic(self, rel: str, obj: Any) -> None:
        """Write ``obj`` as JSON (sorted keys, indent 2, no NaN, trailing newline) with :meth:`write_bytes_atomic`."""
        text = json.dumps(obj, sort_keys=True, indent=2, allow_nan=False, ensure_ascii=False) + "\n"
        self.write_bytes_atomic(rel, text.encode("utf-8"))

    def list_dir(self, rel: str) -> list[str]:
        """The sorted names in the directory ``rel``; ``[]`` if it does not exist."""
        path = self._path(rel)
        try:
            if self.is_local:
                return sorted(os.listdir(path))
            return sorted(p.rstrip("/").rsplit("/", 1)[-1] for p in self._fs.ls(path, detail=False))
        except (FileNotFoundError, NotADirectoryError):
            return []

    def files(self, rel: str) -> list[str]:
        """Every file in the tree at ``rel``, as sorted '/'-separated paths relative to it; ``[]`` if it does not
        exist."""
        path = self._path(rel)
        if self.is_local:
            found = [
                os.path.relpath(os.path.join(d, f), path).replace(os.sep, "/")
                for d, _, names in os.walk(path)
                for f in names
            ]
        else:
            try:
                found = [p[len(path) :].lstrip("/") for p in self._fs.find(path)]
            except FileNotFoundError:
                found = []
        return sorted(found)

    def remove(self, rel: str) -> None:
        """Remove the file or directory tree at ``rel``; nothing happens if it does not exist."""
        path = self._path(rel)
        if not self.is_local:
            if self._fs.exists(path):
                self._fs.rm(path, recursive=True)
            return
        with _suppress_missing():
            if os.path.isdir(path) and not os.path.islink(path):
                shutil.rmtree(path)
            else:
                os.remove(path)

    def nbytes(self, rel: str) -> int:
        """Total size in bytes of the file, or of all files in the tree, at ``rel``."""
        path = self._path(rel)
        if not self.exists(rel):
            raise FileNotFoundError(f"no file or directory at {self.url(rel)}")
        if not self.is_local:
            return int(self._fs.du(path, total=True))
        if not os.path.isdir(path):
            return os.path.getsize(path)
        return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(path) for f in files)

    def check_writable(self) -> None:
        """Create the root if needed (locally), then write and remove a probe file.

        An object store has no directories to create: the probe is written straight under the root, so a missing
        bucket is refused rather than created (s3fs's ``makedirs`` would create it).

        Raises
        ------
        OutputError
            With the reason: permission denied, no space left on device, a path component that is a file; on an
            object store also a missing bucket, no credentials, or a read-only protocol.
        """
        probe = f".write-probe.{uuid.uuid4().hex}"
        if not self.is_local:
            try:
                self._fs.pipe_file(self._path(probe), b"probe")
                self._fs.rm_file(self._path(probe))
            # Not only OSError: botocore's NoCredentialsError and a read-only protocol's NotImplementedError are
            # not, and every failure of the probe means the same thing here.
            except Exception as exc:
                raise OutputError(self.uri, f"not writable: {os_reason(exc)}") from exc
            return
        try:
            os.makedirs(self._root, exist_ok=True)
            fd = os.open(self._path(probe), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            try:
                os.write(fd, b"probe")
                os.fsync(fd)
            finally:
                os.close(fd)
            self.remove(probe)
        except OSError as exc:
            raise OutputError(self.uri, f"not writable: {local_reason(self._root, exc)}") from exc

    def remove_empty_root(self) -> None:
        """Remove the root if it is an empty local directory: what a refused first run leaves (an object store has
        no directories)."""
        if self.is_local:
            with contextlib.suppress(OSError):  # not empty, or gone: either way nothing to remove
                os.rmdir(self._root)

    # -- for dataset locations (factory.datasets.dataset) --------------------------------------------------------------

    def is_dir(self, rel: str) -> bool:
        """Whether ``rel`` is a directory (on an object store: a prefix with objects under it)."""
        path = self._path(rel)
        return os.path.isdir(path) if self.is_local else self._fs.isdir(path)

    def parent(self) -> tuple[OutputStore, str]:
        """The store of the folder that holds the root, and the root's name in it (for a lock beside the root)."""
        if self.is_local:
            return OutputStore(os.path.dirname(self._root)), os.path.basename(self._root)
        base, _, name = self.uri.rstrip("/").rpartition("/")
        if not name or base.endswith(":/"):
            raise OutputError(self.uri, "a bucket's root cannot be a dataset; name a prefix inside the bucket")
        return OutputStore(base), name

    def zarr_store(self, rel: str, read_only: bool, cache_dir: str | Path | None = None) -> Any:
        """A zarr v3 store over ``rel``: ``LocalStore`` locally, else ``FsspecStore``. ``cache_dir`` (remote only):
        every object read is fetched whole into that local folder once and read from there after (fsspec's
        ``simplecache``, which never asks the store again: only for data that never changes)."""
        from zarr.storage import FsspecStore, LocalStore

        if self.is_local:
            return LocalStore(self.local_path(rel), read_only=read_only)
        if cache_dir is None:
            return FsspecStore.from_url(self.url(rel), read_only=read_only)
        # zarr drives the filesystem from its own event loop: both layers must be asynchronous instances.
        remote, _ = fsspec.core.url_to_fs(self.uri, asynchronous=True)
        cached = fsspec.filesystem("simplecache", fs=remote, cache_storage=os.fspath(cache_dir), asynchronous=True)
        return FsspecStore(cached, path=self._path(rel), read_only=read_only)

    def put_tree(self, local_dir: str | Path, rel: str, last: str | None = None) -> None:
        """Copy the local folder ``local_dir`` to ``rel`` file by file, ``last`` (a path inside it) at the end: the
        file whose presence says the copy is whole.

        Raises
        ------
        OutputError
            If a file cannot be written.
        """
        local_dir = os.fspath(local_dir)
        files = sorted(
            os.path.relpath(os.path.join(d, f), local_dir).replace(os.sep, "/")
            for d, _, names in os.walk(local_dir)
            for f in names
        )
        if last is not None:
            files = [f for f in files if f != last] + [last]
        for f in files:
            with open(os.path.join(local_dir, f), "rb") as handle:
                self.write_bytes_atomic(f"{rel}/{f}" if rel else f, handle.read())

    def get_tree(self, rel: str, local_dir: str | Path) -> None:
        """Copy the folder ``rel`` into the local folder ``local_dir`` (created). FileNotFoundError if absent."""
        if not self.is_dir(rel):
            raise FileNotFoundError(f"no folder at {self.url(rel)}")
        self._fs.get(self._path(rel).rstrip("/") + "/", os.fspath(local_dir).rstrip("/") + "/", recursive=True)


@contextmanager
def _suppress_missing() -> Iterator[None]:
    try:
        yield
    except FileNotFoundError:
        pass
