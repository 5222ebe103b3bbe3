"""The labelling's differences from Dex-Net switched on one at a time, on the same objects: positive fraction and
seconds per object for each step.

For each object (procedural families, pybullet's random objects, and optionally a folder of meshes such as
Dex-Net's examples), prepare it, find its stable poses, and run the grasp stage once per step of :data:`STEPS`,
each adding one of Dex-Net's behaviours to the one before (the defaults before issue 23 first, today's
defaults last), and once more at the last step with another seed, which measures how far two runs of the same method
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
from tests.earlier_specs import EARLIER_GRIPPER, EARLIER_QUALITY
from workers.grasps.analysis import ObjectGrasps, analyse_object

#: (name, what it switches to Dex-Net's behaviour, spec sections it sets), each step keeping the ones before;
#: a section set to None goes back to today's default.
STEPS: tuple[tuple[str, str, dict[str, dict[str, Any] | None]], ...] = (
    (
        "factory",
        "the seed overview's sampler (µ 0.6, raised), ray-cast contacts, the gripper as four boxes per finger "
        "and one palm box, and the object moved rigidly in the metric: the defaults before issue 23",
        {
            "grasps": {"sampler": "factory", "contact_model": "mesh", "friction_coef": 0.6},
            "gripper": EARLIER_GRIPPER,
            "quality": EARLIER_QUALITY,
        },
    ),
    (
        "friction_0.75",
        "sampling µ fixed at DN-rel's 0.75 (no raising)",
        {"grasps": {"friction_coef": 0.75, "friction_step": 0.0}},
    ),
    ("dexnet_sampler", "Dex-Net's sampler on its grid", {"grasps": {"sampler": "dexnet"}}),
    ("sdf_contacts", "Dex-Net's contact model in the metric", {"grasps": {"contact_model": "sdf"}}),
    ("gripper_pieces", "the gripper's collision pieces measured from gripper.obj", {"gripper": None}),
    (
        "object_perturbation",
        "Dex-Net's object perturbation in the metric (its surface moved by the inverse pose, 10 draws shared by "
        "an object's grasps): today's defaults",
        {"quality": None},
    ),
)
LAST = STEPS[-1][0]


def _step_specs(base: dict[str, Any]) -> list[tuple[str, JobSpec]]:
    """Each step's spec, from the job spec mapping ``base``, then the last step again (its seed is another)."""
    sections: dict[str, dict[str, Any]] = {}
    specs = []
    for name, _, settings in STEPS:
        for section, values in settings.items():
            if values is None:
                sections.pop(section, None)
            else:
                sections[section] = {**sections.get(section, {}), **values}
        specs.append((name, parse_spec({**base, **sections})))
    return [*specs, ("repeat", specs[-1][1])]


def _counts(result: ObjectGrasps, threshold: float) -> np.ndarray:
    """(aligned, collision-free, positive) grasp-pose pairs over every stable pose."""
    aligned = np.array([pc.aligned for pc in result.per_pose])
    free = np.array([pc.collision_free for pc in result.per_pose]) & aligned
    positive = free & (result.robust_ferrari_canny > threshold)[None, :]
    return np.array([aligned.sum(), free.sum(), positive.sum()], dtype=np.int64)


def _specs(args: argparse.Namespace) -> list[dict[str, Any]]:
    base = {"name": "bench", "seed": args.seed}
    specs = []
    if args.procedural:
        specs.append({**base, "objects": {"source": "procedural", "count": args.procedural}})
    if args.pybullet:
        specs.append({**base, "objects": {"source": "pybullet_random_urdfs", "count": args.pybullet}})
    if args.directory:
        specs.append({**base, "objects": {"source": "directory", "path": args.directory, "count": 1000}})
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
    for data in _specs(args):
        base = parse_spec(data)
        steps = _step_specs(data)
        for item in object_sources(base):
            prepared, poses = prepare_object(item, base)
            row: dict[str, Any] = {"object": item.object_id, "family": item.family or "real"}
            row["content_hash"] = prepared.content_hash
            for name, spec in steps:
                stream = "bench-repeat" if name == "repeat" else "bench"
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
            emit("label_models", "object", row[f"{LAST}_positive"] - row["factory_positive"], "fraction", **row)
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
