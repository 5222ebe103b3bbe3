"""``.npy`` arrays handed to the factory by a user: the header is read first, so a damaged or hostile one (an
object dtype, a shape of 10¹⁰ values) is refused before anything is allocated or unpickled."""

from __future__ import annotations

import math
from pathlib import Path
from typing import IO

import numpy as np


def read_npy_header(f: IO[bytes]) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) of the .npy stream ``f`` from its header, leaving ``f`` at the data; ValueError for an
    unreadable header, an unknown format version or a dtype holding Python objects."""
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
    elif version in ((2, 0), (3, 0)):
        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
    else:
        raise ValueError(f"unsupported .npy format version {version}")
    if dtype.hasobject:
        raise ValueError(f"dtype {dtype} holds Python objects (pickles are never loaded)")
    return tuple(shape), dtype


def load_npy(path: Path, max_bytes: int) -> np.ndarray:
    """The array of the .npy file ``path``, refused (ValueError, saying why) when its header declares more than
    ``max_bytes`` of data or cannot be read."""
    with open(path, "rb") as f:
        shape, dtype = read_npy_header(f)
        declared = math.prod(shape) * dtype.itemsize
        if declared > max_bytes:
            raise ValueError(
                f"its header declares {dtype} {shape}, {declared / 2**20:,.0f} MiB, more than the "
                f"{max_bytes / 2**20:,.0f} MiB such an array may take (a damaged or hostile header?)"
            )
        f.seek(0)
        return np.load(f, allow_pickle=False)
