"""Planning time per depth image: the antipodal image sampler, the grasp images of its candidates, the GQ-CNN over
them, the greedy policy (all three) and the cross-entropy policy (sampler + 250 seeds + 3 × 50 mixture draws), with
the GQ-CNN in float32 and with bf16 layers (channels-last), each line saying whether the CPU computes bf16 natively
(AMX, AVX512_BF16; elsewhere torch emulates it); also the scorer's one-time set-up (the bf16 copy of the
weights), and the float32 ceiling: the network's multiply-adds for the median candidate count at the rate this CPU
convolves its largest layer (conv1_2, 5 × 5 × 64 → 64 at 32 × 32), the time no float32 implementation of the
paper's network beats here without computing less.

Scenes are real renders: the first ``--objects`` objects of jobs/benchmark-heldout.yaml, each in its most probable
stable pose, one camera from the job's camera model and the job's noise, the sampler restricted to the object's
mask (as `factory benchmark` does). The GQ-CNN is the 2017 network, randomly initialised unless ``--run`` names a
trained run (the time does not depend on the weights). Each figure is the median over the images. Usage::

    .venv/bin/python bench/bench_planning.py [--objects 5] [--candidates 400] [--device cpu|cuda] [--run RUN]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import conv_flops_per_s, emit, gqcnn_macs

from factory.core.presets import resolve_job
from factory.core.seeding import rng_for
from factory.core.spec import load_spec
from factory.generation.objects import object_sources, prepare_object
from factory.planning.benchmark import scene_noise
from factory.planning.plan import sampler_params
from workers.images.camera import sample_cameras
from workers.images.rendering import make_renderer
from workers.planning.candidates import candidate_inputs
from workers.planning.image_sampler import sample_image_grasps
from workers.planning.policies import CEMParams, GQCNNQuality, plan_cem


def scenes(count: int):
    """(depth (H, W), mask (H, W), K (3, 3)) of ``count`` held-out objects; and the job spec."""
    spec = load_spec(resolve_job("benchmark-heldout"))
    c = spec.camera
    out = []
    with make_renderer(spec.render.backend, c.width_px, c.height_px, c.z_near_m, c.z_far_m) as renderer:
        for source in object_sources(spec)[:count]:
            prepared, poses = prepare_object(source, spec)
            renderer.set_object(prepared.mesh, poses.transforms[int(np.argmax(poses.probabilities))])
            rng = rng_for(spec.seed, "bench-planning", source.object_id)
            camera = sample_cameras(spec.camera, 1, rng)[0]
            images = renderer.render(camera)
            out.append((scene_noise(images.depth, spec.noise, spec.patch, rng), images.mask, camera.K))
    return out, spec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--objects", type=int, default=5)
    parser.add_argument("--candidates", type=int, default=400)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--run", help="A training run whose best checkpoint to time (default: random weights).")
    args = parser.parse_args()
    import torch

    from workers.learning.gqcnn import GQCNN
    from workers.learning.precision import native_bf16

    device = torch.device(args.device)
    if args.run:
        from factory.planning.model import load_planner

        model = load_planner(args.run, device=args.device).model
    else:
        model = GQCNN().to(device).eval()
    images, spec = scenes(args.objects)
    params = sampler_params(spec.gripper.max_width_m, args.candidates)
    cem = CEMParams()
    for bf16 in (False, True):
        setup = time.perf_counter()
        scorer = GQCNNQuality(model, device, spec.patch, bf16=bf16)
        setup = time.perf_counter() - setup
        times: dict[str, list[float]] = {k: [] for k in ("sampler", "grasp_images", "gqcnn", "greedy", "cem")}
        counts = []
        # One warm-up plan: first calls pay for library initialisation (oneDNN kernels, CUDA context).
        warm_depth, warm_mask, warm_K = images[0]
        warm = sample_image_grasps(warm_depth, warm_K, params, np.random.default_rng(0), warm_mask)
        scorer.set_image(warm_depth)
        scorer(warm.center_rc, warm.angle, warm.depth)
        for k, (depth, mask, K) in enumerate(images):
            start = time.perf_counter()
            pool = sample_image_grasps(depth, K, params, np.random.default_rng(k), mask)
            sampled = time.perf_counter()
            candidate_inputs(depth, pool.center_rc, pool.angle, pool.depth, spec.patch)
            cut = time.perf_counter()
            scorer.set_image(depth)
            scorer(pool.center_rc, pool.angle, pool.depth)
            scored = time.perf_counter()
            seeds = pool.take(np.arange(min(len(pool), cem.num_seed_samples)))
            plan_cem(seeds, scorer, depth.shape, K[0, 0], params.gripper_width_m, cem, np.random.default_rng(k))
            done = time.perf_counter()
            sampling = sampled - start
            # The scorer cuts the grasp images itself: the network's share is its time less the cut measured above.
            times["sampler"].append(sampling)
            times["grasp_images"].append(cut - sampled)
            times["gqcnn"].append(scored - cut - (cut - sampled))
            times["greedy"].append(sampling + scored - cut)
            times["cem"].append(sampling + done - scored)
            counts.append(len(pool))
        extra = {
            "images": len(images),
            "candidates_median": float(np.median(counts)),
            "device": device.type,
            "precision": "bf16" if bf16 else "fp32",
            "native_bf16": device.type == "cuda" or native_bf16(),
            "threads": torch.get_num_threads(),
            "target_s": 0.5,  # issue 28: float32 on 2 AVX2 cores
        }
        emit("planning", "scorer_setup", setup, "s", **extra)
        for name, values in times.items():
            emit("planning", f"{name}_per_image", float(np.median(values)), "s", **extra)
        if not bf16:
            n = int(np.median(counts))
            rate = conv_flops_per_s(n)
            flops = 2 * gqcnn_macs(model) * n
            emit(
                "planning",
                "gqcnn_fp32_ceiling_per_image",
                flops / rate,
                "s",
                **extra,
                gflop=flops / 1e9,
                conv_gflop_per_s=rate / 1e9,
            )


if __name__ == "__main__":
    main()
