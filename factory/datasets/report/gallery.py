"""The gallery of a dataset report: positive and negative grasp images drawn with a fixed seed, tiled into one PNG."""

from __future__ import annotations

import math

import numpy as np

from factory.datasets.dataset import Dataset
from factory.datasets.statistics import EPSILON_FIELD, positive_labels

GALLERY_PER_CLASS = 32
GALLERY_SEED = 0
IMAGE_FIELD = "depth_ims_tf_table"


def gallery_indices(
    ds: Dataset,
    threshold: float,
    per_class: int = GALLERY_PER_CLASS,
    seed: int = GALLERY_SEED,
    block_positives: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(positive, negative) datapoint indices for the gallery: up to ``per_class`` of each, drawn uniformly
    without replacement with a fixed seed, sorted. Reads whole blocks of ε only: all of them, unless the
    positives per block of ``ds.chunk`` rows are given, then only the blocks that hold a pick."""
    block_starts = list(range(0, ds.num_datapoints, ds.chunk))
    block_n = [min(ds.chunk, ds.num_datapoints - start) for start in block_starts]
    if block_positives is None:
        block_positives = np.array(
            [int(positive_labels(np.asarray(eps).reshape(-1), threshold).sum()) for _, eps in ds.blocks(EPSILON_FIELD)]
        )
    block_pos_a, block_n_a = np.asarray(block_positives, dtype=np.int64), np.array(block_n, dtype=np.int64)
    rng = np.random.default_rng(seed)
    per_block = {True: block_pos_a, False: block_n_a - block_pos_a}
    ranks = {}
    for cls in (True, False):
        total = int(per_block[cls].sum())
        ranks[cls] = np.sort(rng.choice(total, size=min(per_class, total), replace=False)) if total else np.zeros(0)
    picked: dict[bool, list[int]] = {True: [], False: []}
    bounds = {cls: np.concatenate([[0], np.cumsum(per_block[cls])]) for cls in (True, False)}
    for b, start in enumerate(block_starts):
        wanted = {
            cls: ranks[cls][(ranks[cls] >= bounds[cls][b]) & (ranks[cls] < bounds[cls][b + 1])] - bounds[cls][b]
            for cls in (True, False)
        }
        if not any(len(w) for w in wanted.values()):
            continue
        labels = positive_labels(ds.read(EPSILON_FIELD, start, start + block_n[b]).reshape(-1), threshold)
        for cls, local in wanted.items():
            picked[cls].extend(int(start + i) for i in np.flatnonzero(labels == cls)[local.astype(np.int64)])
    return np.array(picked[True], dtype=np.int64), np.array(picked[False], dtype=np.int64)


def rows_at(ds: Dataset, field: str, indices: np.ndarray) -> np.ndarray:
    """Rows ``indices`` (sorted) of ``field``, reading each block that holds one of them once."""
    out = []
    for b in np.unique(indices // ds.chunk):
        start = int(b) * ds.chunk
        block = ds.read(field, start, min(start + ds.chunk, ds.num_datapoints))
        out.append(block[indices[(indices >= start) & (indices < start + ds.chunk)] - start])
    if not out:
        return np.zeros((0, *ds.fields[field]["shape"]), dtype=ds.fields[field]["dtype"])
    return np.concatenate(out)


def grasp_tile(depth: np.ndarray, scale: int) -> np.ndarray:
    """A grasp image (H, W) or (H, W, 1), metres, as (H × scale, W × scale) uint8 grayscale, normalised per image
    (its minimum black, its maximum white; non-finite pixels black)."""
    im = np.asarray(depth, dtype=np.float64).reshape(depth.shape[0], depth.shape[1])
    finite = np.isfinite(im)
    if finite.any():
        lo, hi = float(im[finite].min()), float(im[finite].max())
        im = np.where(finite, (im - lo) / (hi - lo) if hi > lo else 0.0, 0.0)
    else:
        im = np.zeros_like(im)
    return np.kron(np.round(im * 255.0).astype(np.uint8), np.ones((scale, scale), dtype=np.uint8))


def gallery_image(
    ds: Dataset,
    threshold: float,
    per_class: int = GALLERY_PER_CLASS,
    seed: int = GALLERY_SEED,
    block_positives: np.ndarray | None = None,
):
    """A PIL image: a grid of positive then negative grasp images (``depth_ims_tf_table``), each labelled with
    its datapoint index and robust ε, upscaled to about 96 px (see :func:`gallery_indices`)."""
    from PIL import Image, ImageDraw, ImageFont

    pos, neg = gallery_indices(ds, threshold, per_class, seed, block_positives)
    px = int(ds.fields[IMAGE_FIELD]["shape"][0])
    scale = max(1, 96 // px)
    tile, pad, caption, header, cols = px * scale, 6, 26, 24, 8
    width = pad + cols * (tile + pad)
    sections = []
    for title, idx, colour in (
        (f"positive (robust eps > {threshold:g})", pos, (0, 110, 0)),
        (f"negative (robust eps <= {threshold:g})", neg, (170, 0, 0)),
    ):
        rows = max(1, math.ceil(len(idx) / cols))
        sections.append((title, idx, colour, rows))
    height = pad + sum(header + rows * (tile + caption + pad) for *_, rows in sections)
    canvas = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default()
    y = pad
    for title, idx, colour, rows in sections:
        draw.text((pad, y + 4), f"{title}: {len(idx)} shown" if len(idx) else f"{title}: none", fill=colour, font=font)
        y += header
        images = rows_at(ds, IMAGE_FIELD, idx)
        eps = rows_at(ds, EPSILON_FIELD, idx).reshape(-1)
        for k, i in enumerate(idx):
            x0, y0 = pad + (k % cols) * (tile + pad), y + (k // cols) * (tile + caption + pad)
            canvas.paste(Image.fromarray(grasp_tile(images[k], scale), mode="L"), (x0, y0))
            draw.rectangle((x0 - 1, y0 - 1, x0 + tile, y0 + tile), outline=colour)
            draw.text((x0, y0 + tile + 1), f"#{int(i)}", fill=(60, 60, 60), font=font)
            draw.text((x0, y0 + tile + 13), f"eps {float(eps[k]):.5f}", fill=colour, font=font)
        y += rows * (tile + caption + pad)
    return canvas
