"""The labelling's differences from Dex-Net switched on one at a time, on the same objects: positive fraction and
seconds per object for each step.

For each object (procedural families, pybullet's random objects, and optionally a folder of meshes such as
Dex-Net's examples), prepare it, find its stable poses, and run the grasp stage once per step of :data:`STEPS`,
each adding one of Dex-Net's behaviours to the one before (the seed overview's sampler first, today's defaults
last), and once more at the last step with another seed, which measures how far two runs of the same method
differ on one object. With ``--peer`` (a peer report, bench/peer/) each object's last step is set beside Dex-Net's
own figure. Emits per-object lines and the pooled totals (JSON lines). Usage:
``python bench/bench_label_models.py [--procedural 24] [--pybullet 12] [--directory PATH] [--peer REPORT]``.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np
from common import emit

from factory.core.seeding import rng_for
from factory.core.spec import JobSpec, parse_spec
from factory.datasets.peer import load_peer_report
from factory.generation.objects import object_sources, prepare_object
from workers.grasps.analysis import ObjectGrasps, analyse_object

#: (name, what it switches to Dex-Net's behaviour, grasps-section settings), each step keeping the ones before.
STEPS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    (
        "factory",
        "the seed overview's sampler (µ 0.6, raised) and ray-cast contacts: the defaults before issue 23",
        {"sampler": "factory", "contact_model": "mesh", "friction_coef": 0.6},
    ),
    ("friction_0.75", "sampling µ fixed at DN-rel's 0.75 (no raising)", {"friction_coef": 0.75, "friction_step": 0.0}),
    ("dexnet_sampler", "Dex-Net's sampler on its grid", {"sampler": "dexnet"}),
    ("sdf_contacts", "Dex-Net's contact model in the metric: today's defaults", {"contact_model": "sdf"}),
)


def _counts(result: ObjectGrasps, threshold: float) -> np.ndarray:
    """(aligned, collision-free, positive) grasp-pose pairs over every stable pose."""
    aligned = np.array([pc.aligned for pc in result.per_pose])
    free = np.array([pc.collision_free for pc in result.per_pose]) & aligned
    positive = free & (result.robust_ferrari_canny > threshold)[None, :]
    return np.array([aligned.sum(), free.sum(), positive.sum()], dtype=np.int64)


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


def _fraction(c: np.ndarray) -> float:
    return float(c[2] / c[0]) if c[0] else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--procedural", type=int, default=24)
    parser.add_argument("--pybullet", type=int, default=12)
    parser.add_argument("--directory", default=None, help="a folder of meshes (e.g. Dex-Net's data/meshes)")
    parser.add_argument("--peer", default=None, help="a peer report to set each object beside")
    parser.add_argument("--seed", type=int, default=20170712)
    args = parser.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    peer = load_peer_report(args.peer).objects if args.peer else {}
    names = [name for name, _, _ in STEPS] + ["repeat"]
    totals = {name: np.zeros(3, dtype=np.int64) for name in names + ["peer"]}
    seconds: dict[str, list[float]] = {name: [] for name in names}
    for base in _specs(args):
        for item in object_sources(base):
            prepared, poses = prepare_object(item, base)
            row: dict[str, Any] = {"object": item.object_id, "family": item.family or "real"}
            row["content_hash"] = prepared.content_hash
            grasps = base.grasps
            runs = [(name, settings, "bench") for name, _, settings in STEPS] + [("repeat", {}, "bench-repeat")]
            for name, settings, stream in runs:
                grasps = grasps.model_copy(update=settings)
                spec = base.model_copy(update={"grasps": grasps})
                start = time.perf_counter()
                result = analyse_object(prepared.mesh, spec, rng_for(args.seed, stream, item.object_id), poses)
                seconds[name].append(time.perf_counter() - start)
                counts = _counts(result, spec.quality.label_threshold)
                totals[name] += counts
                row[f"{name}_positive"] = _fraction(counts)
                row[f"{name}_s"] = round(seconds[name][-1], 3)
            other = peer.get(prepared.content_hash)
            if other is not None and other.pairs:
                totals["peer"] += [other.pairs, other.collision_free, other.positives]
                row["peer_positive"] = other.positive_fraction
            emit("label_models", "object", row["sdf_contacts_positive"] - row["factory_positive"], "fraction", **row)
    for name, what, _ in (*STEPS, ("repeat", "the last step with another seed", {})):
        emit(
            "label_models",
            f"{name}_positive_fraction",
            _fraction(totals[name]),
            "fraction",
            step=what,
            pairs=int(totals[name][0]),
            seconds_per_object=float(np.mean(seconds[name])),
        )
    if totals["peer"][0]:
        emit(
            "label_models",
            "peer_positive_fraction",
            _fraction(totals["peer"]),
            "fraction",
            pairs=int(totals["peer"][0]),
        )


if __name__ == "__main__":
    main()
