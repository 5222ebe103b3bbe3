"""Reads of a dataset's one-array fields checked block by block against checksums.json.

The concatenated layout (Zarr or HDF5) stores one array per field; checksums.json holds the digest of every
block of ``block_rows`` rows of it. :class:`VerifiedField` serves rows ``[start, stop)`` of such a field by
decoding the whole blocks that hold them and checking each against its digest, so a reader never hands out rows
that were edited in place, rewritten with zarr or h5py, or (an HDF5 virtual dataset whose source file is gone)
filled with zeros. The shard layout's arrays are checked the same way, shard by shard
(:class:`factory.datasets.shard_layout.ShardedField`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


class VerifiedField:
    """One field of ``num_rows`` rows whose reads are checked against block digests.

    Parameters
    ----------
    name : str
        The field, as messages name it.
    handle : zarr array or h5py dataset
        The stored array, shape (num_rows, ...); sliced by row ranges.
    digests : sequence of str
        The digest of each block of ``block_rows`` rows, in row order (checksums.json); its length must be the
        number of blocks.
    block_rows : int
        Rows per block (the last block may be shorter).
    digest : callable (numpy.ndarray) -> str
        The dataset format's block digest.
    error : callable (check, message) -> Exception
        What a mismatch raises: check "checksums" for a digest mismatch or unreadable bytes.
    where : str
        How messages name the dataset.
    """

    def __init__(
        self,
        name: str,
        handle: Any,
        digests: Sequence[str],
        block_rows: int,
        digest: Callable[[np.ndarray], str],
        error: Callable[[str, str], Exception],
        where: str,
    ) -> None:
        self.name, self._handle = name, handle
        self.dtype, self.shape = np.dtype(handle.dtype), tuple(handle.shape)
        self._digests, self._rows = tuple(digests), int(block_rows)
        self._digest, self._error, self._where = digest, error, where
        blocks = -(-self.shape[0] // self._rows)
        if len(self._digests) != blocks:
            raise error(
                "checksums", f"{where}: checksums.json has {len(self._digests)} block digests of {name!r}, not {blocks}"
            )
        # The last block checked: consecutive reads of parts of one block decode and hash it once.
        self._last: tuple[int, np.ndarray] | None = None
        self._lock = threading.Lock()

    def block(self, b: int) -> np.ndarray:
        """Rows of block ``b``, decoded and checked against its digest (``error`` otherwise)."""
        with self._lock:
            if self._last is not None and self._last[0] == b:
                return self._last[1]
        start, stop = b * self._rows, min((b + 1) * self._rows, self.shape[0])
        what = f"{self._where}: field {self.name!r} rows {start}–{stop}"
        try:
            rows = np.asarray(self._handle[start:stop])
        except Exception as exc:  # noqa: BLE001 - decoders raise anything on damaged bytes
            raise self._error("checksums", f"{what}: unreadable ({type(exc).__name__}: {exc})") from None
        if self._digest(rows) != self._digests[b]:
            raise self._error(
                "checksums",
                f"{what}: do not match their digest in checksums.json (changed after the merge, or an HDF5 source "
                "file moved or deleted; run `factory audit`)",
            )
        with self._lock:
            self._last = (b, rows)
        return rows

    def __getitem__(self, key: slice) -> np.ndarray:
        if not isinstance(key, slice) or key.step not in (None, 1):
            raise TypeError(f"{self._where}: field {self.name!r} is read by contiguous row ranges only")
        start, stop, _ = key.indices(self.shape[0])
        if stop <= start:
            return np.empty((0, *self.shape[1:]), dtype=self.dtype)
        first, last = start // self._rows, (stop - 1) // self._rows
        parts = [self.block(b) for b in range(first, last + 1)]
        offset = first * self._rows
        if len(parts) == 1:  # a copy: the caller may write to it, the checked block stays as it was read
            return parts[0][start - offset : stop - offset].copy()
        return np.concatenate(parts)[start - offset : stop - offset]
