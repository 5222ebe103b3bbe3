"""Dataset statistics: compute_stats throughput and write_report wall time on a synthetic merged dataset.

A Zarr dataset folder of N datapoints in blocks of 1,000 rows (the default ``datapoints_per_chunk``), 1,000
shards of N / 1,000 rows over 200 objects in 5 families: robust ε is 0 for about 60 % of rows and log-uniform in
[1e-4, 3e-2] otherwise, as compressed by merge (Blosc zstd, bit-shuffle). The depth images are left unwritten
(read as zeros): write_report reads only the gallery's blocks of them.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr
from common import best_of, emit

from factory.datasets.dataset import open_dataset
from factory.datasets.dataset_builder import seal_dataset
from factory.datasets.report.writer import write_report
from factory.datasets.statistics import compute_stats

N = int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000
CHUNK = 1000
SHARDS = 1000
CODEC = zarr.codecs.BloscCodec(cname="zstd", clevel=1, shuffle="bitshuffle")


def build(root: Path) -> None:
    rng = np.random.default_rng(0)
    cf = (rng.random(N) < 0.5).astype(np.uint32)
    eps = np.where(rng.random(N) < 0.8, 10.0 ** rng.uniform(-4, np.log10(3e-2), N), 0.0).astype(np.float32) * cf
    group = zarr.open_group(str(root / "data.zarr"), mode="w")
    for name, a in (("robust_ferrari_canny", eps), ("collision_free", cf)):
        group.create_array(name, shape=a.shape, dtype=a.dtype, chunks=(CHUNK,), compressors=CODEC)[:] = a
    group.create_array("depth_ims_tf_table", shape=(N, 32, 32, 1), dtype="float32", chunks=(CHUNK, 32, 32, 1))
    per = N // SHARDS
    shards = [
        {
            "shard_id": f"s{i}",
            "object_id": f"p{i // 5:05d}",
            "object_label": i // 5,
            "family": ("box", "cylinder", "mug", "torus", "blob")[(i // 5) % 5],
            "pose_index": i % 5,
            "pose_label": i,
            "start": i * per,
            "count": per if i < SHARDS - 1 else N - i * per,
        }
        for i in range(SHARDS)
    ]
    meta = {
        "version_id": "bench",
        "name": "bench",
        "config": {"name": "bench", "seed": 0},
        "num_datapoints": N,
        "fields": {
            "robust_ferrari_canny": {"dtype": "float32", "shape": []},
            "collision_free": {"dtype": "uint32", "shape": []},
            "depth_ims_tf_table": {"dtype": "float32", "shape": [32, 32, 1]},
        },
        "storage": {"format": "zarr", "path": "data.zarr", "chunk": CHUNK},
        "shards": shards,
        "splits": {},
    }
    seal_dataset(root, meta)  # checksums.json: every reader checks the blocks it decodes


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="bench-stats-") as tmp:
        root = Path(tmp)
        build(root)
        tags = {"datapoints": N, "chunk": CHUNK, "shards": SHARDS}
        with open_dataset(root) as ds:
            t = best_of(lambda: compute_stats(ds))
        emit("stats", "compute_stats", N / t, "datapoints/s", **tags)
        start = time.perf_counter()
        write_report(root)
        emit("stats", "write_report", time.perf_counter() - start, "s", **tags)


if __name__ == "__main__":
    main()
