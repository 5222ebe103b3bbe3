"""The plots of a dataset report: the robust-ε histogram, positives by family, datapoints per object."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from factory.core.plotting import pyplot, save_figure
from factory.datasets.statistics import DEXNET2_POSITIVE_FRACTION, pct

PLOT_FILES = {
    "robust_epsilon_hist": "robust_epsilon_hist.png",
    "positive_fraction_by_family": "positive_fraction_by_family.png",
    "datapoints_per_object": "datapoints_per_object.png",
}


def plot_epsilon(stats: dict[str, Any], path: Path) -> None:
    plt = pyplot()
    h = stats["robust_epsilon"]["histogram"]
    delta = stats["threshold"]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4.5), gridspec_kw={"width_ratios": [1, 5]})
    labels = ["= 0", "< 1e-6", "≥ 1"]
    ax0.bar(labels, [h["zero"], h["below_first_edge"], h["above_last_edge"]], color=["0.5", "0.7", "0.7"])
    ax0.set_ylabel("datapoints")
    ax0.set_title("outside the log bins")
    ax1.stairs(h["counts"], h["edges"], fill=True, color="tab:blue", alpha=0.8)
    ax1.set_xscale("log")
    ax1.set_xlabel("robust Ferrari-Canny ε")
    if h["edges"][0] <= delta <= h["edges"][-1]:
        ax1.axvline(delta, color="tab:red", linestyle="--", label=f"δ = {delta:g}")
        ax1.legend(loc="upper left")
    ax1.set_title(f"{stats['num_datapoints']:,} datapoints, {pct(stats['positive_fraction'])} with ε > δ = {delta:g}")
    fig.tight_layout()
    save_figure(fig, path)


def plot_families(stats: dict[str, Any], path: Path) -> None:
    plt = pyplot()
    names = list(stats["families"])
    fams = [stats["families"][n] for n in names]
    fracs = [f["positive_fraction"] or 0.0 for f in fams]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.0 + 0.8 * len(names)), 4.5))
    bars = ax.bar(names, fracs, color="tab:green")
    for bar, f in zip(bars, fams, strict=True):
        ax.annotate(
            f"n = {f['datapoints']:,}" if f["datapoints"] else "no data",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            ha="center",
            va="bottom",
            fontsize=8,
        )
    ax.axhline(DEXNET2_POSITIVE_FRACTION, color="tab:red", linestyle="--", label="Dex-Net 2.0: 21.2 %")
    if stats["positive_fraction"] is not None:
        ax.axhline(
            stats["positive_fraction"], color="0.3", linestyle=":", label=f"all: {pct(stats['positive_fraction'])}"
        )
    ax.set_ylim(0, max([0.3, *fracs]) * 1.35)
    ax.set_ylabel(f"positive fraction (ε > {stats['threshold']:g})")
    ax.set_title("positive fraction by object family")
    ax.legend(loc="upper left", fontsize=8)
    ax.tick_params(axis="x", labelrotation=30)
    fig.tight_layout()
    save_figure(fig, path)


def plot_per_object(stats: dict[str, Any], path: Path) -> None:
    plt = pyplot()
    objects = stats["objects"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    if len(objects) <= 40:
        names = list(objects)
        pos = [objects[n]["positives"] for n in names]
        neg = [objects[n]["datapoints"] - objects[n]["positives"] for n in names]
        ax.bar(names, neg, color="0.6", label="negative")
        ax.bar(names, pos, bottom=neg, color="tab:green", label="positive")
        ax.set_xlabel("object")
        ax.set_ylabel("datapoints")
        ax.legend(loc="upper right")
        ax.tick_params(axis="x", labelrotation=60, labelsize=7)
    else:
        counts = [o["datapoints"] for o in objects.values()]
        ax.hist(counts, bins=30, color="tab:blue")
        ax.set_xlabel("datapoints per object")
        ax.set_ylabel("objects")
    dpo = stats["datapoints_per_object"]
    ax.set_title(f"datapoints per object: min {dpo['min']}, median {dpo['median']}, max {dpo['max']}")
    fig.tight_layout()
    save_figure(fig, path)
