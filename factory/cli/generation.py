"""Generation: `run`, `resume` and `status` of a job output."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import click

from factory.cli.app import cli
from factory.cli.common import JSON_OPTION, SET_OPTION, complete_spec, job_summary, load_job, report, train_options
from factory.cli.datasets import merge_into
from factory.cli.training import then_train, train_spec
from factory.core import stopping
from factory.core.errors import EXIT_REFUSED, NotFound
from factory.core.spec import JobSpec


def print_result(result, as_json: bool) -> None:
    # The rate of what this run made: a resume that kept most shards would otherwise look fast.
    rate = result.datapoints_run / max(result.seconds, 1e-9)
    frac = result.positives / max(result.datapoints, 1)
    o, s = result.objects, result.shards
    lines = [
        f"output     {result.output_uri}",
        f"objects    {o['done']} analysed, {o['quarantined']} quarantined, {o['failed']} failed",
        f"shards     {s['done']} committed ({result.shards_run} run now, {result.shards_reused} kept), "
        f"{s['failed']} failed",
        f"datapoints {result.datapoints:,} ({frac:.1%} positive; Dex-Net 2.0: 21.2%)",
        f"time       {result.seconds:.1f} s ({result.datapoints_run:,} datapoints made now, {rate:,.0f}/s)",
    ]
    lines += [f"quarantined {oid}: {reason}" for oid, reason in result.quarantined[:10]]
    for key, reason in result.failed[:10]:
        click.echo(f"failed     {key}: {reason}", err=True)
    summary = {
        "ok": result.ok,
        "output": result.output_uri,
        "objects": result.objects,
        "shards": result.shards,
        "shards_run": result.shards_run,
        "shards_reused": result.shards_reused,
        "datapoints": result.datapoints,
        "positives": result.positives,
        "seconds": round(result.seconds, 3),
        "datapoints_run": result.datapoints_run,
        "quarantined": dict(result.quarantined),
        "failed": dict(result.failed),
    }
    report(lines, summary, as_json)


def run_generation(spec: JobSpec, out: str, address: str | None, progress: bool, as_json: bool = False) -> None:
    from factory.generation.scheduler import JobInterrupted, run_job

    try:
        result = run_job(spec, out, address=address, progress=progress)
    except (JobInterrupted, KeyboardInterrupt):
        click.echo(f"\nstopped: interrupted ({stopping.stopped_by()}); continue with: factory resume {out}", err=True)
        # Ray is shut down, the ledger saved and the lock released by now. Leaving without the interpreter's
        # finalisation: after an interrupted Ray session it sometimes crashed in native code (SIGSEGV instead of
        # 130; bench/chaos.py saw it in about one Ctrl-C in five), and nothing of ours is left to finalise.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(stopping.stop_exit_code())
    print_result(result, as_json)
    if not result.ok:
        click.echo(f"{len(result.failed)} task(s) failed; after fixing the cause: factory resume {out}", err=True)
        sys.exit(EXIT_REFUSED)


@cli.command()
@SET_OPTION
@click.argument("job", required=False, shell_complete=complete_spec("job"))
@click.option("--out", "out", help="Output URI: a folder or an fsspec URL (default: the spec's storage.uri).")
@click.option(
    "--address",
    help="Ray cluster to join: auto, ray://host:10001 or host:port (default: $RAY_ADDRESS, else a local Ray).",
)
@click.option("--dataset", "dataset_dir", help="Then merge into this dataset (a folder or an fsspec URL).")
@train_options
@click.option("--no-progress", is_flag=True, help="Do not show the progress bar.")
@JSON_OPTION
def run(job, out, address, dataset_dir, train_config, train_out, device, no_progress, as_json, sets) -> None:
    """Run a generation job (default: the built-in smoke job). Re-running it on the same output resumes.

    With --dataset, merge the finished job into a dataset; with --train too, then train a GQ-CNN on it."""
    path, spec = load_job(job, sets)
    if train_config is not None:
        if dataset_dir is None:
            raise click.UsageError("--train needs --dataset (the folder to merge into and train on)")
        train_spec(train_config, Path("."), False, {})  # a bad training spec fails before anything runs
    out = out or spec.output_uri()
    click.echo(job_summary(path, spec, out), err=as_json)
    run_generation(spec, out, address, not no_progress, as_json)
    if dataset_dir is not None:
        merge_into(out, dataset_dir, "zarr", False, 0.8, not no_progress, as_json)
        then_train(dataset_dir, train_config, train_out, device, not no_progress)


def job_spec(uri: str) -> JobSpec:
    """The spec of the job output at ``uri``, checked against the config hash its job.json records."""
    from factory.core.layout import JOB_FILE
    from factory.core.storage import OutputStore
    from factory.generation.job_output import absolute_uri, read_job

    store = OutputStore(absolute_uri(uri))
    if not store.exists(JOB_FILE):
        raise NotFound(f"{uri}: no {JOB_FILE}: not a job output")
    return read_job(store)[1]


@cli.command()
@click.argument("uri")
@click.option("--address", help="Ray cluster to join (default: $RAY_ADDRESS, else a local Ray).")
@click.option("--no-progress", is_flag=True, help="Do not show the progress bar.")
@JSON_OPTION
def resume(uri: str, address: str | None, no_progress: bool, as_json: bool) -> None:
    """Verify a job's committed records and shards and run only what is missing, failed or corrupt."""
    spec = job_spec(uri)
    run_generation(spec, uri, address, not no_progress, as_json)


@cli.command()
@click.argument("uri")
@click.option("--json", "as_json", is_flag=True, help="Print the ledger's totals and problems as JSON.")
def status(uri: str, as_json: bool) -> None:
    """Show a job's progress from its ledger; works while the job runs."""
    from factory.generation.job_status import read_status, status_document, status_lines

    ledger, driver = read_status(uri)
    if as_json:
        click.echo(json.dumps(status_document(ledger, driver), indent=2))
    else:
        click.echo("\n".join(status_lines(ledger, driver)))
