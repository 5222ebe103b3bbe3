"""Training: `train` and `evaluate`, and the training step that `run` and `merge` can end with."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from factory.cli.app import cli
from factory.cli.common import CHECKPOINT, DEVICE_OPTION, JSON_OPTION, SET_OPTION, LocalPath, complete_spec, report
from factory.core import stopping

if TYPE_CHECKING:
    from factory.training.spec import TrainSpec


def then_train(dataset: str, train_config: str | None, train_out: Path | None, device: str, progress: bool) -> None:
    """The training step after a merge: resolve the run folder and train (spec validated beforehand). The run
    folder defaults to ``DATASET-NAME`` beside a local dataset, or in the working directory for a URL."""
    if train_config is None:
        return
    spec = train_spec(train_config, Path("."), False, {})
    name = f"{dataset.rstrip('/').rsplit('/', 1)[-1]}-{spec.name}"
    run = train_out or (Path(name) if "://" in dataset else Path(dataset).with_name(name))
    click.echo(f"training   {spec.name} on {dataset} → {run}")
    train_run(str(dataset), run, spec, device, False, None, 1, progress)


def train_spec(
    config: str | None, run: Path, resume: bool, overrides: dict[str, object], sets: tuple[str, ...] = ()
) -> TrainSpec:
    """The training spec: --config (a file or built-in name), else on --resume the run's stored one, else the
    default gqcnn-2017; with the command line's overrides and ``--set`` fields, validated like a file (a bad one
    raises)."""
    from factory.core.presets import resolve_train
    from factory.core.spec_files import apply_overrides
    from factory.training import run_files as rf
    from factory.training.spec import load_train_spec, parse_train_spec

    if config is None and resume:
        where = str(run / rf.TRAIN_FILE)
        spec = parse_train_spec(apply_overrides(rf.read_record(run)["spec"], sets, where, "training spec"), where)
    else:
        spec = load_train_spec(resolve_train(config), sets)
    given = {k: v for k, v in overrides.items() if v is not None}
    if given:
        spec = parse_train_spec({**spec.model_dump(mode="json"), **given}, "the spec with command-line overrides")
    return spec


def print_training(result: Any, as_json: bool = False) -> None:
    """The closing lines of a training run: steps, final and best validation figures, speed; with ``as_json`` the
    lines on stderr and the same as JSON on stdout (the run folder, steps, epochs, the final and best metrics rows,
    seconds, images/s)."""
    f, b = result.final, result.best
    lines = [f"run        {result.run}  ({result.steps:,} steps, {result.epochs_done:.2f} epochs)"]
    if f:
        auc = "–" if f["val_auc"] is None else f"{f['val_auc']:.3f}"
        lines.append(
            f"final      val accuracy {f['val_accuracy']:.2%} (baseline {f['val_baseline_accuracy']:.2%}), "
            f"AUC {auc}, loss {f['val_loss']:.4f}"
        )
    if b:
        lines.append(f"best       val accuracy {b['val_accuracy']:.2%} at step {b['step']:,}")
    lines.append(f"time       {result.seconds:.0f} s ({result.images_per_s:,.0f} training images/s)")
    summary = {
        "run": str(Path(result.run).resolve()),
        "steps": result.steps,
        "epochs": round(result.epochs_done, 4),
        "final": f,
        "best": b,
        "seconds": round(result.seconds, 3),
        "images_per_s": round(result.images_per_s, 1),
    }
    report(lines, summary, as_json)


def train_run(
    dataset: str,
    out: Path,
    spec: TrainSpec,
    device: str,
    resume: bool,
    address: str | None,
    workers: int,
    progress: bool,
    as_json: bool = False,
) -> Any:
    """Train ``spec`` on ``dataset`` into the run folder ``out`` (with Ray Train when an address or several workers
    are asked for, else in this process) and print the result; Ctrl-C exits 130 with the resume command."""
    try:
        if address is not None or workers > 1:
            from factory.training.distributed import train_distributed

            result = train_distributed(
                dataset, out, spec, address=address, num_workers=workers, device=device, resume=resume
            )
        else:
            from factory.training.loop import train

            result = train(dataset, out, spec, device=device, resume=resume, progress=progress)
    except KeyboardInterrupt:
        click.echo(
            f"\nstopped: interrupted ({stopping.stopped_by()}); continue with: factory train {dataset} --out {out} "
            "--resume",
            err=True,
        )
        sys.exit(stopping.stop_exit_code())
    print_training(result, as_json)
    return result


@cli.command()
@SET_OPTION
@JSON_OPTION
@click.argument("dataset", required=False)
@click.option(
    "--follow",
    "job_output",
    metavar="JOB_OUTPUT",
    help="Train on this generation job's output as it runs, instead of a DATASET: rounds over snapshots of its "
    "committed shards, validated on objects its plan holds out (split object_wise).",
)
@click.option(
    "--poll",
    type=click.FloatRange(min=0.1),
    help="With --follow: seconds between looks at the job while it has nothing new to train on (default 10).",
)
@click.option("--out", "out", required=True, type=LocalPath(file_okay=False, path_type=Path), help="Run folder.")
@click.option(
    "--config",
    shell_complete=complete_spec("train"),
    help="Training spec: a YAML file or a built-in name (default: gqcnn-2017).",
)
@click.option("--split", type=click.Choice(["image_wise", "stable_pose_wise", "object_wise"]), help="Overrides split.")
@click.option("--epochs", type=int, help="Overrides epochs.")
@click.option("--max-steps", type=int, help="Overrides max_steps.")
@DEVICE_OPTION
@click.option("--resume", is_flag=True, help="Continue RUN from checkpoints/last.safetensors.")
@click.option("--address", help="Ray cluster for Ray Train (auto, ray://host:10001, host:port); see --workers.")
@click.option(
    "--workers",
    default=1,
    show_default=True,
    help="Ray Train workers (DDP); > 1 joins $RAY_ADDRESS or starts a local Ray.",
)
@click.option("--no-progress", is_flag=True, help="Do not show the progress bar.")
def train(
    dataset,
    job_output,
    poll,
    out,
    config,
    split,
    epochs,
    max_steps,
    device,
    resume,
    address,
    workers,
    no_progress,
    sets,
    as_json,
) -> None:
    """Train a GQ-CNN on a merged (or imported) DATASET (a folder or an fsspec URL, read through a local chunk
    cache) into the run folder OUT; or, with --follow JOB_OUTPUT, on a generation job while it runs."""
    if (dataset is None) == (job_output is None):
        raise click.UsageError("give a DATASET, or --follow JOB_OUTPUT (not both)")
    if poll is not None and job_output is None:
        raise click.UsageError("--poll is for --follow")
    if job_output is not None:
        if address is not None or workers > 1:
            raise click.UsageError("--follow trains in this process: no --address or --workers")
        if split not in (None, "object_wise"):
            raise click.UsageError("--follow validates on objects the job's plan holds out: --split object_wise")
        split = "object_wise"
    spec = train_spec(config, out, resume, {"split": split, "epochs": epochs, "max_steps": max_steps}, sets)
    if job_output is not None:
        follow_run(job_output, out, spec, device, resume, poll or 10.0, not no_progress, as_json)
    else:
        train_run(dataset, out, spec, device, resume, address, workers, not no_progress, as_json)


def follow_run(
    job_output: str, out: Path, spec: TrainSpec, device: str, resume: bool, poll: float, progress: bool, as_json: bool
) -> None:
    """Train ``spec`` on the job at ``job_output`` as it runs (:func:`factory.training.follow.follow`) and print the
    result; Ctrl-C exits 130 with the resume command."""
    from factory.training.follow import follow

    try:
        result = follow(job_output, out, spec, device=device, resume=resume, progress=progress, poll_s=poll)
    except KeyboardInterrupt:
        click.echo(
            f"\nstopped: interrupted ({stopping.stopped_by()}); continue with: factory train --follow {job_output} "
            f"--out {out} --resume",
            err=True,
        )
        sys.exit(stopping.stop_exit_code())
    print_training(result, as_json)


@cli.command()
@click.argument("run", type=click.Path(file_okay=False, path_type=Path))
@click.argument("dataset")
@click.option("--split", type=click.Choice(["image_wise", "stable_pose_wise", "object_wise"]), help="Default: RUN's.")
@click.option(
    "--part",
    type=click.Choice(["val", "train", "all"]),
    default="val",
    show_default=True,
    help="all: both parts (a dataset of objects never trained on).",
)
@CHECKPOINT
@DEVICE_OPTION
@click.option(
    "--precision",
    type=click.Choice(["run", "auto", "fp32", "bf16"]),
    default="run",
    show_default=True,
    help="Network arithmetic: run is the run's training precision (as its own evaluations); auto is bf16 on a GPU "
    "or a CPU with native bf16 (AMX, AVX512_BF16), else fp32; bf16 on a CPU without native bf16 is emulated, "
    "many times slower than fp32.",
)
@click.option(
    "--all-families",
    is_flag=True,
    help="Evaluate every family, those the run was trained without (its exclude_families) too; by default they are "
    "left out of the split, as in the run's own evaluations.",
)
@click.option(
    "--no-record",
    is_flag=True,
    help="Do not keep the result in RUN/evaluations/ (by default it is kept there and shown in RUN's model card).",
)
@click.option("--no-progress", is_flag=True, help="Do not show the progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def evaluate(
    run, dataset, split, part, checkpoint, device, precision, all_families, no_record, no_progress, as_json
) -> None:
    """Evaluate a trained RUN on a DATASET: first on the objects RUN never trained on, then on all of it (accuracy,
    ROC AUC, precision, recall, baseline, confusion), per family."""
    from factory.core.locking import OutputLocked
    from factory.training import run_files as rf
    from factory.training.evaluate import evaluate_run, format_evaluation, record_evaluation

    result = evaluate_run(
        run,
        dataset,
        split,
        part,
        checkpoint,
        device,
        precision=None if precision == "run" else precision,
        progress=not no_progress,
        exclude_families=() if all_families else None,
    )
    click.echo(json.dumps(result, indent=2, sort_keys=True) if as_json else format_evaluation(result))
    if not no_record:
        try:
            kept = record_evaluation(result)
        except OutputLocked as exc:
            click.echo(f"not recorded in the run folder: {exc}", err=True)
        else:
            click.echo(f"recorded in {kept} and {run / rf.CARD}", err=True)
