"""Planning: `plan` (a trained GQ-CNN's grasp in one depth image) and `benchmark` (planning on held-out objects,
scored with the factory's own labels)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from factory.cli.app import cli
from factory.cli.common import CHECKPOINT, DEVICE_OPTION, SET_OPTION, complete_spec

RUN = click.argument("run", type=click.Path(file_okay=False, path_type=Path))
PRECISION = click.option(
    "--precision",
    type=click.Choice(["auto", "fp32", "bf16"]),
    default="auto",
    show_default=True,
    help="GQ-CNN arithmetic: auto is bf16 on CUDA and on a CPU with native bf16 (AMX, AVX512_BF16), float32 on "
    "other CPUs; on an Intel CPU with AMX bf16 scored 400 candidates in ~0.3 s of one core against ~1.4 s in float32 "
    "(p(robust) within ~0.001); on an AVX2-only AMD EPYC bf16 is emulated and took 3x as long as float32.",
)
BF16 = {"auto": None, "fp32": False, "bf16": True}
CANDIDATES = click.option(
    "--candidates",
    "num_candidates",
    type=click.IntRange(1),
    default=400,
    show_default=True,
    help="Antipodal candidates sampled per image.",
)


@cli.command()
@RUN
@click.option(
    "--depth",
    "depth_path",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Depth image: an (H, W) .npy array, metres (0 = no measurement).",
)
@click.option(
    "--intrinsics",
    "intrinsics_path",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help='Camera intrinsics JSON: {"fx": …, "fy": …, "cx": …, "cy": …}, pixels.',
)
@click.option(
    "--segmask",
    "segmask_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Object mask: an (H, W) .npy, non-zero on the object; edges elsewhere are ignored.",
)
@click.option("--policy", type=click.Choice(["greedy", "cem"]), default="greedy", show_default=True)
@click.option("--png", type=click.Path(dir_okay=False, path_type=Path), help="Picture (default: DEPTH.plan.png).")
@CHECKPOINT
@DEVICE_OPTION
@click.option("--seed", type=click.IntRange(0), default=0, show_default=True, help="Seed of the sampler and the CEM.")
@CANDIDATES
@PRECISION
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def plan(
    run,
    depth_path,
    intrinsics_path,
    segmask_path,
    policy,
    png,
    checkpoint,
    device,
    seed,
    num_candidates,
    precision,
    as_json,
) -> None:
    """Plan a grasp in a depth image with RUN's GQ-CNN: image centre, angle, depth, camera-frame pose, quality."""
    from factory.planning.plan import plan_command

    result = plan_command(
        run,
        depth_path,
        intrinsics_path,
        policy,
        png,
        segmask_path,
        checkpoint,
        device,
        seed,
        num_candidates,
        BF16[precision],
    )
    for warning in result["warnings"]:
        click.echo(f"warning: {warning}", err=True)
    if as_json:
        click.echo(json.dumps(result, indent=2, sort_keys=True))
        return
    g = result["grasp"]
    click.echo(f"candidates {result['candidates']} in {result['planning_time_s']:.3f} s ({result['policy']})")
    if g is None:
        click.echo("grasp      none: no antipodal candidate in the image")
    else:
        x, y, z = g["center_camera_m"]
        click.echo(
            f"grasp      centre (row {g['center_rc'][0]}, col {g['center_rc'][1]}), angle {g['angle_rad']:.3f} rad, "
            f"depth {g['depth_m']:.4f} m, predicted quality {g['predicted_quality']:.3f}"
        )
        click.echo(
            f"camera     centre ({x:.4f}, {y:.4f}, {z:.4f}) m, jaw axis {[round(v, 4) for v in g['jaw_axis_camera']]}"
        )
    click.echo(f"picture    {result['png']}")


@cli.command()
@SET_OPTION
@RUN
@click.option(
    "--objects",
    "spec_path",
    required=True,
    shell_complete=complete_spec("job"),
    help="Job spec of the held-out objects, a file or a built-in name (e.g. benchmark-heldout): another seed, or "
    "families left out of training.",
)
@click.option(
    "--from-job",
    help="Take the objects from a job output's records instead (the training job's: known objects); SPEC then gives "
    "the settings and objects.count how many.",
)
@click.option("--trials", type=click.IntRange(1), default=2, show_default=True, help="Trials per stable pose.")
@click.option("--max-poses", type=click.IntRange(1), help="Stable poses per object, most probable first (default all).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), help="Report folder (RUN/benchmarks/JOB).")
@CHECKPOINT
@DEVICE_OPTION
@CANDIDATES
@PRECISION
@click.option("--gallery", type=click.IntRange(0), default=16, show_default=True, help="Trials in gallery.png.")
@click.option(
    "--noise",
    type=click.Choice(["run", "job", "none"]),
    default="run",
    show_default=True,
    help="run: each render gets the noise the run's training images carried (none if they were clean), so the "
    "network sees images like those it learned from; job: the held-out job's noise model; none: clean renders (the "
    "same trials otherwise), to tell the noise's effect from the network's. The report says which, and whether it "
    "is the training images'.",
)
@click.option("--no-progress", is_flag=True, help="Do not show the progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON (the table goes to stderr).")
def benchmark(
    run,
    spec_path,
    from_job,
    trials,
    max_poses,
    out,
    checkpoint,
    device,
    num_candidates,
    precision,
    gallery,
    noise,
    no_progress,
    as_json,
    sets,
) -> None:
    """Plan with RUN's GQ-CNN on held-out objects and score every plan with the job's own label, beside random
    antipodal and oracle baselines: success rate (95 % interval), precision, planning time; table and gallery."""
    from factory.planning.benchmark import BenchmarkSettings
    from factory.planning.report import benchmark_command, format_table

    settings = BenchmarkSettings(
        trials=trials,
        num_candidates=num_candidates,
        max_poses=max_poses,
        gallery=gallery,
        bf16=BF16[precision],
    )
    summary, folder = benchmark_command(
        run, spec_path, settings, out, device, checkpoint, not no_progress, from_job, sets, noise
    )
    click.echo(format_table(summary), err=as_json)
    click.echo(f"\nreport     {folder}", err=as_json)
    if as_json:
        click.echo(json.dumps(summary, indent=2, sort_keys=True))
