"""Rendering and grasp images: renders per second per core for each backend at 600 × 600, grasp images per
second per core, and peak memory over 10,000 renders.

The process pins itself to one core (Mesa's llvmpipe threads included), so figures are per core. The scene
is a prepared procedural mug (the heaviest common family) seen by cameras drawn from the Dex-Net defaults.
Usage: ``python bench/bench_render.py [--renders 10000]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import time

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import numpy as np  # noqa: E402
from common import best_of, emit  # noqa: E402

from factory.core.seeding import rng_for  # noqa: E402
from factory.core.spec import parse_spec  # noqa: E402
from workers.images.camera import sample_cameras  # noqa: E402
from workers.images.patches import grasp_images  # noqa: E402
from workers.images.rendering import make_renderer  # noqa: E402
from workers.objects.mesh_prep import prepare_mesh  # noqa: E402
from workers.objects.procedural import build_mesh, sample_recipe  # noqa: E402
from workers.objects.stable_poses import compute_stable_poses  # noqa: E402


def _rss_mb() -> float:
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--renders", type=int, default=10_000, help="renders for the memory figure (OSMesa)")
    parser.add_argument("--timed", type=int, default=400, help="renders timed per backend")
    args = parser.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    spec = parse_spec({"name": "bench", "seed": 0})
    recipe = sample_recipe(5, "mug", rng_for(0, "object", "5"))
    mesh = prepare_mesh(build_mesh(recipe), recipe.object_id, spec.objects).mesh
    pose = compute_stable_poses(mesh, spec.stable_poses).transforms[0]
    cams = sample_cameras(spec.camera, args.timed, np.random.default_rng(0))
    c = spec.camera
    for backend in ("osmesa", "embree"):
        renderer = make_renderer(backend, c.width_px, c.height_px, c.z_near_m, c.z_far_m)
        renderer.set_object(mesh, pose)
        renderer.render(cams[0])
        start = time.perf_counter()
        for i in range(len(cams)):
            renderer.render(cams[i])
        rate = len(cams) / (time.perf_counter() - start)
        emit(
            "render",
            "renders_per_s_per_core",
            rate,
            "renders/s",
            backend=backend,
            size="600x600",
            vendor=renderer.vendor,
        )

    images = renderer.render(cams[0])
    rng = np.random.default_rng(1)
    n = 20_000
    ys, xs = np.nonzero(images.mask)
    pick = rng.integers(0, len(ys), size=n)
    centers = np.stack([ys[pick], xs[pick]], axis=1)
    angles = rng.uniform(0, 2 * np.pi, size=n)
    grasp_images(images.depth, images.mask, centers[:100], angles[:100])
    seconds = best_of(lambda: grasp_images(images.depth, images.mask, centers, angles))
    emit("render", "grasp_images_per_s_per_core", n / seconds, "images/s", size="96->32", repeats="best of 3")

    renderer = make_renderer("osmesa", c.width_px, c.height_px, c.z_near_m, c.z_far_m)
    renderer.set_object(mesh, pose)
    cams = sample_cameras(spec.camera, 1000, np.random.default_rng(2))
    for i in range(100):
        renderer.render(cams[i])
    warm = _rss_mb()
    for i in range(args.renders):
        renderer.render(cams[i % len(cams)])
    emit("render", "rss_growth_over_renders", _rss_mb() - warm, "MB", renders=args.renders, backend="osmesa")
    emit("render", "peak_rss", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "MB", renders=args.renders)


if __name__ == "__main__":
    main()
