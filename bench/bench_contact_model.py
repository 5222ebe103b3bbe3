"""The two contact models side by side on the same objects: positive fraction and seconds per object.

For each object (procedural families, pybullet's random objects, and optionally a folder of meshes such as
Dex-Net's examples), prepare it, find its stable poses, and run the grasp stage twice with one seed:
``grasps.contact_model`` mesh and sdf. Emits per-object lines (family, both positive fractions over the
aligned grasps of every pose, both collision-free fractions, seconds) and the totals. Usage:
``python bench/bench_contact_model.py [--procedural 24] [--pybullet 12] [--directory PATH]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from common import emit

from factory.objects import object_sources, prepare_object
from factory.seeding import rng_for
from factory.spec import JobSpec, parse_spec
from workers.grasps.analysis import ObjectGrasps, analyse_object


def _fractions(result: ObjectGrasps, threshold: float) -> tuple[int, int, int]:
    """(aligned, collision-free, positive) grasp-pose pairs over every stable pose."""
    aligned = np.array([pc.aligned for pc in result.per_pose])
    free = np.array([pc.collision_free for pc in result.per_pose]) & aligned
    positive = free & (result.robust_ferrari_canny > threshold)[None, :]
    return int(aligned.sum()), int(free.sum()), int(positive.sum())


def _specs(args: argparse.Namespace) -> list[JobSpec]:
    base = {"name": "bench", "seed": args.seed}
    specs = []
    if args.procedural:
        specs.append(parse_spec({**base, "objects": {"source": "procedural", "count": args.procedural}}))
    if args.pybullet:
        specs.append(parse_spec({**base, "objects": {"source": "pybullet_random_urdfs", "count": args.pybullet}}))
    if args.directory:
        specs.append(parse_spec({**base, "objects": {"source": "directory", "path": args.directory, "count": 1000}}))
    return specs


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--procedural", type=int, default=24)
    parser.add_argument("--pybullet", type=int, default=12)
    parser.add_argument("--directory", default=None, help="a folder of meshes (e.g. Dex-Net's data/meshes)")
    parser.add_argument("--seed", type=int, default=20170712)
    args = parser.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    totals = {m: np.zeros(3, dtype=np.int64) for m in ("mesh", "sdf")}
    seconds: dict[str, list[float]] = {"mesh": [], "sdf": []}
    for base in _specs(args):
        for item in object_sources(base):
            prepared, poses = prepare_object(item, base)
            row: dict[str, float | int | str] = {"object": item.object_id, "family": item.family or "real"}
            for model in ("mesh", "sdf"):
                spec = base.model_copy(update={"grasps": base.grasps.model_copy(update={"contact_model": model})})
                start = time.perf_counter()
                result = analyse_object(prepared.mesh, spec, rng_for(args.seed, "bench", item.object_id), poses)
                seconds[model].append(time.perf_counter() - start)
                counts = _fractions(result, spec.quality.label_threshold)
                totals[model] += counts
                aligned, free, positive = counts
                row[f"{model}_positive"] = positive / aligned if aligned else float("nan")
                row[f"{model}_collision_free"] = free / aligned if aligned else float("nan")
                row[f"{model}_grasps"] = len(result.grasps)
                row[f"{model}_s"] = seconds[model][-1]
            emit("contact_model", "object", float(row["sdf_positive"]) - float(row["mesh_positive"]), "fraction", **row)
    for model in ("mesh", "sdf"):
        aligned, free, positive = totals[model]
        emit("contact_model", f"{model}_positive_fraction", positive / aligned, "fraction", pairs=int(aligned))
        emit("contact_model", f"{model}_collision_free_fraction", free / aligned, "fraction", pairs=int(aligned))
        emit("contact_model", f"{model}_seconds_per_object", float(np.mean(seconds[model])), "s/object")


if __name__ == "__main__":
    main()
