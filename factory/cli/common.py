"""What several commands share: loading a job argument, its summary, the closing report and common options."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click
from click.shell_completion import CompletionItem

from factory.core.presets import preset_names, resolve_job
from factory.core.spec import JobSpec, load_spec

CHECKPOINT = click.option(
    "--checkpoint",
    default="best",
    show_default=True,
    help="best, last, or step-N: the weights of the evaluation at step N (training spec keep_evaluation_checkpoints).",
)

# One default for every command: a GPU when torch sees one, as users of gqcnn and Lightning expect.
DEVICE_OPTION = click.option(
    "--device",
    type=click.Choice(["auto", "cpu", "cuda"]),
    default="auto",
    show_default=True,
    help="auto: cuda when torch sees a GPU, else cpu (cuda: bf16 autocast, channels-last).",
)


class LocalPath(click.Path):
    """``click.Path`` for what must be local (a run folder, a picture): a URL is refused (OutputError) rather than
    made a local path (``Path("s3://b/x")`` is ``s3:/b/x``, and writing it makes a local folder ``s3:``)."""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, str) and "://" in value:  # a wrong option: a usage error (exit 2), naming the URL
            self.fail(f"{value} must be a local path, not a URL", param, ctx)
        return super().convert(value, param, ctx)


def complete_spec(*kinds: str):
    """Shell completion of a spec argument: the built-in spec names of ``kinds`` ('job', 'train') that start with
    what was typed, else the shell's own file names (click's bash script lets a later 'file' item reset the list,
    so it goes first)."""

    def complete(ctx: click.Context, param: click.Parameter, incomplete: str) -> list[CompletionItem]:
        names = sorted({n for kind in kinds for n in preset_names(kind) if n.startswith(incomplete)})
        return [CompletionItem(incomplete, type="file"), *(CompletionItem(n) for n in names)]

    return complete


SET_OPTION = click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="KEY.PATH=VALUE",
    help="Set a spec field (repeatable; YAML values: 10, [can, mug], null), validated like the file. A job records "
    "the resulting spec in job.json, a training run in train.json.",
)


def load_job(job: str | None, sets: tuple[str, ...] = ()) -> tuple[Path, JobSpec]:
    """Resolve and validate a job argument with ``sets`` (``--set``) applied (a missing job or an invalid spec
    raises, which the group reports)."""
    path = resolve_job(job)
    return path, load_spec(path, sets)


def job_summary(path: Path, spec: JobSpec, out: str | None = None) -> str:
    """What a job will do, in a few lines; ``out``: where it writes (default: the spec's storage.uri)."""
    o, g, c = spec.objects, spec.grasps, spec.camera
    return "\n".join(
        [
            f"job        {spec.name} ({path})",
            f"config     sha256 {spec.config_hash()[:16]}…  seed {spec.seed}",
            f"objects    {o.count} from {o.source}, {o.scaling_text()}",
            f"grasps     {g.sampling_text()}",
            f"quality    robust Ferrari-Canny, {spec.quality.num_quality_samples} samples, "
            f"positive when ε > {spec.quality.label_threshold}",
            f"images     {c.images_per_stable_pose} per stable pose, {c.width_px}×{c.height_px} px, "
            f"{spec.patch.final_px}×{spec.patch.final_px} grasp images",
            f"storage    {spec.storage.format} → {out or spec.output_uri()}",
        ]
    )


def report(lines: list[str], summary: dict[str, Any], as_json: bool) -> None:
    """A command's closing summary: its lines on stdout, or with --json the lines on stderr and ``summary`` as
    JSON on stdout (so that stdout can be piped)."""
    for line in lines:
        click.echo(line, err=as_json)
    if as_json:
        click.echo(json.dumps(summary, indent=2, sort_keys=True))


JSON_OPTION = click.option(
    "--json", "as_json", is_flag=True, help="Also print a summary as JSON on stdout (the text goes to stderr)."
)


def train_options(command):
    """--train, --train-out and --device: train a GQ-CNN once the dataset is complete."""
    command = DEVICE_OPTION(command)
    command = click.option(
        "--train-out", type=LocalPath(file_okay=False, path_type=Path), help="Run folder (default: DATASET-NAME)."
    )(command)
    return click.option(
        "--train",
        "train_config",
        shell_complete=complete_spec("train"),
        help="Then train: a training spec file or built-in name (e.g. gqcnn-2017).",
    )(command)
