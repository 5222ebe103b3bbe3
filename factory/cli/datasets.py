"""Datasets: `merge`, `audit`, `diff`, `stats`, `export` and `import`."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from factory.cli.app import cli
from factory.cli.common import JSON_OPTION, report, train_options
from factory.cli.training import then_train, train_spec
from factory.core.errors import EXIT_REFUSED
from factory.datasets.gqcnn.layout import COMPRESSIONS, DEFAULT_COMPRESSION

if TYPE_CHECKING:
    from factory.datasets.peer import PeerReport


@cli.command()
@click.argument("uri")
@click.option(
    "--dataset", "dataset_dir", required=True, help="New dataset: a folder, or an fsspec URL (s3://bucket/ds, gs://…)."
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["zarr", "hdf5"]),
    default="zarr",
    show_default=True,
    help="zarr: one Zarr v3 group; hdf5: virtual datasets over the job's HDF5 shards (no copy).",
)
@click.option(
    "--layout",
    type=click.Choice(["auto", "shards", "concatenated"]),
    default="auto",
    show_default=True,
    help="Zarr only. shards: keep each shard's arrays as the job wrote them, hard-linked where the job output is "
    "on the same file system (fast, no second copy); concatenated: one array per field, re-encoded; auto: shards "
    "when the job's shards are local Zarr.",
)
@click.option(
    "--copy",
    "copy_files",
    is_flag=True,
    help="In the shard layout, write copies of the shards' files instead of hard links (links share the job "
    "output's immutable files: no second copy on disk, but damage to one file shows in both).",
)
@click.option("--allow-partial", is_flag=True, help="Merge even if planned shards are missing; record which.")
@click.option(
    "--peer",
    "peer_report",
    type=click.Path(dir_okay=False),
    help="A peer report (bench/peer/): the card and stats.json show its positive fraction beside this one.",
)
@click.option(
    "--train-pct",
    default=0.8,
    show_default=True,
    type=click.FloatRange(0.0, 1.0, min_open=True, max_open=True),
    help="Training share of each split.",
)
@train_options
@click.option("--no-progress", is_flag=True, help="Do not show the progress bar.")
@JSON_OPTION
def merge(
    uri,
    dataset_dir,
    fmt,
    layout,
    copy_files,
    allow_partial,
    peer_report,
    train_pct,
    train_config,
    train_out,
    device,
    no_progress,
    as_json,
) -> None:
    """Merge a job's committed shards into one versioned dataset, with splits, statistics and a card.

    With --train, then train a GQ-CNN on the new dataset (the spec is checked before merging)."""
    if train_config is not None:
        train_spec(train_config, Path("."), False, {})
    from factory.datasets.peer import load_peer_report

    peer = load_peer_report(peer_report) if peer_report else None  # a bad report fails before anything is written
    merge_into(uri, dataset_dir, fmt, allow_partial, train_pct, not no_progress, as_json, layout, not copy_files, peer)
    then_train(dataset_dir, train_config, train_out, device, not no_progress)


def merge_into(
    uri: str,
    dataset_dir: str,
    fmt: str,
    allow_partial: bool,
    train_pct: float,
    progress: bool,
    as_json: bool = False,
    layout: str = "auto",
    links: bool = True,
    peer: PeerReport | None = None,
) -> None:
    from factory.datasets.merge import merge_job

    result = merge_job(
        uri, dataset_dir, fmt, allow_partial, train_pct, progress=progress, layout=layout, links=links, peer=peer
    )
    lines = [
        f"dataset    {result.dataset} (version {result.version_id}, {result.layout} layout)",
        f"merged     {result.datapoints:,} datapoints from {result.shards} shards in {result.seconds:.1f} s",
    ]
    if result.missing:
        lines.append(f"partial    {len(result.missing)} planned part(s) missing, recorded in dataset.json")
    for ids in result.duplicates:
        lines.append(f"duplicate  {', '.join(ids)} have the same mesh: one object to the object- and pose-wise splits")
    summary = {
        "dataset": str(result.dataset),
        "version_id": result.version_id,
        "datapoints": result.datapoints,
        "shards": result.shards,
        "layout": result.layout,
        "seconds": round(result.seconds, 3),
        "missing": list(result.missing),
        "duplicates": [list(ids) for ids in result.duplicates],
    }
    report(lines, summary, as_json)


def open_dataset_checked(path: str):
    from factory.datasets.dataset import open_dataset

    return open_dataset(path)


@cli.command()
@click.argument("dataset")
@click.option(
    "--reproduce",
    default=0,
    show_default=True,
    type=click.IntRange(min=0),
    help="Regenerate this many random shards and compare.",
)
@click.option("--seed", default=0, show_default=True, help="Which shards --reproduce picks.")
@click.option(
    "--deep",
    is_flag=True,
    help="Decode every shard of the shard layout and check its arrays and their finite values, where hashing "
    "its stored files against its manifest would do (shards of jobs made before manifests recorded them are "
    "always decoded).",
)
@click.option("--no-progress", is_flag=True, help="Do not show the progress bar.")
@JSON_OPTION
def audit(dataset: str, reproduce: int, seed: int, deep: bool, no_progress: bool, as_json: bool) -> None:
    """Verify a dataset: schema, counts, continuity, duplicates, checksums, manifests, statistics."""
    from factory.datasets.audit import audit_dataset

    result = audit_dataset(dataset, reproduce=reproduce, seed=seed, progress=not no_progress, deep=deep)
    summary = {"dataset": result.dataset, "ok": result.ok, "deep": deep, "checks": result.checks}
    report(result.render().splitlines(), summary, as_json)
    sys.exit(0 if result.ok else EXIT_REFUSED)


@cli.command()
@click.argument("a")
@click.argument("b")
@click.option("--json", "as_json", is_flag=True, help="Print the differences as JSON.")
def diff(a: str, b: str, as_json: bool) -> None:
    """Differences of content (by digest), config, code and package versions, objects, counts and label statistics."""
    from factory.datasets.diff import diff_datasets, render

    da, db = open_dataset_checked(a), open_dataset_checked(b)
    diffs = diff_datasets(da, db)
    click.echo(json.dumps(diffs, indent=2) if as_json else render(da, db, diffs))


@cli.command()
@click.argument("dataset")
@click.option("--json", "as_json", is_flag=True, help="Print the full statistics as JSON.")
@click.option(
    "--band",
    nargs=2,
    type=click.FloatRange(0.0, 1.0),
    default=(0.10, 0.35),
    show_default=True,
    metavar="LOW HIGH",
    help="Expected band of the positive fraction; outside it a warning goes to stderr (the exit code stays 0).",
)
@click.option(
    "--threshold",
    type=click.FloatRange(min=0.0),
    help="δ: positive when robust ε > δ (default: the dataset config's quality.label_threshold).",
)
@click.option(
    "--peer",
    "peer_report",
    type=click.Path(dir_okay=False),
    help="A peer report (bench/peer/): show its positive fraction over the objects both labelled.",
)
def stats(
    dataset: str, as_json: bool, band: tuple[float, float], threshold: float | None, peer_report: str | None
) -> None:
    """Label statistics of a merged dataset: positive fraction (vs Dex-Net 2.0's 21.2%, and a peer's with
    --peer), collision-free rate, per-family table and datapoints per object. Reads the label fields only; writes
    nothing."""
    from factory.datasets.dataset import open_dataset
    from factory.datasets.peer import compare_with_peer, format_peer, load_peer_report
    from factory.datasets.statistics import check_band, compute_stats, format_summary

    low, high = band
    if low > high:
        raise click.BadParameter(f"LOW ({low}) is above HIGH ({high})", param_hint="--band")
    peer = load_peer_report(peer_report) if peer_report else None  # a bad report fails before the dataset is read
    with open_dataset(dataset) as ds:  # dataset.json is validated as it is opened
        result = compute_stats(ds, threshold)
        if peer is not None:
            result["peer"] = compare_with_peer(ds, result, peer)
    text = format_summary(result)
    if peer is not None:
        lines = text.split("\n")
        text = "\n".join(lines[:4] + format_peer(result["peer"]) + lines[4:])
    click.echo(json.dumps(result, sort_keys=True, indent=2) if as_json else text)
    warning = check_band(result, low, high)
    if warning:
        click.echo(f"warning: {warning}", err=True)


def size_text(n: int) -> str:
    return f"{n / 1e9:.2f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB"


@cli.command()
@click.argument("dataset")
@click.argument("out")
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["gqcnn", "parquet"]),
    default="gqcnn",
    show_default=True,
    help="gqcnn: its tensor layout (every field and split; gqcnn's trainer reads it). parquet: one split's train "
    "and validation rows in the Hugging Face layout (datasets.load_dataset reads it).",
)
@click.option(
    "--split",
    type=click.Choice(["image_wise", "stable_pose_wise", "object_wise"]),
    help="parquet: the split whose parts become the train and validation files (default image_wise).",
)
@click.option(
    "--datapoints-per-file",
    type=click.IntRange(1),
    help="Rows per file (default: 1,000 for gqcnn, as the released data; 50,000 for parquet).",
)
@click.option(
    "--compression",
    type=click.Choice(COMPRESSIONS),
    help="gqcnn tensor files: 'none' (stored), 'deflate-N' (zlib level N; np.savez_compressed is deflate-6) or "
    "'auto', the default (deflate-1 for the fields it at least halves, the rest stored: on the m14 data 4.2 kB "
    "per datapoint, against 5.2 for 'none' and 3.1 for deflate-6, which takes 8 times the CPU). np.load reads every "
    "one. Parquet files are zstd-compressed.",
)
@click.option("--no-progress", is_flag=True, help="Do not show the progress bar.")
@JSON_OPTION
def export(
    dataset: str,
    out: str,
    fmt: str,
    split: str | None,
    datapoints_per_file: int | None,
    compression: str | None,
    no_progress: bool,
    as_json: bool,
) -> None:
    """Export DATASET into a new folder OUT: gqcnn's tensor layout (config.json, tensors/, splits/) or Parquet
    (data/train-*.parquet, data/validation-*.parquet, a card). Either may be an fsspec URL (s3://bucket/prefix); OUT
    is refused before anything is written if it exists or cannot be written."""
    from factory.datasets.dataset import open_dataset

    if fmt == "parquet":
        if compression is not None:
            raise click.UsageError("--compression is for --format gqcnn; Parquet files are zstd-compressed")
        export_parquet_command(dataset, out, split or "image_wise", datapoints_per_file, not no_progress, as_json)
        return
    if split is not None:
        raise click.UsageError("--split is for --format parquet; a gqcnn export holds every split")
    from factory.datasets.gqcnn.export import export_gqcnn
    from factory.datasets.gqcnn.importer import describe
    from factory.datasets.gqcnn.layout import DATAPOINTS_PER_FILE

    info: dict[str, Any] = {}
    # Described as built, before it is renamed or uploaded: a remote export is not read back for its summary.
    export_gqcnn(
        dataset,
        out,
        datapoints_per_file=datapoints_per_file or DATAPOINTS_PER_FILE,
        compression=compression or DEFAULT_COMPRESSION,
        progress=not no_progress,
        on_built=lambda folder: info.update(describe(folder)),
    )
    version = open_dataset(dataset).version
    n = info["datapoints"]
    lines = [
        f"exported   {n:,} datapoints of dataset {version} ({dataset}) → {out} ({fmt})",
        f"fields     {len(info['fields'])}, {info['files_per_field']} file(s) each of "
        f"{info['datapoints_per_file']} datapoints: {', '.join(info['fields'])}",
        f"splits     {', '.join(info['splits']) or 'none'}",
        f"size       {size_text(info['bytes'])} ({info['bytes'] / max(n, 1):,.0f} bytes per datapoint)",
    ]
    report(lines, {"dataset": dataset, "version_id": version, "out": out, "format": fmt, **info}, as_json)


def export_parquet_command(
    dataset: str, out: str, split: str, datapoints_per_file: int | None, progress: bool, as_json: bool
) -> None:
    from factory.datasets.parquet_export import DATAPOINTS_PER_FILE, export_parquet

    built: dict[str, Any] = {}
    export_parquet(
        dataset,
        out,
        split=split,
        datapoints_per_file=datapoints_per_file or DATAPOINTS_PER_FILE,
        progress=progress,
        on_built=built.update,
    )
    rows = ", ".join(f"{name} {count:,}" for name, count in built["rows"].items())
    lines = [
        f"exported   split {split} of dataset {built['version_id']} ({dataset}) → {out} (parquet): {rows} rows",
        f"files      {built['files']} ({', '.join(built['columns'])})",
        f"size       {size_text(built['bytes'])}",
    ]
    report(lines, {"dataset": dataset, "out": out, "format": "parquet", "split": split, **built}, as_json)


@cli.command(name="import")
@click.argument("src")
@click.option(
    "--format", "fmt", type=click.Choice(["gqcnn"]), default="gqcnn", show_default=True, help="Layout of SRC."
)
@click.option("--dataset", "dataset", required=True, help="Dataset to create: a folder or an fsspec URL.")
@click.option("--seed", default=0, show_default=True, help="Seed of the 80/20 splits made when SRC has none.")
@click.option("--no-progress", is_flag=True, help="Do not show the progress bar.")
@JSON_OPTION
def import_(src: str, fmt: str, dataset: str, seed: int, no_progress: bool, as_json: bool) -> None:
    """Import a gqcnn tensor dataset (or the flat 2017 layout) at SRC (a folder or an fsspec URL) as a new dataset."""
    from factory.datasets.dataset import open_dataset
    from factory.datasets.gqcnn.importer import import_gqcnn
    from workers.images.datapoints import field_specs

    import_gqcnn(src, dataset, progress=not no_progress, seed=seed)
    ds = open_dataset(dataset)
    meta = ds.meta
    renamed = ", ".join(f"{a} → {b}" for a, b in meta["source"]["renamed"].items())
    absent = [k for k in field_specs(32) if k not in ds.fields]
    lines = [
        f"imported   {ds.num_datapoints:,} datapoints from {src} ({meta['source']['layout']} {fmt} layout)",
        f"dataset    {dataset}  version {ds.version}",
        f"fields     {', '.join(ds.fields)}" + (f" (renamed {renamed})" if renamed else ""),
    ]
    if absent:
        lines.append(f"absent     {', '.join(absent)} (not in the source)")
    how = "imported" if meta["source"]["split_seed"] is None else f"made, seed {seed}"
    splits = ", ".join(f"{k} {v['train']:,}/{v['val']:,}" for k, v in meta["splits"].items())
    lines.append(f"splits     {splits or 'none'} ({how})")
    summary = {
        "source": src,
        "dataset": dataset,
        "version_id": ds.version,
        "datapoints": ds.num_datapoints,
        "fields": list(ds.fields),
        "absent": absent,
        "splits": meta["splits"],
    }
    report(lines, summary, as_json)
