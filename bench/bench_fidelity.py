"""Fidelity to Dex-Net 2.0: positive and collision-free fractions per family, datapoints per object and the
robust-ε distribution, from the grasp stage of a job's objects (no rendering).

For each object (prepared, with its stable poses, exactly as a job prepares it): sample grasps, robust
Ferrari–Canny and collision in every stable pose with the job's own generator, then draw the pose's
``images_per_stable_pose`` cameras and count the aligned grasps whose centre falls in each view: that is the
pose's datapoint count, and every datapoint of a grasp carries that grasp's label. Camera draws use their own
generator, so counts match a job's in distribution, not row for row.

Dataset-size diagnosis: besides the kept poses, the poses trimesh finds with p > min_probability before
merging and before the per-object cap are counted, with the aligned (pose, grasp) pairs they would add, so
the gap to Dex-Net's ≈4,470 datapoints per object can be split into its causes.

Figures print as JSON lines; ``--png`` writes the ε histogram (δ marked) and the per-family fractions.
Usage: ``python bench/bench_fidelity.py [--job dexnet2] [--objects 200] [--workers 2] [--png FILE]``.
"""

from __future__ import annotations

import argparse
import multiprocessing
from collections import defaultdict
from typing import Any

import numpy as np
from common import emit

from factory.core.presets import resolve_job
from factory.core.seeding import rng_for
from factory.core.spec import JobSpec, load_spec
from factory.generation.job_plan import object_rng
from factory.generation.objects import object_sources, prepare_object
from workers.grasps.analysis import analyse_object
from workers.grasps.collision import GraspCollisionChecker
from workers.images.camera import sample_cameras
from workers.images.projection import project_grasps
from workers.objects.mesh_prep import MeshError
from workers.objects.stable_poses import compute_stable_poses

DEXNET2_DATAPOINTS_PER_OBJECT = 6.7e6 / 1500
DEXNET2_POSITIVE_FRACTION = 0.212


def _object_figures(args: tuple[JobSpec, Any]) -> dict[str, Any] | None:
    """Counts of one object; None when its mesh is quarantined."""
    spec, source = args
    try:
        prepared, poses = prepare_object(source, spec)
    except MeshError:
        return None
    analysis = analyse_object(prepared.mesh, spec, object_rng(spec.seed, prepared.content_hash), poses=poses)
    delta = spec.quality.label_threshold
    robust = analysis.robust_ferrari_canny
    datapoints = positives = free = aligned_pairs = 0
    for k, pose in enumerate(analysis.per_pose):
        aligned = np.flatnonzero(pose.aligned)
        aligned_pairs += len(aligned)
        labels = analysis.labels(k, delta)[aligned]
        cameras = sample_cameras(spec.camera, spec.camera.images_per_stable_pose, rng_for(0, source.object_id, str(k)))
        for i in range(len(cameras)):
            seen = project_grasps(pose.T_table_grasp[aligned], cameras[i], spec.gripper.max_width_m).in_image
            datapoints += int(seen.sum())
            positives += int(labels[seen].sum())
            free += int(pose.collision_free[aligned][seen].sum())

    # Every pose trimesh finds above the probability floor, unmerged and uncapped, and its aligned pairs.
    unmerged_spec = spec.stable_poses.model_copy(update={"merge_tolerance": 0.0, "max_per_object": 1000})
    unmerged = compute_stable_poses(prepared.mesh, unmerged_spec, prepared.center_of_mass)
    checker = GraspCollisionChecker(prepared.mesh, spec.gripper, spec.collision)
    unmerged_pairs = sum(int(checker.align(T, analysis.grasps.axes)[1].sum()) for T in unmerged.transforms)
    return {
        "family": source.family or "(imported)",
        "grasps": len(analysis.grasps),
        "robust": robust.tolist(),
        "poses": len(poses),
        "poses_unmerged": len(unmerged),
        "aligned_pairs": aligned_pairs,
        "aligned_pairs_unmerged": unmerged_pairs,
        "datapoints": datapoints,
        "positives": positives,
        "collision_free": free,
    }


