"""Shard storage: write, read and verify throughput and bytes on disk per datapoint, one process, local disk.

One shard of 5,000 Dex-Net-like datapoints: 32×32 float32 depth patches of a tilted table with a smooth object
bump and 0.1 mm noise, 0/255 masks of the bump, 7-float poses, uint32 labels and float32 qualities. A write
includes the read-back verification and the fsyncs that make a committed shard durable. Verification is
measured both ways a resume can do it: decoding the arrays, and (local Zarr) hashing the stored files.
"""

from __future__ import annotations

import itertools
import tempfile

import numpy as np
from common import best_of, emit

from factory.core.layout import shard_path
from factory.core.spec import StorageSpec
from factory.core.storage import OutputStore
from factory.generation.shards import read_shard, verify_shard, write_shard

N = 5000
CONFIGS = [("zarr", "zstd"), ("hdf5", "lzf"), ("hdf5", "gzip"), ("zarr", "none"), ("hdf5", "none")]


def realistic_shard(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Arrays of one shard: depth (n, 32, 32, 1) f4, mask (n, 32, 32, 1) u1, pose (n, 7) f4, label (n,) u4,
    quality (n,) f4."""
    rng = np.random.default_rng(seed)
    yy, xx = (np.mgrid[0:32, 0:32].astype(np.float32) - 15.5) / 16.0
    table = rng.uniform(0.65, 0.75, (n, 1, 1)) + rng.uniform(-0.005, 0.005, (n, 2, 1, 1)).sum(axis=1) * xx
    centre = rng.uniform(-0.3, 0.3, (n, 2, 1, 1))
    radius = rng.uniform(0.3, 0.8, (n, 1, 1))
    r2 = ((xx - centre[:, 0]) ** 2 + (yy - centre[:, 1]) ** 2) / radius**2
    bump = rng.uniform(0.01, 0.04, (n, 1, 1)) * np.sqrt(np.clip(1.0 - r2, 0.0, None))
    depth = (table - bump + rng.normal(0.0, 1e-4, (n, 32, 32))).astype(np.float32)
    pose = np.column_stack(
        [
            rng.uniform(0, 600, (n, 2)),  # grasp centre in the image, px
            table[:, 0, 0] - bump.max(axis=(1, 2)),  # gripper depth, m
            rng.uniform(-np.pi, np.pi, n),  # grasp axis angle in the image, rad
            rng.uniform(0, 600, (n, 2)),  # object centre in the image, px
            rng.uniform(0.0, 0.05, n),  # grasp width, m
        ]
    ).astype(np.float32)
    return {
        "depth": depth[..., None],
        "mask": np.where(bump > 0, 255, 0).astype(np.uint8)[..., None],
        "pose": pose,
        "label": (rng.random(n) < 0.2).astype(np.uint32),
        "quality": rng.exponential(0.002, n).astype(np.float32),
    }


def main() -> None:
    arrays = realistic_shard(N)
    ids = itertools.count()
    for fmt, codec in CONFIGS:
        storage = StorageSpec(format=fmt, compression=codec)
        tags = {
            "format": fmt,
            "codec": codec,
            "level": storage.compression_level if codec in ("zstd", "gzip") else None,
            "datapoints": N,
            "chunk": 1000,
        }
        with tempfile.TemporaryDirectory(prefix="bench-storage-") as tmp:
            store = OutputStore(tmp)
            t = best_of(lambda: write_shard(store, f"s{next(ids)}", arrays, storage, {}))  # noqa: B023
            emit("storage", "write", N / t, "datapoints/s", **tags)
            written = write_shard(store, "r", arrays, storage, {})
            t = best_of(lambda: read_shard(store, "r", fmt))  # noqa: B023
            emit("storage", "read", N / t, "datapoints/s", **tags)
            t = best_of(lambda: verify_shard(store, "r", fmt, written.arrays))  # noqa: B023
            emit("storage", "verify", N / t, "datapoints/s", how="decoded", **tags)
            if written.stored is not None:  # a format-2 manifest's shard: its files hashed, as a resume checks it
                t = best_of(lambda: verify_shard(store, "r", fmt, written.arrays, written.stored))  # noqa: B023
                emit("storage", "verify", N / t, "datapoints/s", how="stored files", **tags)
            emit("storage", "size", store.nbytes(shard_path("r", fmt)) / N, "bytes/datapoint", **tags)


if __name__ == "__main__":
    main()
