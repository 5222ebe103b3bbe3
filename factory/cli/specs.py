"""Job specs: `validate`, `schema`, `jobs`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from factory.cli.app import cli
from factory.cli.common import SET_OPTION, complete_spec, job_summary
from factory.core.errors import FactoryError, exit_code
from factory.core.presets import preset_names, resolve_job
from factory.core.spec import json_schema, load_spec
from factory.core.spec_files import SpecError

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


@cli.command()
@SET_OPTION
@click.argument("jobs", nargs=-1, required=True, shell_complete=complete_spec("job", "train"))
@click.option("--quiet", "-q", is_flag=True, help="Print nothing on success.")
@click.option(
    "--resolved", is_flag=True, help="Print the fully resolved spec as JSON on stdout (the summary goes to stderr)."
)
@click.option(
    "--gripper-png",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Draw the (one) job's gripper collision geometry, three views, into this PNG.",
)
def validate(
    jobs: tuple[str, ...], quiet: bool, resolved: bool, sets: tuple[str, ...], gripper_png: Path | None
) -> None:
    """Check job specs and training specs (files or built-in names); writes nothing but a --gripper-png asked for.
    Every problem is reported; the exit code is that of the first (3 an invalid spec, 4 a missing one)."""
    from factory.core.presets import SpecNotFound, preset_names, resolve_train, spec_kind
    from factory.generation.gripper_mesh import gripper_collision_mesh
    from factory.generation.objects import SourceError, object_sources
    from factory.training.spec import load_train_spec

    if gripper_png is not None and len(jobs) != 1:
        raise click.UsageError(f"--gripper-png draws one job's gripper; {len(jobs)} specs were given")
    codes = []
    for job in jobs:
        try:
            try:
                path = resolve_job(job)
            except FileNotFoundError:
                try:
                    path = resolve_train(job)
                except SpecNotFound:
                    jobs_known, trains = ", ".join(preset_names("job")), ", ".join(preset_names("train"))
                    raise SpecNotFound(
                        f"no spec file '{job}' and no built-in spec of that name (job specs: {jobs_known}; "
                        f"training specs: {trains})"
                    ) from None
            if spec_kind(path) == "train":
                if gripper_png is not None:
                    raise click.UsageError(f"--gripper-png draws a job's gripper; {path} is a training spec")
                train_spec = load_train_spec(path, sets)
                if not quiet:
                    click.echo(f"valid: {path} (training spec {train_spec.name})", err=resolved)
                if resolved:
                    click.echo(json.dumps(train_spec.model_dump(mode="json"), indent=2))
                continue
            spec = load_spec(path, sets)
            try:
                object_sources(spec)  # what `run` refuses: a missing mesh folder, no meshes in it, no pybullet_data
            except SourceError as exc:
                raise SpecError(str(path), [f"objects ({spec.objects.source}): {exc}"]) from None
            try:
                gripper_mesh = gripper_collision_mesh(spec)  # and a gripper mesh missing or not the spec's file
            except SourceError as exc:
                raise SpecError(str(path), [str(exc)]) from None
            if gripper_png is not None:
                from factory.generation.gripper_figure import save_gripper_figure

                save_gripper_figure(spec.gripper, gripper_png, gripper_mesh)
        except FactoryError as exc:
            click.echo(f"error: {exc}", err=True)
            codes.append(exit_code(exc))
            continue
        if not quiet:
            # With --resolved, stdout is the JSON alone, so that it can be piped.
            click.echo(f"valid: {path}\n{job_summary(path, spec)}", err=resolved)
            if gripper_png is not None:
                click.echo(f"gripper      {gripper_png}", err=resolved)
        if resolved:
            click.echo(json.dumps(spec.model_dump(mode="json"), indent=2))
    sys.exit(codes[0] if codes else 0)


@cli.command()
@click.option("--indent", default=2, show_default=True, help="JSON indentation.")
@click.option("--train", "train_schema", is_flag=True, help="The schema of a training spec instead.")
def schema(indent: int, train_schema: bool) -> None:
    """Print the JSON Schema of a job spec (or, with --train, of a training spec)."""
    from factory.training.spec import TrainSpec

    schema = TrainSpec.model_json_schema() if train_schema else json_schema()
    # The dialect pydantic writes, named so that editors and validators read the file as that draft.
    click.echo(json.dumps({"$schema": JSON_SCHEMA_DIALECT, **schema}, indent=indent))


@cli.command()
def jobs() -> None:
    """List the built-in job specs and training specs."""
    for name in preset_names():
        click.echo(name)
    for name in preset_names("train"):
        click.echo(f"{name} (training)")


@cli.command()
@click.argument("shell", type=click.Choice(["bash", "zsh", "fish"]))
def completion(shell: str) -> None:
    """Print the shell completion script (commands, options, built-in spec names); e.g. in ~/.bashrc:
    eval "$(factory completion bash)"."""
    from click.shell_completion import get_completion_class

    script = get_completion_class(shell)
    assert script is not None  # click ships all three
    click.echo(script(cli, {}, "factory", "_FACTORY_COMPLETE").source())
