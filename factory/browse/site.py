"""``factory browse``: a dataset (and optionally a training run) as a static HTML site that needs no server.

Layout of SITE/::

    index.html              the page: card, statistics, objects, grasp gallery (filterable), the run
    site.json               what the site was built from (dataset version, sample, run); marks the folder as a site
    assets/style.css, assets/browse.js
    plots/*.png             the dataset's statistics, drawn afresh from the arrays
    grasps/<index>.png      the sampled grasp images, 96 px, normalised per image
    objects/<id>-<k>.png    each shown object in its stable pose k, resting on the table
    run/…                   the run's ROC and precision-recall plots and benchmark galleries, as the run wrote them

Everything the page says of the dataset is computed from the dataset as it is opened (verified like any reader):
the statistics and plots from its label arrays, the card rewritten when the stored one names another version. Only
a sample of the datapoints is shown (:mod:`factory.browse.sample`). The folder is built beside its target and
renamed into place; an existing folder is replaced only when it is a site itself (it holds ``site.json``).
"""

from __future__ import annotations

import io
import json
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from jinja2 import Environment, FileSystemLoader, StrictUndefined
from markdown_it import MarkdownIt
from PIL import Image
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

from factory.browse.charts import run_charts
from factory.browse.sample import (
    DEFAULT_OBJECTS_PER_FAMILY,
    DEFAULT_SAMPLE,
    SAMPLE_SEED,
    GraspSample,
    chosen_objects,
    load_objects,
    sample_grasps,
)
from factory.core.errors import AlreadyExists, NotFound, Refused
from factory.core.formats import MergeSource
from factory.core.layout import CARD_FILE
from factory.core.progress import progress as progress_on_stderr
from factory.core.storage import OutputStore, write_file_atomic
from factory.datasets.dataset import Dataset, DatasetLocation, open_dataset
from factory.datasets.dataset_builder import partial_folder, target_building
from factory.datasets.report.card import dataset_card, dataset_manifests
from factory.datasets.report.gallery import grasp_tile
from factory.datasets.report.plots import PLOT_FILES, plot_epsilon, plot_families, plot_per_object
from factory.datasets.statistics import check_band, compute_stats
from factory.planning.benchmark import job_output_objects
from factory.training import run_files as rf
from factory.training.report import PLOT_FILES as RUN_PLOT_FILES
from factory.training.report import read_benchmarks
from workers.objects.thumbnail import shaded_thumbnail

SITE_FILE = "site.json"
SITE_FORMAT = 1
ASSETS = Path(__file__).parent / "assets"
TILE_PX = 96
THUMBNAIL_PX = 128
RUN_PLOTS = ("roc", "precision_recall")


class SiteExists(AlreadyExists):
    """The site's folder holds something that is not a site; it is never overwritten."""


class RunMismatch(Refused, ValueError):
    """The run was trained on another dataset version than the one being browsed."""


@dataclass(frozen=True)
class SiteSummary:
    """What ``build_site`` wrote: the folder, the dataset version, how many datapoints and objects it shows, and
    why objects are missing (None when they are shown)."""

    folder: Path
    version_id: str
    grasps: int
    objects: int
    objects_note: str | None
    run: str | None


def _markdown_html(text: str) -> str:
    """Markdown (a card) as HTML: front matter dropped, raw HTML in the source escaped, images and links to files
    beside the card left out (the page draws its own figures, from the data)."""
    if text.startswith("---\n"):
        end = text.find("\n---\n", 4)
        text = text[end + 5 :] if end >= 0 else text
    md = MarkdownIt("commonmark", {"html": False}).enable("table")
    tokens = md.parse(text)
    for token in tokens:
        kept, unlinked = [], False
        for child in token.children or ():
            if child.type == "image":
                continue
            # A link to a file beside the card (gallery.png) points nowhere in the site: its text stays, plain.
            if child.type == "link_open" and "://" not in str(child.attrGet("href") or "://"):
                unlinked = True
                continue
            if child.type == "link_close" and unlinked:
                unlinked = False
                continue
            kept.append(child)
        if token.children:
            token.children = kept
    return md.renderer.render(tokens, md.options, {})


def _card_text(ds: Dataset, stats: dict[str, Any]) -> str:
    """The stored card when it was written for this version (its front matter's version_id), else a new one."""
    if ds.store.exists(CARD_FILE):
        text = ds.store.read_bytes(CARD_FILE).decode("utf-8", errors="replace")
        if f"version_id: {json.dumps(ds.version)}" in text.split("\n---\n", 1)[0]:
            return text
    return dataset_card(ds, stats, check_band(stats), dataset_manifests(ds))


def _png(image: Image.Image) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format="PNG", optimize=False)
    return buffer.getvalue()


