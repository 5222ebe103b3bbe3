"""Dex-Net's own antipodal sampler (DN-rel ``AntipodalGraspSampler``), on its distance grid, over arrays.

Read line by line in bench/peer/README.md §1.3. Per call: up to 100 band nodes of the grid, shuffled; two
jittered points per node (±dx/4 per axis); the plane-fit normal there (its sign unknown); one direction in the
friction cone about it, reversed with probability ½; the grid search for the pair (a line from half a cell
behind the point along the direction over half the opening, and one coming back from the far side over the
whole opening); the grasp stored at the midpoint of those two contacts (a reversed draw's far line finds the first
point again, and the jaw closing on that centre finds no contact at the end of its line, so none of those is
kept); the jaws closed again on the grid (with the release's three-sample approach check); the second contact's
slip test and both contacts' friction cones at µ.
Up to ``max_calls`` calls, each new grasp at least ``dist_thresh`` from every kept one; then shuffled and cut
to ``target``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workers.grasps.quality import force_closure
from workers.grasps.sampling import Grasps, cone_directions, grasp_distance
from workers.grasps.sdf import SAMPLES_PER_CELL, DistanceGrid, close_jaws_sdf, march_lines, surface_normals


@dataclass(frozen=True)
class DexnetSampling:
    """The sampler's settings (DN-rel cfg/api_defaults.yaml), and which of its behaviours to keep.

    ``flip``: reverse half the drawn directions (Dex-Net's "random axis flips"); ``approach_check``: the
    release's three-point check behind each jaw; both on for Dex-Net's behaviour, off to measure their share.
    """

    friction: float = 0.75
    max_points: int = 100
    per_point: int = 2
    max_calls: int = 10
    dist_thresh_m: float = 0.0025
    dist_alpha: float = 0.05
    min_width_m: float = 0.0
    approach_dist_m: float = 0.2
    flip: bool = True
    approach_check: bool = True


def approach_axes(axes: np.ndarray) -> np.ndarray:
    """(m, 3) Dex-Net's unrotated approach axis x = (a_y, −a_x, 0)/‖·‖ of each jaw axis a, [1, 0, 0] if a ∥ z."""
    x = np.stack([axes[:, 1], -axes[:, 0], np.zeros(len(axes))], axis=1)
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    return np.where(norm > 0, x / np.where(norm > 0, norm, 1.0), np.array([[1.0, 0.0, 0.0]]))


def _one_call(grid: DistanceGrid, width: float, s: DexnetSampling, rng: np.random.Generator) -> Grasps:
    """One ``sample_grasps`` call: the grasps it accepts, in its (shuffled) order."""
    nodes = grid.band_nodes().astype(np.float64) * grid.dx + grid.origin
    nodes = nodes[rng.permutation(len(nodes))[: s.max_points]]
    x1 = np.repeat(nodes, s.per_point, axis=0)
    x1 = x1 + (grid.dx / 2.0) * (rng.random(x1.shape) - 0.5)
    ok, n1 = surface_normals(grid, grid.to_grid(x1))
    v = cone_directions(n1, s.friction, rng)
    if s.flip:
        v = np.where((rng.random(len(v)) > 0.5)[:, None], -v, v)
    w_cells = width / grid.dx
    count = np.full(len(x1), int(2 * w_cells))
    # The grid search: from half a cell behind x1 along v over half the opening; from x1 + (w − 1 cell)·v back
    # along −v over the whole opening (to one cell behind x1).
    f1, c1, _ = march_lines(grid, x1 - 0.5 * grid.dx * v, v, np.full(len(x1), width / 2.0), count)
    f2, c2, _ = march_lines(grid, x1 + (w_cells - 1.0) * grid.dx * v, -v, np.full(len(x1), width), count)
    sep = np.linalg.norm(c2 - c1, axis=1)
    ok &= f1 & f2 & (sep > s.min_width_m)
    centers = 0.5 * (c1[ok] + c2[ok])
    axes = (c2[ok] - c1[ok]) / sep[ok, None]
    contacts = close_jaws_sdf(grid, centers, axes, width)
    good = contacts.valid.copy()
    if s.approach_check:
        # The release's check: int(2·0.2/2) = 0 → 3 samples over approach_dist/2 behind each jaw's start.
        back = -approach_axes(axes)
        samples = np.full(len(centers), max(int(SAMPLES_PER_CELL * s.approach_dist_m / 2.0), 3))
        length = np.full(len(centers), s.approach_dist_m / 2.0)
        for sign in (-1.0, 1.0):
            hit, _, _ = march_lines(grid, centers + sign * (width / 2.0) * axes, back, length, samples)
            good &= ~hit
    # The second contact's friction cone carries the slip test: its jaw direction within arctan µ of the normal.
    jaw2 = contacts.jaw_dirs[:, 1]
    n2 = contacts.normals[:, 1]
    along = -np.einsum("mi,mi->m", jaw2, n2)
    tangential = np.linalg.norm(jaw2 + along[:, None] * n2, axis=1)
    good &= s.friction * np.maximum(along, 0.0) >= tangential
    good &= force_closure(contacts.points, contacts.normals, s.friction)
    order = rng.permutation(int(good.sum()))  # sample_grasps shuffles what it returns
    idx = np.flatnonzero(good)[order]
    return Grasps(
        centers=centers[idx],
        axes=axes[idx],
        contacts=contacts.points[idx],
        normals=contacts.normals[idx],
        sampling_friction=np.full(len(idx), s.friction),
    )


def sample_dexnet_grasps(
    grid: DistanceGrid, target: int, width: float, s: DexnetSampling, rng: np.random.Generator
) -> Grasps:
    """Up to ``target`` grasps as Dex-Net's ``generate_grasps`` keeps them (object frame, metres); ``width`` is the
    gripper's opening. ``centers`` are the grid search's midpoints (Dex-Net's stored grasp), ``contacts`` the
    contacts of the jaws closed on them."""
    kept: list[Grasps] = []
    kept_c = np.zeros((0, 3))
    kept_a = np.zeros((0, 3))
    for _ in range(s.max_calls):
        if len(kept_c) >= target:
            break
        new = _one_call(grid, width, s, rng)
        take = []
        for i in range(len(new)):
            c, a = new.centers[i], new.axes[i]
            if len(kept_c) and np.min(grasp_distance(kept_c, kept_a, c, a, s.dist_alpha)) < s.dist_thresh_m:
                continue
            take.append(i)
            kept_c = np.vstack([kept_c, c])
            kept_a = np.vstack([kept_a, a])
        kept.append(_rows(new, np.array(take, dtype=np.int64)))
    every = _concat(kept)
    order = rng.permutation(len(every))[:target]
    return _rows(every, order)


def _rows(g: Grasps, idx: np.ndarray) -> Grasps:
    return Grasps(g.centers[idx], g.axes[idx], g.contacts[idx], g.normals[idx], g.sampling_friction[idx])


def _concat(parts: list[Grasps]) -> Grasps:
    if not parts:
        return Grasps(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 2, 3)), np.zeros((0, 2, 3)), np.zeros(0))
    return Grasps(*(np.concatenate([getattr(p, f) for p in parts]) for f in Grasps.__dataclass_fields__))
