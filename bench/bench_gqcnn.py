"""gqcnn tensor layout: export and import throughput (import without the stats report), and bytes on disk per
datapoint (npz vs our Zarr).

The dataset is synthetic but shaped like ours: 20 objects × 5 stable poses × 10 images × 20 grasps = 20,000
datapoints; smooth rendered-looking 32×32 depth patches (a tilted table with a rounded object in front), 0/255
masks, labels in generation order, and per-image camera rows repeated over the image's grasps.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from common import emit

from factory.datasets.gqcnn.export import export_gqcnn
from factory.datasets.gqcnn.importer import import_gqcnn

OBJECTS, POSES, IMAGES, GRASPS = 20, 5, 10, 20


def synthetic(seed: int = 0) -> dict[str, np.ndarray]:
    """Datapoints with realistic content, in generation order (object, pose, image, grasp)."""
    rng = np.random.default_rng(seed)
    n = OBJECTS * POSES * IMAGES * GRASPS
    per_image = np.arange(n) // GRASPS
    obj = (np.arange(n) // (POSES * IMAGES * GRASPS)).astype(np.uint32)
    pose = (np.arange(n) // (IMAGES * GRASPS)).astype(np.uint32)
    yy, xx = np.mgrid[-1:1:32j, -1:1:32j].astype(np.float32)
    table = rng.uniform(0.6, 0.75, n).astype(np.float32)[:, None, None]
    tilt = rng.normal(0, 0.004, (n, 2)).astype(np.float32)
    radius = rng.uniform(0.35, 0.8, (n, 2)).astype(np.float32)
    height = rng.uniform(0.02, 0.06, n).astype(np.float32)[:, None, None]
    r2 = (xx / radius[:, :1, None]) ** 2 + (yy / radius[:, 1:, None]) ** 2
    inside = r2 < 1
    depth = table + tilt[:, :1, None] * xx + tilt[:, 1:, None] * yy - inside * height * np.sqrt(np.clip(1 - r2, 0, 1))
    free = (rng.random(n) < 0.8).astype(np.uint32)
    quality = (rng.exponential(0.0025, n) * free).astype(np.float32)
    intr = np.array([525.0, 525.0, 319.5, 239.5], np.float32)
    camera_rows = rng.normal(0, 0.3, (n // GRASPS, 7)).astype(np.float32)
    hand = np.stack(
        [
            rng.uniform(0, 480, n),
            rng.uniform(0, 640, n),
            table[:, 0, 0] - rng.uniform(0.0, 0.05, n),
            rng.uniform(0, 2 * np.pi, n),
            rng.normal(0, 100, n),
            rng.normal(0, 100, n),
            rng.uniform(20, 40, n),
        ],
        axis=1,
    ).astype(np.float32)
    return {
        "depth_ims_tf_table": depth.astype(np.float32)[..., None],
        "obj_masks": (inside.astype(np.uint8) * 255)[..., None],
        "hand_poses": hand,
        "robust_ferrari_canny": quality,
        "ferrari_canny": (quality * rng.uniform(0.5, 1.5, n)).astype(np.float32),
        "force_closure": (free * (rng.random(n) < 0.6)).astype(np.float32),
        "collision_free": free,
        "obj_labels": obj,
        "pose_labels": pose,
        "image_labels": per_image.astype(np.uint32),
        "grasp_ids": (np.arange(n) % 100).astype(np.uint32),
        "camera_intrs": np.tile(intr, (n, 1)),
        "camera_poses": camera_rows[per_image],
    }


def folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--workers", type=int, nargs="*", default=[1, 0], help="Thread counts (0: the default).")
    args = parser.parse_args()
    arrays = synthetic()
    n = len(arrays["hand_poses"])
    raw = sum(a.nbytes for a in arrays.values())
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        src = root / "src"
        src.mkdir()
        for name, a in arrays.items():  # a legacy flat layout, imported once to make our dataset
            for i, start in enumerate(range(0, n, 1000)):
                np.savez_compressed(src / f"{name}_{i:05d}.npz", a[start : start + 1000])
        import_gqcnn(src, root / "warm", progress=False, report=False)  # first use of zarr and the codecs, not timed
        for workers in args.workers:
            label = workers or "default"
            shutil.rmtree(root / "ds", ignore_errors=True)
            t = time.perf_counter()
            import_gqcnn(src, root / "ds", progress=False, workers=workers or None, report=False)
            emit("gqcnn", "import", n / (time.perf_counter() - t), "datapoints/s", datapoints=n, workers=label)
            shutil.rmtree(root / "out", ignore_errors=True)
            t = time.perf_counter()
            export_gqcnn(root / "ds", root / "out", progress=False, workers=workers or None)
            emit("gqcnn", "export", n / (time.perf_counter() - t), "datapoints/s", datapoints=n, workers=label)
        npz = folder_bytes(root / "out")
        depth = sum(p.stat().st_size for p in (root / "out" / "tensors").glob("depth_ims_tf_table_*.npz"))
        emit("gqcnn", "npz_bytes_per_datapoint", npz / n, "B", raw_bytes_per_datapoint=raw / n, datapoints=n)
        emit("gqcnn", "npz_depth_bytes_per_datapoint", depth / n, "B", raw=32 * 32 * 4)
        emit("gqcnn", "zarr_bytes_per_datapoint", folder_bytes(root / "ds" / "data.zarr") / n, "B", datapoints=n)


if __name__ == "__main__":
    main()
