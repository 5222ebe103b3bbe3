"""The physical ceiling of each generation stage on this machine, beside what a job needs of it per datapoint.

One procedural object at the ``dexnet2`` settings is analysed and every stable pose of it rendered and cut, in
this process, as a job would; its largest shard's arrays, its wrench sets and renders are the "typical" inputs
of each measurement, and its counts (renders, shards, Qhull calls per datapoint) the job's needs:

- one depth render with the renderer the job uses (``render.backend`` auto): the whole 600×600 frame and the
  object's footprint block (what the job renders), each per render, renders per datapoint from the object;
- sha256 (:func:`factory.core.hashing.array_digest`) and zstd at the spec's level, compress and decompress, over the
  shard's arrays (one pass each), and one fsync of a small file (a shard commits one per file and directory);
- one scipy ConvexHull (Qhull) in 6-D of a wrench set of the object's grasps, hulls per datapoint the Qhull
  calls of its grasp stage (the robust samples whose contacts hold, and the deterministic ε) / its datapoints;
- the 32×32 grasp-image cut, per grasp;
- numpy memcpy bandwidth (a 64 MB copy).

Each line gives ``value`` (seconds per call, or GB/s) with ``per_datapoint`` (calls a job needs per datapoint)
and ``ceiling_datapoints_per_s`` (one core doing nothing but that stage). Usage:
``python bench/bench_ceilings.py [--object-index 0]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile

import numcodecs
import numpy as np
from common import best_of, emit
from scipy.spatial import ConvexHull

from factory.core.hashing import array_digest
from factory.core.layout import shard_path
from factory.core.spec import parse_spec
from factory.core.storage import OutputStore
from factory.generation.job_plan import object_rng
from factory.generation.objects import object_sources, prepare_object
from factory.generation.shards import write_shard
from workers.grasps import quality
from workers.grasps.analysis import analyse_object
from workers.grasps.quality import WrenchModel, grasp_matrices
from workers.images.camera import sample_cameras
from workers.images.datapoints import pose_datapoints
from workers.images.patches import grasp_images
from workers.images.projection import project_grasps
from workers.images.rendering import crop_camera, make_renderer

_QHULL_OPTIONS = "Q0"  # as workers.grasps.quality


def _per_call(fn, calls: int, repeats: int = 3) -> float:
    """Fastest of ``repeats`` timings of ``calls`` calls of ``fn``, per call, seconds."""
    return best_of(lambda: [fn() for _ in range(calls)], repeats) / calls


def _emit(metric: str, seconds: float, per_datapoint: float, **extra: object) -> None:
    emit(
        "ceilings",
        metric,
        seconds,
        "s",
        per_datapoint=round(per_datapoint, 6),
        seconds_per_datapoint=round(seconds * per_datapoint, 9),
        ceiling_datapoints_per_s=round(1.0 / (seconds * per_datapoint), 1) if seconds * per_datapoint else None,
        **extra,
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--object-index", type=int, default=0)
    args = parser.parse_args()
    spec = parse_spec({"name": "dexnet2", "seed": 20170712, "objects": {"count": args.object_index + 1}})
    source = object_sources(spec)[args.object_index]
    prepared, poses = prepare_object(source, spec)
    # Count the Qhull calls of the object's grasp stage: samples whose contacts fail never reach Qhull.
    hulls = 0
    hull = quality.epsilon_from_wrenches

    def counted(G: np.ndarray) -> float:
        nonlocal hulls
        hulls += 1
        return hull(G)

    quality.epsilon_from_wrenches = counted
    try:
        analysis = analyse_object(prepared.mesh, spec, object_rng(spec.seed, prepared.content_hash), poses=poses)
    finally:
        quality.epsilon_from_wrenches = hull
    c = spec.camera
    renderer = make_renderer(spec.render.backend, c.width_px, c.height_px, c.z_near_m, c.z_far_m)
    object_points = 0
    arrays: dict[str, np.ndarray] = {}
    for k in range(len(analysis.poses.transforms)):  # every pose's shard, as the job makes them
        renderer.set_object(prepared.mesh, analysis.poses.transforms[k])
        points = pose_datapoints(analysis, k, 0, spec, renderer, np.random.default_rng(k))
        object_points += len(points)
        if len(points) > len(next(iter(arrays.values()), ())):
            arrays = points.arrays  # the largest shard's bytes stand for a shard's
    renderer.set_object(prepared.mesh, analysis.poses.transforms[0])
    object_points = max(object_points, 1)
    shards = len(analysis.poses.transforms)
    emit(
        "ceilings",
        "object_datapoints",
        object_points,
        "datapoints",
        shards=shards,
        images_per_shard=c.images_per_stable_pose,
        qhull_calls=hulls,
        object=source.object_id,
    )

    # Renders: the full frame, and the footprint block the job renders.
    cameras = sample_cameras(c, 8, np.random.default_rng(2))
    renders_per_point = c.images_per_stable_pose * shards / object_points
    full = crop_camera(cameras[0], slice(0, c.height_px), slice(0, c.width_px))
    renderer.object_depth(full)
    _emit(
        "render_full_frame",
        _per_call(lambda: renderer.object_depth(full), 10),
        renders_per_point,
        backend=renderer.backend,
        vendor=renderer.vendor,
        px=[c.height_px, c.width_px],
    )
    block = renderer._footprint(cameras[0])
    if block is not None:
        cam = crop_camera(cameras[0], *block)
        renderer.object_depth(cam)
        _emit(
            "render_footprint_block",
            _per_call(lambda: renderer.object_depth(cam), 20),
            renders_per_point,
            backend=renderer.backend,
            px=[int(block[0].stop - block[0].start), int(block[1].stop - block[1].start)],
        )

    # The shard's bytes: sha256, zstd at the spec's level, fsync.
    nbytes = sum(a.nbytes for a in arrays.values())
    shard_per_point = shards / object_points
    _emit(
        "sha256_shard",
        best_of(lambda: [array_digest(a) for a in arrays.values()], 5),
        shard_per_point,
        shard_bytes=nbytes,
    )
    zstd = numcodecs.Zstd(level=spec.storage.compression_level)
    _emit(
        "zstd_compress_shard",
        best_of(lambda: [zstd.encode(a) for a in arrays.values()], 5),
        shard_per_point,
        level=spec.storage.compression_level,
        shard_bytes=nbytes,
    )
    compressed = [zstd.encode(a) for a in arrays.values()]
    _emit(
        "zstd_decompress_shard",
        best_of(lambda: [zstd.decode(b) for b in compressed], 5),
        shard_per_point,
        compressed_bytes=sum(len(b) for b in compressed),
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "f")

        def write_and_fsync() -> None:
            with open(path, "wb") as f:
                f.write(b"x" * 4096)
                f.flush()
                os.fsync(f.fileno())

        # A shard commits after an fsync of each of its files and directories.
        store = OutputStore(os.path.join(tmp, "job"))
        write_shard(store, "s", arrays, spec.storage, {})
        entries = sum(1 + len(files) for _, _, files in os.walk(store.local_path(shard_path("s", "zarr"))))
        _emit(
            "fsync_small_file",
            _per_call(write_and_fsync, 20),
            entries * shard_per_point,
            files_and_dirs_per_shard=entries,
        )

    # One Qhull in 6-D of a typical wrench set (the object's grasps at the quality settings).
    g, q = analysis.grasps, spec.quality
    jaw = np.stack([g.axes, -g.axes], axis=1)
    model = WrenchModel(q.num_cone_faces, q.soft_fingers, spec.gripper.finger_radius_m, q.torque_scaling)
    G, ok = grasp_matrices(g.contacts, g.normals, jaw, np.zeros((len(g), 3)), np.full(len(g), q.friction_coef), model)
    sets = G[ok] if ok.any() else G
    hulls_per_point = hulls / object_points
    i = iter(range(10**9))
    _emit(
        "qhull_6d",
        _per_call(lambda: ConvexHull(sets[next(i) % len(sets)].T, qhull_options=_QHULL_OPTIONS), 200),
        hulls_per_point,
        wrenches=sets.shape[2],
        grasps=len(g),
    )

    # The 32×32 cut, per grasp, from the whole rendered frame.
    images = renderer.render(cameras[0])
    seen = project_grasps(analysis.per_pose[0].T_table_grasp, cameras[0], spec.gripper.max_width_m)
    keep = np.flatnonzero(seen.in_image)
    if len(keep):
        centers, angles = seen.center_rc[keep], seen.angle[keep]
        p = spec.patch
        t = best_of(lambda: grasp_images(images.depth, images.mask, centers, angles, p.crop_px, p.final_px), 5)
        _emit("patch_cut_32", t / len(keep), 1.0, grasps_per_call=len(keep))

    # numpy memcpy bandwidth.
    src = np.ones(64 * 2**20, dtype=np.uint8)
    dst = np.empty_like(src)
    t = best_of(lambda: np.copyto(dst, src), 5)
    emit("ceilings", "memcpy_bandwidth", src.nbytes / t / 1e9, "GB/s", bytes=src.nbytes)
    emit("ceilings", "note", 0, "", text="value = seconds per call; ceiling = one core doing only that stage")
    renderer.close()


if __name__ == "__main__":
    main()
