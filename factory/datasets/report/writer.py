"""Writing a dataset's report: stats.json, plots/*.png, gallery.png and the card, into the dataset (a folder or a
URL); merge and import call it on the finished dataset just before its commit (the rename of a local folder, the
dataset.json of a remote one)."""

from __future__ import annotations

import io
import tempfile
from pathlib import Path
from typing import Any

from factory.core.formats import StatsRecord, dump, encode_file
from factory.core.layout import CARD_FILE, GALLERY_FILE, PLOTS_DIR, STATS_FILE
from factory.datasets.dataset import Dataset, DatasetLocation, open_dataset
from factory.datasets.peer import PeerReport, compare_with_peer
from factory.datasets.report.card import dataset_card, dataset_manifests
from factory.datasets.report.gallery import IMAGE_FIELD, gallery_image
from factory.datasets.report.plots import PLOT_FILES, plot_epsilon, plot_families, plot_per_object
from factory.datasets.statistics import DEFAULT_BAND, check_band, compute_with_blocks


def write_report(
    root: DatasetLocation | Dataset, band: tuple[float, float] = DEFAULT_BAND, peer: PeerReport | None = None
) -> dict[str, Any]:
    """Write stats.json, plots/*.png, gallery.png and README.md into the dataset ``root`` (a folder, a URL, or an
    open :class:`Dataset`, e.g. the builder's view of one whose dataset.json is not written yet). With ``peer``,
    stats.json and the card also hold the positive fraction beside the peer's (:func:`compare_with_peer`).

    ``root`` must hold ``dataset.json`` (which is only read) unless it is an open Dataset. Returns the statistics
    as written to stats.json: :func:`compute_stats` at the config's δ plus ``band`` (low, high and the warning, if
    any).
    """
    ds = root if isinstance(root, Dataset) else open_dataset(root)
    with ds, tempfile.TemporaryDirectory(prefix="report-") as scratch:
        stats, block_positives = compute_with_blocks(ds, None)
        warning = check_band(stats, *band)
        stats["band"] = {"low": band[0], "high": band[1], "warning": warning}
        if peer is not None:
            stats["peer"] = compare_with_peer(ds, stats, peer)
        # The plots are drawn into a local scratch folder, then copied into the dataset wherever it is.
        plots = Path(scratch)
        plot_epsilon(stats, plots / PLOT_FILES["robust_epsilon_hist"])
        plot_families(stats, plots / PLOT_FILES["positive_fraction_by_family"])
        plot_per_object(stats, plots / PLOT_FILES["datapoints_per_object"])
        ds.store.put_tree(plots, PLOTS_DIR)
        if IMAGE_FIELD in ds.fields:  # an import may hold labels without images
            gallery = gallery_image(ds, stats["threshold"], block_positives=block_positives)
            buffer = io.BytesIO()
            gallery.save(buffer, format="PNG")
            ds.store.write_bytes_atomic(GALLERY_FILE, buffer.getvalue())
        card = dataset_card(ds, stats, warning, dataset_manifests(ds))
        ds.store.write_bytes_atomic(CARD_FILE, card.encode("utf-8"))
        record = StatsRecord.model_validate({"format_version": 1, **stats})
        ds.store.write_bytes_atomic(STATS_FILE, encode_file(record))
    return dump(record)
