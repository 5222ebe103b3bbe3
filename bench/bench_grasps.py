"""The grasp stage's speed on the procedural object set: sampling and robust-ε rates, seconds per object.

For each object: prepare the mesh, compute its stable poses, sample 100 antipodal grasps, robust
Ferrari–Canny (25 samples each) and collision in every stable pose. The process pins itself to one core.
Label fractions (overall and per family) are ``bench/bench_fidelity.py``'s. ``--set`` changes the job spec as
``factory run --set`` does, e.g. ``--set grasps.sampler=factory --set grasps.contact_model=mesh`` for the
seed overview's sampler and the ray-cast contact model; every line names the sampler and contact model. Usage:
``python bench/bench_grasps.py [--objects 100] [--set KEY=VALUE ...]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from common import emit

from factory.core.seeding import rng_for
from factory.core.spec import parse_spec
from factory.core.spec_files import apply_overrides
from factory.generation.objects import plan_catalog
from workers.grasps.analysis import analyse_object
from workers.objects.mesh_prep import prepare_mesh
from workers.objects.procedural import build_mesh


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--objects", type=int, default=100)
    parser.add_argument("--seed", type=int, default=20170712)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a job-spec override")
    args = parser.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    spec = parse_spec(apply_overrides({"name": "bench", "seed": args.seed}, args.set, "--set"))
    model = {"sampler": spec.grasps.sampler, "contact_model": spec.grasps.contact_model, "set": args.set}

    per_object_s, sample_s, robust_s = [], 0.0, 0.0
    grasps_total = 0
    for recipe in plan_catalog(args.objects, args.seed):
        start = time.perf_counter()
        mesh = prepare_mesh(build_mesh(recipe), recipe.object_id, spec.objects).mesh
        result = analyse_object(mesh, spec, rng_for(args.seed, "grasps", recipe.object_id))
        per_object_s.append(time.perf_counter() - start)
        sample_s += result.timings_s["sample_grasps"]
        robust_s += result.timings_s["quality"]
        grasps_total += len(result.grasps)

    emit("grasps", "grasps_sampled_per_s_per_core", grasps_total / sample_s, "grasps/s", objects=args.objects, **model)
    emit(
        "grasps",
        "robust_grasps_per_s_per_core",
        grasps_total / robust_s,
        "grasps/s",
        samples_per_grasp=spec.quality.num_quality_samples,
        **model,
    )
    emit(
        "grasps",
        "robust_epsilon_evals_per_s_per_core",
        grasps_total * spec.quality.num_quality_samples / robust_s,
        "evals/s",
        **model,
    )
    emit("grasps", "seconds_per_object_mean", float(np.mean(per_object_s)), "s", objects=args.objects, **model)
    emit("grasps", "seconds_per_object_p90", float(np.percentile(per_object_s, 90)), "s", objects=args.objects, **model)
    emit("grasps", "grasps_per_object_mean", grasps_total / args.objects, "grasps", objects=args.objects, **model)


if __name__ == "__main__":
    main()
