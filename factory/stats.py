"""Label statistics of a dataset (placeholder until the statistics module lands)."""

from __future__ import annotations

from pathlib import Path


def write_report(root: Path) -> None:
    """Write stats.json, plots and the dataset card into a dataset folder."""
