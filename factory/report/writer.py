"""Writing a dataset's report: stats.json, plots/*.png, gallery.png and the card, into the dataset folder; merge and
import call it on the finished folder just before renaming it into place."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from factory.dataset import open_dataset
from factory.formats import StatsRecord, dump, write_file
from factory.layout import CARD_FILE, GALLERY_FILE, PLOTS_DIR, STATS_FILE
from factory.report.card import dataset_card, dataset_manifests
from factory.report.gallery import gallery_image
from factory.report.plots import PLOT_FILES, plot_epsilon, plot_families, plot_per_object
from factory.statistics import DEFAULT_BAND, check_band, compute_with_blocks
from factory.storage import write_file_atomic


def write_report(root: Path, band: tuple[float, float] = DEFAULT_BAND) -> dict[str, Any]:
    """Write stats.json, plots/*.png, gallery.png and README.md into the dataset folder ``root``.

    ``root`` must hold ``dataset.json`` (which is only read). Returns the statistics as written to stats.json:
    :func:`compute_stats` at the config's δ plus ``band`` (low, high and the warning, if any).
    """
    root = Path(root)
    with open_dataset(root) as ds:
        stats, block_positives = compute_with_blocks(ds, None)
        warning = check_band(stats, *band)
        stats["band"] = {"low": band[0], "high": band[1], "warning": warning}
        plots = root / PLOTS_DIR
        plots.mkdir(exist_ok=True)
        plot_epsilon(stats, plots / PLOT_FILES["robust_epsilon_hist"])
        plot_families(stats, plots / PLOT_FILES["positive_fraction_by_family"])
        plot_per_object(stats, plots / PLOT_FILES["datapoints_per_object"])
        gallery = gallery_image(ds, stats["threshold"], block_positives=block_positives)
        buffer = io.BytesIO()
        gallery.save(buffer, format="PNG")
        write_file_atomic(root / GALLERY_FILE, buffer.getvalue())
        card = dataset_card(ds, stats, warning, dataset_manifests(ds))
    write_file_atomic(root / CARD_FILE, card.encode("utf-8"))
    record = StatsRecord.model_validate({"format_version": 1, **stats})
    write_file(root / STATS_FILE, record)
    return dump(record)