def _summary(rows: list[dict[str, Any]], images: int) -> dict[str, float]:
    n = max(len(rows), 1)
    total = sum(r["datapoints"] for r in rows)
    robust = np.concatenate([np.asarray(r["robust"]) for r in rows]) if rows else np.zeros(0)
    return {
        "objects": len(rows),
        "datapoints_per_object": total / n,
        "positive_fraction": sum(r["positives"] for r in rows) / max(total, 1),
        "collision_free_fraction": sum(r["collision_free"] for r in rows) / max(total, 1),
        "grasps_per_object": sum(r["grasps"] for r in rows) / n,
        "poses_per_object": sum(r["poses"] for r in rows) / n,
        "poses_unmerged_per_object": sum(r["poses_unmerged"] for r in rows) / n,
        "aligned_pairs_per_object": sum(r["aligned_pairs"] for r in rows) / n,
        "datapoints_per_object_unmerged": images * sum(r["aligned_pairs_unmerged"] for r in rows) / n,
        "robust_above_delta": float(np.mean(robust > 0.002)) if len(robust) else 0.0,
    }


def _plot(rows: list[dict[str, Any]], families: dict[str, dict[str, float]], delta: float, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robust = np.concatenate([np.asarray(r["robust"]) for r in rows])
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 4.8))
    positive = robust[robust > 0]
    bins = np.logspace(np.log10(max(positive.min(), 1e-6)), np.log10(positive.max()), 60) if len(positive) else 10
    left.hist(positive, bins=bins, color="tab:blue")
    left.set_xscale("log")
    left.axvline(delta, color="tab:red", label=f"δ = {delta:g}")
    left.set_title(f"robust ε of {len(robust):,} grasps ({np.mean(robust == 0):.0%} exactly 0, not shown)")
    left.set_xlabel("robust Ferrari–Canny ε")
    left.legend()
    names = sorted(families)
    x = np.arange(len(names))
    right.bar(x - 0.2, [families[f]["positive_fraction"] for f in names], 0.4, label="positive")
    right.bar(x + 0.2, [families[f]["collision_free_fraction"] for f in names], 0.4, label="collision-free")
    right.axhline(DEXNET2_POSITIVE_FRACTION, color="tab:red", linestyle="--", label="Dex-Net 2.0 positives")
    right.set_xticks(x, names, rotation=45, ha="right")
    right.set_title("fraction of datapoints, by family")
    right.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--job", default="dexnet2", help="Preset name or job spec file.")
    parser.add_argument("--objects", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--png", default=None, help="Write the ε histogram and per-family fractions here.")
    args = parser.parse_args()
    spec = load_spec(resolve_job(args.job))
    spec = spec.model_copy(update={"objects": spec.objects.model_copy(update={"count": args.objects})})
    sources = object_sources(spec)
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        results = pool.map(_object_figures, [(spec, s) for s in sources], chunksize=1)
    rows = [r for r in results if r is not None]
    images = spec.camera.images_per_stable_pose
    overall = _summary(rows, images)
    emit(
        "fidelity",
        "positive_fraction",
        overall.pop("positive_fraction"),
        "fraction",
        family="all",
        dexnet2_reported=DEXNET2_POSITIVE_FRACTION,
        quarantined=len(results) - len(rows),
        **overall,
    )
    emit(
        "fidelity",
        "datapoints_per_object",
        overall["datapoints_per_object"],
        "datapoints",
        family="all",
        dexnet2_reported=round(DEXNET2_DATAPOINTS_PER_OBJECT, 1),
        projected_1500_objects=round(1500 * overall["datapoints_per_object"]),
    )
    by_family: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        by_family[r["family"]].append(r)
    families = {name: _summary(group, images) for name, group in sorted(by_family.items())}
    for name, figures in families.items():
        emit(
            "fidelity",
            "positive_fraction",
            figures["positive_fraction"],
            "fraction",
            family=name,
            **{k: v for k, v in figures.items() if k != "positive_fraction"},
        )
    robust = np.concatenate([np.asarray(r["robust"]) for r in rows])
    quantiles = {f"p{q}": float(np.percentile(robust, q)) for q in (10, 25, 50, 75, 90)}
    emit(
        "fidelity",
        "robust_epsilon_median",
        quantiles["p50"],
        "epsilon",
        zero_fraction=float(np.mean(robust == 0)),
        **quantiles,
    )
    if args.png:
        _plot(rows, families, spec.quality.label_threshold, args.png)


if __name__ == "__main__":
    main()
