"""`factory browse`: the static site of a dataset, driven in Debian's headless Chromium (through Playwright).

What the page shows is checked against the dataset itself, read here: the sampled datapoints' labels, families and
objects decide which tiles each filter must leave, and a tile's pixels must be its grasp image as stored."""

from __future__ import annotations

import io
import json
import shutil
import threading
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image
from test_planning import write_fixed_run

from factory.browse.serve import site_server
from factory.browse.site import SITE_FILE, RunMismatch, SiteExists, build_site
from factory.cli import cli
from factory.datasets.dataset import open_dataset

CHROMIUM = "/usr/bin/chromium"
# As the machine notes start it: no sandbox as root, and no background connections a closed network refuses.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SAMPLE = 60


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).is_file(), f"{CHROMIUM} is missing: scripts/setup.sh installs Debian's chromium"
    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


@pytest.fixture(scope="module")
def site(tiny_dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("browse") / "site"
    summary = build_site(tiny_dataset, out, sample=SAMPLE, progress=False)
    assert summary.folder == out and summary.grasps == SAMPLE
    return out


class Page:
    """A page of the site open in the browser, with every console message, page error and failed request."""

    def __init__(self, browser, url: str) -> None:
        self.page = browser.new_page(viewport={"width": 1280, "height": 900})
        self.problems: list[str] = []
        self.page.on(
            "console", lambda m: m.type in ("error", "warning") and self.problems.append(f"{m.type}: {m.text}")
        )
        self.page.on("pageerror", lambda e: self.problems.append(f"page error: {e}"))
        self.page.on("requestfailed", lambda r: self.problems.append(f"request failed: {r.url}"))
        self.page.goto(url)
        self.page.wait_for_load_state("load")

    def visible_indices(self) -> list[int]:
        return self.page.eval_on_selector_all(
            "#gallery .tile", "tiles => tiles.filter(t => !t.hidden).map(t => Number(t.dataset.index))"
        )


@pytest.fixture
def page(browser, site):
    p = Page(browser, (site / "index.html").as_uri())
    yield p
    p.page.close()


def truth(dataset: Path, indices: list[int]) -> dict[int, dict]:
    """Label, ε, family and object of each datapoint index, read from the dataset's arrays and shard rows."""
    with open_dataset(dataset) as ds:
        eps = ds.read("robust_ferrari_canny").reshape(-1)
        threshold = np.float32(ds.record.config["quality"]["label_threshold"])
        rows = ds.record.shards
        out = {}
        for i in indices:
            row = next(r for r in rows if r.start <= i < r.start + r.count)
            out[i] = {
                "eps": float(eps[i]),
                "positive": bool(eps[i] > threshold),
                "family": row.family,
                "object": row.object_id,
            }
    return out


def test_the_page_loads_without_errors_and_every_image_is_drawn(page, site):
    assert page.problems == []
    broken = page.page.eval_on_selector_all(
        "img", "ims => ims.filter(i => !i.complete || i.naturalWidth === 0).map(i => i.src)"
    )
    assert broken == []
    # Every link leads somewhere in the site: a section of the page or a file beside it.
    for href in page.page.eval_on_selector_all("a[href]", "links => links.map(a => a.getAttribute('href'))"):
        if href.startswith("#"):
            assert page.page.locator(href).count() == 1, href
        elif "://" not in href:
            assert (site / href).is_file(), href
    assert page.page.locator("#gallery .tile").count() == SAMPLE
    assert page.page.inner_text("#shown") == f"{SAMPLE} of {SAMPLE} shown"
    record = json.loads((site / SITE_FILE).read_text())
    assert page.page.inner_text("#version-id") == record["version_id"]


def test_the_sample_is_what_the_site_says_and_no_more(tiny_dataset, site, page):
    record = json.loads((site / SITE_FILE).read_text())
    indices = record["sample"]["indices"]
    with open_dataset(tiny_dataset) as ds:
        n = ds.num_datapoints
    assert n > SAMPLE  # the page holds a sample, not the dataset
    assert (
        len(indices) == len(set(indices)) == SAMPLE
        and indices == sorted(indices)
        and 0 <= min(indices) < max(indices) < n
    )
    assert page.visible_indices() == indices
    assert sorted(p.name for p in (site / "grasps").iterdir()) == sorted(f"{i}.png" for i in indices)


def test_the_filters_leave_exactly_the_datapoints_they_name(tiny_dataset, site, page):
    indices = json.loads((site / SITE_FILE).read_text())["sample"]["indices"]
    facts = truth(tiny_dataset, indices)
    p = page.page
    p.select_option("#filter-label", "positive")
    positives = [i for i in indices if facts[i]["positive"]]
    assert 0 < len(positives) < SAMPLE
    assert page.visible_indices() == positives
    assert p.inner_text("#shown") == f"{len(positives)} of {SAMPLE} shown"
    p.select_option("#filter-label", "negative")
    assert page.visible_indices() == [i for i in indices if not facts[i]["positive"]]
    p.select_option("#filter-label", "all")
    family = facts[indices[-1]]["family"]
    p.select_option("#filter-family", family)
    assert page.visible_indices() == [i for i in indices if facts[i]["family"] == family]
    p.select_option("#filter-family", "all")
    obj = facts[indices[0]]["object"]
    p.fill("#filter-object", obj)
    assert page.visible_indices() == [i for i in indices if facts[i]["object"] == obj]
    p.fill("#filter-object", "")
    low = float(np.median([facts[i]["eps"] for i in positives]))
    p.fill("#filter-eps", repr(low))
    expected = [i for i in indices if facts[i]["eps"] >= low]
    assert page.visible_indices() == expected and len(expected) < SAMPLE
    p.fill("#filter-eps", "")
    assert page.visible_indices() == indices
    assert page.problems == []


def test_a_tile_shows_its_grasp_image_and_its_label(tiny_dataset, site, page):
    indices = json.loads((site / SITE_FILE).read_text())["sample"]["indices"]
    facts = truth(tiny_dataset, indices)
    with open_dataset(tiny_dataset) as ds:
        images = ds.read("depth_ims_tf_table")
    for label in (True, False):
        i = next(k for k in indices if facts[k]["positive"] is label)
        colour = (0, 160, 0) if label else (200, 0, 0)
        tile = page.page.locator(f'.tile[data-index="{i}"] img')
        tile.evaluate("e => e.scrollIntoView({block: 'center'})")  # clear of the sticky header and filters
        box = tile.bounding_box()  # in the viewport, as the screenshot's clip
        around = {"x": box["x"] - 3, "y": box["y"] - 3, "width": box["width"] + 6, "height": box["height"] + 6}
        pixels = np.asarray(Image.open(io.BytesIO(page.page.screenshot(clip=around))).convert("RGB")).astype(int)
        # The tile's border, in its label's colour, wherever the page put it to the pixel: 2 px around 96 × 96.
        rows, cols = np.nonzero((pixels == colour).all(axis=-1))
        assert (rows.max() - rows.min() + 1, cols.max() - cols.min() + 1) == (100, 100)
        inner = pixels[rows.min() + 2 : rows.min() + 98, cols.min() + 2 : cols.min() + 98]
        # The stored image, normalised here: its nearest point black, its farthest white, each pixel 3 × 3.
        depth = images[i, :, :, 0].astype(np.float64)
        expected = np.kron(np.round((depth - depth.min()) / (depth.max() - depth.min()) * 255), np.ones((3, 3)))
        assert np.abs(inner[..., 0] - expected).max() <= 1
        assert (inner[..., 0] == inner[..., 1]).all() and (inner[..., 1] == inner[..., 2]).all()  # grey
        page.page.click(f'.tile[data-index="{i}"]')
        assert page.page.inner_text('#detail [data-field="label"]') == ("positive" if label else "negative")
        assert page.page.inner_text('#detail [data-field="object"]') == facts[i]["object"]


def test_the_objects_are_shown_in_every_stable_pose_the_dataset_renders(tiny_dataset, site, page):
    with open_dataset(tiny_dataset) as ds:
        poses = {}
        for row in ds.record.shards:
            poses.setdefault(row.object_id, set()).add(row.pose_index)
    shown = page.page.eval_on_selector_all(
        ".object",
        "os => os.map(o => [o.dataset.object, Array.from(o.querySelectorAll('.pose'), p => Number(p.dataset.pose))])",
    )
    assert {obj: set(ks) for obj, ks in shown} == poses  # 3 objects, one per family: all of them
    # Each thumbnail is the object resting on the table: something drawn on a white background.
    for obj, ks in shown:
        for k in ks:
            image = np.asarray(Image.open(site / "objects" / f"{obj}-{k}.png").convert("L"))
            assert (image < 250).mean() > 0.02 and (image == 255).mean() > 0.2


def test_the_statistics_are_the_datasets(tiny_dataset, page):
    with open_dataset(tiny_dataset) as ds:
        rows = ds.record.shards
    families = {}
    for row in rows:
        f = families.setdefault(row.family, [0, set()])
        f[0] += row.count
        f[1].add(row.object_id)
    table = page.page.eval_on_selector_all(
        "#families tbody tr", "rs => rs.map(r => Array.from(r.cells).map(c => c.textContent))"
    )
    assert {r[0]: (int(r[3].replace(",", "")), int(r[1])) for r in table} == {
        k: (n, len(objs)) for k, (n, objs) in families.items()
    }
    assert page.page.inner_text("#num-datapoints") == f"{sum(r.count for r in rows):,}"


def test_a_page_of_a_run_draws_its_curves_from_its_metrics(tiny_dataset, browser, tmp_path):
    from factory.training.loop import train
    from factory.training.spec import default_train_spec

    run = tmp_path / "run"
    spec = default_train_spec(batch_size=16, num_workers=0, epochs=1, eval_every_epochs=0.25, model={"variant": "head"})
    train(tiny_dataset, run, spec, progress=False)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    assert len(rows) >= 3
    out = tmp_path / "site"
    build_site(tiny_dataset, out, run=run, sample=10, objects_per_family=1, progress=False)
    p = Page(browser, (out / "index.html").as_uri())
    assert p.problems == []
    points = p.page.eval_on_selector(
        '#chart-accuracy polyline[data-series="validation accuracy"]', "l => l.getAttribute('points')"
    )
    xy = np.array([[float(v) for v in pair.split(",")] for pair in points.split()])
    assert len(xy) == len(rows)
    # The chart's frame (its <rect>): accuracy 0 at the bottom, 1 at the top; each vertex's height is the row's.
    frame = p.page.eval_on_selector("#chart-accuracy svg rect", "r => [r.y.baseVal.value, r.height.baseVal.value]")
    top, height = frame
    recovered = 1.0 - (xy[:, 1] - top) / height
    assert np.abs(recovered - [r["val_accuracy"] for r in rows]).max() < 0.01
    assert (np.diff(xy[:, 0]) > 0).all()  # steps ascending
    p.page.close()


def test_a_run_on_another_dataset_version_is_refused(tiny_dataset, tmp_path):
    run = write_fixed_run(tmp_path)  # a run whose record names dataset version "fixed"
    with pytest.raises(RunMismatch, match="trained on dataset version fixed, but .* is version"):
        build_site(tiny_dataset, tmp_path / "site", run=run, progress=False)
    assert not (tmp_path / "site").exists()


def test_a_folder_that_is_not_a_site_is_never_replaced_and_a_site_is(tiny_dataset, site, tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    with pytest.raises(SiteExists, match="is not a site written by factory browse"):
        build_site(tiny_dataset, mine, sample=5, progress=False)
    assert (mine / "notes.txt").read_text() == "keep me"
    again = tmp_path / "again"
    shutil.copytree(site, again)
    build_site(tiny_dataset, again, sample=SAMPLE, progress=False)
    # The same dataset and sample give the same page and images (the plots are matplotlib's and not compared).
    for name in ("index.html", SITE_FILE, *(f"grasps/{p.name}" for p in (site / "grasps").iterdir())):
        assert (again / name).read_bytes() == (site / name).read_bytes(), name
    assert not list(tmp_path.glob(".again.*"))  # no partial or old folder left beside it


def test_the_cli_writes_the_site_and_serves_it_on_loopback(tiny_dataset, site, tmp_path):
    result = CliRunner().invoke(
        cli, ["browse", str(tiny_dataset), "--out", str(tmp_path / "s"), "--sample", "7", "--no-progress", "--json"]
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["grasps"] == 7 and summary["objects"] == 3 and summary["objects_note"] is None
    server = site_server(site)
    assert server.server_address[0] == "127.0.0.1"
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        port = server.server_address[1]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/index.html") as response:
            assert response.read() == (site / "index.html").read_bytes()
    finally:
        server.shutdown()
        server.server_close()


def test_objects_from_a_job_output_that_is_not_the_datasets_are_refused(tiny_job, tiny_dataset, tmp_path):
    from factory.core.errors import CorruptDataError

    job = tmp_path / "job"
    shutil.copytree(tiny_job, job)
    # Another object's record (its data and its manifest together, so each is consistent) under p00000's name.
    for suffix in (".json", ".npz"):
        shutil.copyfile(tiny_job / "objects" / f"p00001{suffix}", job / "objects" / f"p00000{suffix}")
    with pytest.raises(CorruptDataError, match=r"object p00000 has content hash .* but .* records"):
        build_site(tiny_dataset, tmp_path / "site", job=str(job), sample=5, progress=False)
    assert not (tmp_path / "site").exists()