def _grasp_entries(sample: GraspSample, folder: Path, bar, task) -> list[dict[str, Any]]:
    entries = []
    scale = max(1, TILE_PX // sample.images.shape[1])
    (folder / "grasps").mkdir()
    for k, index in enumerate(sample.indices):
        name = f"grasps/{int(index)}.png"
        (folder / name).write_bytes(_png(Image.fromarray(grasp_tile(sample.images[k], scale), mode="L")))
        entries.append(
            {
                "index": int(index),
                "src": name,
                "epsilon": float(sample.epsilon[k]),
                "positive": bool(sample.positive[k]),
                "collision_free": bool(sample.collision_free[k]),
                "gripper_depth_m": float(sample.gripper_depth[k]),
                "object_id": sample.object_ids[k],
                "family": sample.families[k],
                "pose_index": sample.pose_indices[k],
            }
        )
        bar.advance(task)
    return entries


def _object_entries(
    ds: Dataset, stats: dict[str, Any], job: str | None, per_family: int, folder: Path, bar, task
) -> tuple[list[dict[str, Any]], str | None]:
    """The objects section's entries and, when there are none, why."""
    source = ds.record.source
    where = job or (source.output_uri if isinstance(source, MergeSource) else None)
    if where is None:
        return [], "This dataset was imported, so no job output holds its meshes; pass --job to show them."
    store = OutputStore(where)
    if not store.is_dir("objects"):
        hint = "" if job else " (the job output it was merged from); pass --job JOB_OUTPUT where it is now"
        return [], f"No object records at {store.url('objects')}{hint}."
    loaders = dict(job_output_objects(where))
    ids = chosen_objects(ds, per_family)
    bar.update(task, total=len(ids))
    objects = load_objects(ds, loaders, ids, store.url("objects"))
    per_pose = {(p["object_id"], p["pose_index"]): p for p in stats["stable_poses"].values()}
    (folder / "objects").mkdir()
    entries = []
    for object_id, obj in objects.items():
        poses = []
        for k, (transform, probability) in enumerate(zip(obj.poses.transforms, obj.poses.probabilities, strict=True)):
            figures = per_pose.get((object_id, k))
            if figures is None:  # a pose the job kept but the dataset has no datapoints of
                continue
            name = f"objects/{object_id}-{k}.png"
            resting = obj.mesh.copy()
            resting.apply_transform(transform)
            (folder / name).write_bytes(_png(Image.fromarray(shaded_thumbnail(resting, THUMBNAIL_PX))))
            poses.append({"index": k, "src": name, "probability": float(probability), **figures})
        entries.append({"object_id": object_id, "family": stats["objects"][object_id]["family"], "poses": poses})
        bar.advance(task)
    return entries, None


def _run_section(run: Path, ds: Dataset, folder: Path) -> dict[str, Any]:
    record = rf.read_record(run)
    trained_on = record["dataset"]["version_id"]
    if trained_on != ds.version:
        raise RunMismatch(
            f"{run} was trained on dataset version {trained_on}, but {ds.uri} is version {ds.version}: browse the "
            "run with the dataset it was trained on"
        )
    rows = rf.read_metrics(run)
    (folder / "run").mkdir()
    plots = []
    for key in RUN_PLOTS:
        path = run / rf.PLOTS / RUN_PLOT_FILES[key]
        if path.is_file():
            shutil.copyfile(path, folder / "run" / path.name)
            plots.append({"src": f"run/{path.name}", "title": key.replace("_", "-")})
    benchmarks = []
    for b in read_benchmarks(run):
        gallery = run / rf.BENCHMARKS / b.job.name / "gallery.png"
        src = None
        if gallery.is_file():
            src = f"run/benchmark-{b.job.name}.png"
            shutil.copyfile(gallery, folder / src)
        benchmarks.append(
            {
                "job": b.job.name,
                "trials": b.trials,
                "rates": {name: p.success_rate for name, p in b.policies.items()},
                "of_oracle": b.of_oracle,
                "checkpoint": b.model.get("checkpoint"),
                "gallery": src,
            }
        )
    card = (run / rf.CARD).read_text(encoding="utf-8") if (run / rf.CARD).is_file() else ""
    return {
        "path": str(run),
        "recipe": record["spec"].get("name"),
        "split": record["dataset"]["split"],
        "rows": rows,
        "charts": run_charts(rows),
        "plots": plots,
        "benchmarks": benchmarks,
        "card_html": _markdown_html(card) if card else "",
    }


def _replace(work: Path, target: Path) -> None:
    """Rename the finished ``work`` folder onto ``target``, replacing a site there (never anything else)."""
    if target.exists():
        if not (target / SITE_FILE).is_file():
            raise SiteExists(f"{target} exists and is not a site written by factory browse; choose a new folder")
        old = target.with_name(f".{target.name}.old-{uuid.uuid4().hex[:8]}")
        target.rename(old)
        work.rename(target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        work.rename(target)


def build_site(
    dataset: DatasetLocation,
    out: str | Path,
    run: str | Path | None = None,
    job: str | None = None,
    sample: int = DEFAULT_SAMPLE,
    objects_per_family: int = DEFAULT_OBJECTS_PER_FAMILY,
    progress: bool = True,
) -> SiteSummary:
    """Write the site of the module docstring for ``dataset`` into the folder ``out``: ``sample`` datapoints in the
    gallery, ``objects_per_family`` objects of each family from ``job`` (default: the job output the dataset was
    merged from, where it still is), and the run ``run`` when given (refused, :class:`RunMismatch`, when it was
    trained on another version). The folder is built beside ``out`` under its lock and renamed into place."""
    target = Path(out).absolute()
    if target.exists() and not (target / SITE_FILE).is_file():
        raise SiteExists(f"{target} exists and is not a site written by factory browse; choose a new folder")
    if run is not None and not (Path(run) / rf.TRAIN_FILE).is_file():
        raise NotFound(f"{run}: no {rf.TRAIN_FILE}; is it a training run?")
    target.parent.mkdir(parents=True, exist_ok=True)
    columns = (TextColumn("browse {task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with target_building(target, "factory browse"):
        work = partial_folder(target)
        try:
            with open_dataset(dataset) as ds, progress_on_stderr(*columns, enabled=progress) as bar:
                run_dir = None if run is None else Path(run)
                summary = _write_site(ds, work, run_dir, job, sample, objects_per_family, bar)
            _replace(work, target)
        except BaseException:
            shutil.rmtree(work, ignore_errors=True)
            raise
    return SiteSummary(target, *summary)


def _write_site(
    ds: Dataset, work: Path, run: Path | None, job: str | None, sample: int, objects_per_family: int, bar
) -> tuple[str, int, int, str | None, str | None]:
    """Every file of the site into ``work``; (version id, grasps, objects, objects note, run) of what it shows."""
    run_section = _run_section(run, ds, work) if run is not None else None
    stats = compute_stats(ds)
    (work / "plots").mkdir()
    plot_epsilon(stats, work / "plots" / PLOT_FILES["robust_epsilon_hist"])
    plot_families(stats, work / "plots" / PLOT_FILES["positive_fraction_by_family"])
    plot_per_object(stats, work / "plots" / PLOT_FILES["datapoints_per_object"])
    grasps_task = bar.add_task("grasp images", total=min(sample, ds.num_datapoints))
    grasps = _grasp_entries(sample_grasps(ds, stats["threshold"], sample), work, bar, grasps_task)
    objects_task = bar.add_task("objects", total=None)
    objects, objects_note = _object_entries(ds, stats, job, objects_per_family, work, bar, objects_task)
    page = (
        _environment()
        .get_template("index.html.j2")
        .render(
            name=ds.record.name or Path(ds.uri).name,
            version_id=ds.version,
            stats=stats,
            band_warning=check_band(stats),
            families=sorted(stats["families"]),
            card_html=_markdown_html(_card_text(ds, stats)),
            plots=[f"plots/{name}" for name in PLOT_FILES.values()],
            grasps=grasps,
            objects=objects,
            objects_note=objects_note,
            run=run_section,
        )
    )
    (work / "assets").mkdir()
    for asset in ("style.css", "browse.js"):
        shutil.copyfile(ASSETS / asset, work / "assets" / asset)
    write_file_atomic(work / "index.html", page.encode("utf-8"))
    site = {
        "format_version": SITE_FORMAT,
        "dataset": ds.uri,
        "version_id": ds.version,
        "num_datapoints": ds.num_datapoints,
        "sample": {"count": len(grasps), "seed": SAMPLE_SEED, "indices": [g["index"] for g in grasps]},
        "objects": [o["object_id"] for o in objects],
        "objects_note": objects_note,
        "run": None if run_section is None else str(run),
    }
    write_file_atomic(work / SITE_FILE, (json.dumps(site, indent=2, sort_keys=True) + "\n").encode("utf-8"))
    return ds.version, len(grasps), len(objects), objects_note, None if run is None else str(run)


def _environment() -> Environment:
    env = Environment(
        loader=FileSystemLoader(ASSETS), autoescape=True, undefined=StrictUndefined, keep_trailing_newline=True
    )
    env.filters["pct"] = lambda x: "–" if x is None else f"{100 * x:.1f} %"
    env.filters["num"] = lambda x: "–" if x is None else f"{x:,}"
    return env
