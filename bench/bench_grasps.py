"""The grasp stage on the procedural object set: sampling and robust-ε rates, seconds per object, and the
positive fraction overall and per family.

For each object: prepare the mesh, compute its stable poses, sample 100 antipodal grasps, robust
Ferrari–Canny (25 samples each) and collision in every stable pose. The positive fraction is over
(stable pose, aligned grasp) pairs, which is the datapoint fraction: every aligned grasp of a pose appears in
each of the pose's images. The process pins itself to one core. Usage: ``python bench/bench_grasps.py
[--objects 100]``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict

import numpy as np
from common import emit

from factory.seeding import rng_for
from factory.spec import OBJECT_FAMILIES, parse_spec
from workers.grasp_analysis import analyse_object
from workers.mesh_prep import prepare_mesh
from workers.procedural import build_mesh, sample_recipe


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--objects", type=int, default=100)
    parser.add_argument("--seed", type=int, default=20170712)
    args = parser.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    spec = parse_spec({"name": "bench", "seed": args.seed})
    delta = spec.quality.label_threshold

    per_object_s, sample_s, robust_s = [], 0.0, 0.0
    grasps_total = 0
    pairs: dict[str, list[int]] = defaultdict(lambda: [0, 0])  # family -> [positive, aligned]
    grasp_pos: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for i in range(args.objects):
        family = OBJECT_FAMILIES[i % len(OBJECT_FAMILIES)]
        recipe = sample_recipe(i, family, rng_for(args.seed, "object", str(i)))
        start = time.perf_counter()
        mesh = prepare_mesh(build_mesh(recipe), recipe.object_id, spec.objects).mesh
        result = analyse_object(mesh, spec, rng_for(args.seed, "grasps", recipe.object_id))
        per_object_s.append(time.perf_counter() - start)
        sample_s += result.timings_s["sample_grasps"]
        robust_s += result.timings_s["quality"]
        grasps_total += len(result.grasps)
        for k, pose in enumerate(result.per_pose):
            labels = result.labels(k, delta)
            pairs[family][0] += int(labels[pose.aligned].sum())
            pairs[family][1] += int(pose.aligned.sum())
        grasp_pos[family][0] += int((result.robust_ferrari_canny > delta).sum())
        grasp_pos[family][1] += len(result.grasps)

    emit("grasps", "grasps_sampled_per_s_per_core", grasps_total / sample_s, "grasps/s", objects=args.objects)
    emit(
        "grasps",
        "robust_grasps_per_s_per_core",
        grasps_total / robust_s,
        "grasps/s",
        samples_per_grasp=spec.quality.num_quality_samples,
    )
    emit(
        "grasps",
        "robust_epsilon_evals_per_s_per_core",
        grasps_total * spec.quality.num_quality_samples / robust_s,
        "evals/s",
    )
    emit("grasps", "seconds_per_object_mean", float(np.mean(per_object_s)), "s", objects=args.objects)
    emit("grasps", "seconds_per_object_p90", float(np.percentile(per_object_s, 90)), "s", objects=args.objects)
    total_pos = sum(p for p, _ in pairs.values())
    total = sum(n for _, n in pairs.values())
    emit(
        "grasps",
        "positive_fraction",
        total_pos / max(total, 1),
        "fraction",
        family="all",
        pairs=total,
        dexnet2_reported=0.212,
    )
    for family in OBJECT_FAMILIES:
        pos, n = pairs[family]
        gp, gn = grasp_pos[family]
        emit(
            "grasps",
            "positive_fraction",
            pos / max(n, 1),
            "fraction",
            family=family,
            pairs=n,
            robust_above_delta=gp / max(gn, 1),
        )


if __name__ == "__main__":
    main()
