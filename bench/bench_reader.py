"""Training reader throughput: datapoints/s through factory.datasets.reader's DataLoader, 0 and 2 spawned workers.

A synthetic merged Zarr dataset of 50,000 Dex-Net-like datapoints (bench_storage's tilted table with a smooth object
bump and 0.1 mm noise), chunks of 1000 rows compressed with the merge codec, image-wise 80/20 split. One epoch of
the train part in batches of 128 (depth image, gripper depth, label, quality, index). With workers, the first epoch
includes starting the spawned workers; the second epoch reuses them (persistent). For scale: a per-row read of
the same arrays (every row decompressing its chunk), the access pattern the reader avoids.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
from common import emit

N = 50_000
CHUNK = 1000
BATCH = 128
FIELDS = {
    "depth_ims_tf_table": ("float32", (32, 32, 1)),
    "obj_masks": ("uint8", (32, 32, 1)),
    "hand_poses": ("float32", (7,)),
    "robust_ferrari_canny": ("float32", ()),
    "obj_labels": ("uint32", ()),
}


def build(root: Path) -> None:
    """A merged-dataset folder as factory.datasets.merge lays it out (dataset.json, checksums.json, data.zarr,
    splits)."""
    import zarr
    from bench_storage import realistic_shard

    from factory.core.layout import ZARR_DATA
    from factory.datasets.dataset import save_split
    from factory.datasets.dataset_builder import seal_dataset
    from factory.datasets.merge import MERGED_CODEC

    root.mkdir(parents=True)
    group = zarr.open_group(str(root / ZARR_DATA), mode="w")
    arrays = {
        k: group.create_array(k, shape=(N, *s), dtype=dt, chunks=(CHUNK, *s), compressors=MERGED_CODEC, fill_value=0)
        for k, (dt, s) in FIELDS.items()
    }
    for start in range(0, N, 5000):
        a = realistic_shard(5000, seed=start)
        n = len(a["depth"])
        rows = slice(start, start + n)
        arrays["depth_ims_tf_table"][rows] = a["depth"]
        arrays["obj_masks"][rows] = a["mask"]
        arrays["hand_poses"][rows] = a["pose"]
        arrays["robust_ferrari_canny"][rows] = np.where(a["label"] > 0, a["quality"] + 0.002, a["quality"] * 0.5)
        arrays["obj_labels"][rows] = np.full(n, start // 5000, dtype=np.uint32)
    order = np.random.default_rng(0).permutation(N)
    save_split(root, "image_wise", order[: int(0.8 * N)], order[int(0.8 * N) :])
    meta = {
        "num_datapoints": N,
        "storage": {"format": "zarr", "path": ZARR_DATA, "chunk": CHUNK},
        "fields": {k: {"dtype": dt, "shape": list(s)} for k, (dt, s) in FIELDS.items()},
        "version_id": "bench",
        "config": {"quality": {"label_threshold": 0.002}},
        # One object per 5,000-row block, as obj_labels says: training keys its rows' objects by the shard rows.
        "shards": [
            {"shard_id": f"s{k}", "object_id": f"o{k}", "start": start, "count": min(5000, N - start)}
            for k, start in enumerate(range(0, N, 5000))
        ],
    }
    seal_dataset(root, meta)  # checksums.json and the split's digest: the reader checks both


def epoch(loader) -> tuple[int, float]:
    start, seen = time.perf_counter(), 0
    for batch in loader:
        seen += len(batch["index"])
    return seen, time.perf_counter() - start


def main() -> None:
    from factory.datasets.dataset import Dataset
    from factory.datasets.reader import make_loader

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        t0 = time.perf_counter()
        build(root)
        size = sum(p.stat().st_size for p in (root / "data.zarr").rglob("*") if p.is_file())
        emit("reader", "build_synthetic", time.perf_counter() - t0, "s", datapoints=N, bytes_on_disk=size)
        tags = {"datapoints": N, "chunk": CHUNK, "batch": BATCH, "split": "image_wise", "part": "train"}

        loader = make_loader(root, "image_wise", "train", batch_size=BATCH, num_workers=0)
        for e in range(2):
            loader.set_epoch(e)
            seen, t = epoch(loader)
            emit("reader", "epoch_throughput", seen / t, "datapoints/s", workers=0, epoch=e, seconds=t, **tags)
        emit("reader", "chunk_loads_per_epoch", loader.grasps.chunk_loads / 2, "chunks", workers=0, **tags)

        loader = make_loader(root, "image_wise", "train", batch_size=BATCH, num_workers=2)
        for e in range(3):
            loader.set_epoch(e)
            seen, t = epoch(loader)
            extra = {"includes_worker_start": e == 0}
            emit("reader", "epoch_throughput", seen / t, "datapoints/s", workers=2, epoch=e, seconds=t, **tags, **extra)
        del loader

        ds = Dataset(root)
        rows = np.random.default_rng(1).integers(0, N, 4 * BATCH)
        t0 = time.perf_counter()
        for r in rows.tolist():
            for field in ("depth_ims_tf_table", "hand_poses", "robust_ferrari_canny"):
                ds.read(field, r, r + 1)
        t = time.perf_counter() - t0
        emit("reader", "per_row_random_read_baseline", len(rows) / t, "datapoints/s", rows=len(rows), **tags)


if __name__ == "__main__":
    main()
