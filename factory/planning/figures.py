"""Pictures of planned grasps: one image with its candidates and the choice (`factory plan`), and the benchmark's
gallery of trials. Grasps are drawn as their jaw line, the opening long in pixels at the grasp depth."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from factory.core.plotting import pyplot, save_figure
from workers.planning.image_sampler import ImageGraspCandidates


@dataclass(frozen=True)
class DrawnGrasp:
    """One grasp to draw: centre (row, column) pixels, angle radians, depth metres, colour, label for the legend."""

    center_rc: np.ndarray
    angle: float
    depth: float
    color: str
    label: str


def _jaw_line(center_rc: np.ndarray, angle: float, depth: float, fx: float, width_m: float) -> np.ndarray:
    """(2, 2) the two jaw endpoints as (x = column, y = row) for plotting."""
    half = 0.5 * fx * width_m / depth
    d = np.array([np.cos(angle), np.sin(angle)]) * half
    c = np.asarray(center_rc, dtype=np.float64)[::-1]
    return np.stack([c - d, c + d])


def _draw(
    ax,
    depth: np.ndarray,
    candidates: ImageGraspCandidates | None,
    quality: np.ndarray | None,
    chosen: Sequence[DrawnGrasp],
    fx: float,
    width_m: float,
) -> None:
    """Draw on ``ax``: the (H, W) depth in grey (near is light), the candidates as thin jaw lines coloured by their
    (n,) quality, then the chosen grasps in their colours; fx pixels, width_m the opening in metres."""
    found = depth[depth > 0]
    low, high = np.percentile(found, [1, 99]) if len(found) else (0.0, 1.0)
    ax.imshow(depth, cmap="gray_r", vmin=low, vmax=high)
    if candidates is not None and quality is not None and len(candidates):
        cmap = pyplot().get_cmap("viridis")
        for i in np.argsort(quality, kind="stable"):
            line = _jaw_line(candidates.center_rc[i], candidates.angle[i], candidates.depth[i], fx, width_m)
            # A CEM plan scores its own draws, not the candidates: those are drawn unscored (NaN), in grey.
            color = cmap(float(quality[i])) if np.isfinite(quality[i]) else "lightgray"
            ax.plot(line[:, 0], line[:, 1], color=color, linewidth=0.6, alpha=0.6)
    for g in chosen:
        line = _jaw_line(g.center_rc, g.angle, g.depth, fx, width_m)
        ax.plot(line[:, 0], line[:, 1], color=g.color, linewidth=2.5, label=g.label)
        ax.plot(*line.T, "o", color=g.color, markersize=4)
    # Keep the picture's frame: a grasp reaching past the image is cut at its edge, not allowed to widen the axes.
    ax.set_xlim(-0.5, depth.shape[1] - 0.5)
    ax.set_ylim(depth.shape[0] - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])


def plan_figure(
    path: Path,
    depth: np.ndarray,
    candidates: ImageGraspCandidates,
    quality: np.ndarray,
    chosen: DrawnGrasp | None,
    fx: float,
    width_m: float,
    title: str,
) -> None:
    """PNG of a depth image (H, W) metres with every candidate coloured by quality (viridis, 0 to 1) and the chosen
    grasp (if any) in its colour; ``candidates`` an :class:`ImageGraspCandidates` with ``quality`` (n,), NaN where
    unscored."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 7))
    _draw(ax, depth, candidates, quality, [chosen] if chosen else [], fx, width_m)
    ax.set_title(title, fontsize=9)
    if chosen:
        ax.legend(loc="lower right", fontsize=8)
    save_figure(fig, path)


@dataclass(frozen=True)
class GalleryTile:
    """One trial of the gallery: a crop of its depth image, the policies' grasps (in crop pixels), fx, title."""

    depth: np.ndarray
    grasps: tuple[DrawnGrasp, ...]
    fx: float
    title: str


def gallery_figure(path: Path, tiles: Sequence[GalleryTile], width_m: float, columns: int = 4) -> None:
    """PNG grid of benchmark trials, each with the policies' grasps drawn in their colours (legend on the first)."""
    plt = pyplot()
    rows = max(1, -(-len(tiles) // columns))
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 3.6 * rows), squeeze=False, layout="constrained")
    for ax in axes.ravel():
        ax.axis("off")
    for k, (ax, tile) in enumerate(zip(axes.ravel(), tiles, strict=False)):
        ax.axis("on")
        _draw(ax, tile.depth, None, None, tile.grasps, tile.fx, width_m)
        ax.set_title(tile.title, fontsize=7)
        if k == 0:
            ax.legend(loc="lower left", fontsize=6)
    save_figure(fig, path)
