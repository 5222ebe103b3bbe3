"""`factory browse`: a dataset (and a run trained on it) as a static HTML site."""

from __future__ import annotations

import click

from factory.cli.app import cli
from factory.cli.common import JSON_OPTION, report


@cli.command()
@click.argument("dataset")
@click.option(
    "--out",
    "out",
    required=True,
    type=click.Path(file_okay=False),
    help="The site's folder (replaced when it is a site already).",
)
@click.option(
    "--run",
    "run",
    type=click.Path(file_okay=False),
    help="A training run on this dataset version: its curves, plots and benchmarks.",
)
@click.option(
    "--job", "job", help="The job output that holds the objects (default: the one the dataset was merged from)."
)
@click.option(
    "--sample",
    type=click.IntRange(min=1),
    default=600,
    show_default=True,
    help="Datapoints in the grasp gallery (drawn with a fixed seed).",
)
@click.option(
    "--objects-per-family",
    type=click.IntRange(min=0),
    default=4,
    show_default=True,
    help="Objects shown of each family, with their stable poses.",
)
@click.option(
    "--serve", is_flag=True, help="Then serve the site over HTTP until interrupted (the files alone need no server)."
)
@click.option("--host", default="127.0.0.1", show_default=True, help="With --serve: the address to listen on.")
@click.option(
    "--port",
    type=click.IntRange(0, 65535),
    default=8000,
    show_default=True,
    help="With --serve: the port (0: any free one).",
)
@click.option("--no-progress", is_flag=True, help="No progress bars.")
@JSON_OPTION
def browse(dataset, out, run, job, sample, objects_per_family, serve, host, port, no_progress, as_json) -> None:
    """Write a static site of a merged dataset: card, per-family statistics and plots, objects in their stable
    poses, a filterable gallery of sampled grasp images with labels and ε, and a training run's curves and
    benchmarks with --run. Open SITE/index.html in a browser; --serve serves it on 127.0.0.1."""
    from factory.browse.serve import site_server
    from factory.browse.site import build_site

    site = build_site(dataset, out, run, job, sample, objects_per_family, progress=not no_progress)
    lines = [
        f"site       {site.folder / 'index.html'}",
        f"dataset    version {site.version_id}: {site.grasps:,} grasp images, {site.objects} objects",
    ]
    if site.objects_note:
        lines.append(f"objects    {site.objects_note}")
    if site.run:
        lines.append(f"run        {site.run}")
    summary = {
        "site": str(site.folder),
        "version_id": site.version_id,
        "grasps": site.grasps,
        "objects": site.objects,
        "objects_note": site.objects_note,
        "run": site.run,
    }
    report(lines, summary, as_json)
    if serve:
        server = site_server(site.folder, host, port)
        bound_port = server.server_address[1]
        click.echo(f"serving    http://{host}:{bound_port}/ (Ctrl-C stops)", err=True)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            server.server_close()
