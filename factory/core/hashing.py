"""Canonical encodings and content hashes used for config hashes, shard ids, array digests and provenance."""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys, no whitespace and no NaN: equal values give equal strings."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False)


def sha256_hex(data: str | bytes) -> str:
    """Hex sha256 of ``data`` (a str is encoded as UTF-8)."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    return hashlib.sha256(data).hexdigest()


def array_digest(a: Any) -> str:
    """Hex sha256 of an array's dtype, shape and C-order little-endian bytes: the one digest of shard manifests,
    a dataset's block checksums and its split checksums.

    Equal arrays give equal digests whatever their memory layout or byte order; arrays that differ in dtype or
    shape (even with the same bytes) do not. ``a`` is anything :func:`numpy.asarray` takes.
    """
    c = np.asarray(a)
    # np.asarray with order="C" keeps a 0-d array 0-d (np.ascontiguousarray would make it shape (1,)).
    c = np.asarray(c, dtype=c.dtype.newbyteorder("<"), order="C")
    h = hashlib.sha256(json.dumps({"dtype": c.dtype.str, "shape": list(c.shape)}, sort_keys=True).encode())
    h.update(b"\0")
    h.update(c.reshape(-1).view(np.uint8).data)
    return h.hexdigest()
