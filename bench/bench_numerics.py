"""The cost of each pin of portable numerics (:mod:`factory.core.numerics`) on this CPU.

The two stages of a job, timed in a fresh process per setting (the pins are read when the libraries load): the
object stage (stable poses, antipodal grasps, robust ε, collisions: numpy, OpenBLAS, Qhull, Embree, FCL) of
``--objects`` procedural objects at the ``dexnet2`` settings, and the shard stage (cameras, renders, grasp images,
noise: numpy, OpenBLAS, llvmpipe) of their most probable stable pose, 50 images each. Settings: ``native`` (none,
the CPU's own paths), each pin alone (``numpy``, ``blas``, ``llvmpipe``), and ``portable`` (all of them, as every
generation task runs). Each line gives the seconds of the best of ``--repeats`` runs and the ratio to native.
Usage: ``python bench/bench_numerics.py [--objects 3] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from common import emit

from factory.core.numerics import PORTABLE_ENV

PINS = {
    "native": {},
    "numpy": {"NPY_DISABLE_CPU_FEATURES": PORTABLE_ENV["NPY_DISABLE_CPU_FEATURES"]},
    "blas": {k: PORTABLE_ENV[k] for k in ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS")},
    "llvmpipe": {k: PORTABLE_ENV[k] for k in ("GALLIUM_OVERRIDE_CPU_CAPS", "LP_NATIVE_VECTOR_WIDTH")},
    "portable": dict(PORTABLE_ENV),
}

# Run in the child: the stages of the first N objects, each timed over `repeats` runs (best kept).
CHILD = """
import json, sys, time
import numpy as np
from factory.generation.objects import object_sources, prepare_object
from factory.generation.job_plan import object_rng
from factory.core.spec import parse_spec
from workers.grasps.analysis import analyse_object
from workers.images.datapoints import pose_datapoints
from workers.images.rendering import make_renderer

count, repeats = int(sys.argv[1]), int(sys.argv[2])
spec = parse_spec({"name": "bench-numerics", "seed": 20170712, "objects": {"count": count}})
c = spec.camera
renderer = make_renderer(spec.render.backend, c.width_px, c.height_px, c.z_near_m, c.z_far_m)
best = {"object_stage": float("inf"), "shard_stage": float("inf")}
for _ in range(repeats):
    took = {"object_stage": 0.0, "shard_stage": 0.0}
    for source in object_sources(spec):
        start = time.perf_counter()
        prepared, poses = prepare_object(source, spec)
        analysis = analyse_object(prepared.mesh, spec, object_rng(spec.seed, prepared.content_hash), poses=poses)
        took["object_stage"] += time.perf_counter() - start
        start = time.perf_counter()
        renderer.set_object(prepared.mesh, analysis.poses.transforms[0])
        pose_datapoints(analysis, 0, 0, spec, renderer, np.random.default_rng(0))
        took["shard_stage"] += time.perf_counter() - start
    best = {k: min(best[k], took[k]) for k in best}
print(json.dumps(best))
"""


def measure(env: dict[str, str], objects: int, repeats: int) -> dict[str, float]:
    base = {k: v for k, v in os.environ.items() if k not in PORTABLE_ENV}
    base.setdefault("PYOPENGL_PLATFORM", "osmesa")
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(objects), str(repeats)],
        env={**base, **env},
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--objects", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    results = {name: measure(env, args.objects, args.repeats) for name, env in PINS.items()}
    for name, times in results.items():
        for stage, seconds in times.items():
            ratio = seconds / results["native"][stage]
            emit("numerics", f"{stage}_s", seconds, "s", pins=name, vs_native=round(ratio, 4), objects=args.objects)


if __name__ == "__main__":
    main()
