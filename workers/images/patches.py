"""Grasp images: the image translated and rotated so the grasp sits at its centre with the jaw axis along the
middle row, cropped and downsized (Dex-Net generate_gqcnn_dataset.py and perception's image transforms).

Dex-Net does this in three library calls per grasp: one cv2 affine warp (translate the grasp centre to the
image centre, rotate by the grasp angle, nearest-neighbour), a crop of 96 × 96 about the centre, and a
resize to 32 × 32 (PIL bilinear for depth, nearest for the mask). Here the warp and the crop are one
nearest-neighbour gather over the crop's pixels for a whole batch, and the resize is two small matrix
products with PIL's exact bilinear (triangle) weights, which for a downscale average a window of
2 × scale pixels rather than sampling four.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

# Grasps per gather batch: keeps the (batch, crop, crop) index arrays in cache.
_BATCH = 32
# Fractional bits of the fixed-point source coordinates (cv2's warpAffine uses 10).
_FRAC_BITS = 10


@lru_cache(maxsize=16)
def bilinear_weights(in_size: int, out_size: int) -> np.ndarray:
    """(out_size, in_size) float32 resampling matrix of PIL's BILINEAR resize along one axis.

    Output sample i is centred at (i + 0.5)·s in input pixels (s = in/out); it weighs input pixel x by the
    triangle 1 − |x + 0.5 − centre| / s' with s' = max(s, 1), over the pixels inside the image, normalised.
    """
    scale = in_size / out_size
    support = max(scale, 1.0)
    weights = np.zeros((out_size, in_size))
    for i in range(out_size):
        centre = (i + 0.5) * scale
        lo = max(int(centre - support + 0.5), 0)
        hi = min(int(centre + support + 0.5), in_size)
        x = np.arange(lo, hi)
        w = np.maximum(0.0, 1.0 - np.abs((x + 0.5 - centre) / support))
        weights[i, lo:hi] = w / w.sum()
    return weights.astype(np.float32)


def nearest_indices(in_size: int, out_size: int) -> np.ndarray:
    """(out_size,) input pixel that PIL's NEAREST resize takes for each output pixel: floor((i + 0.5)·s)."""
    return np.floor((np.arange(out_size) + 0.5) * (in_size / out_size)).astype(np.int64)


def crop_margin(crop_px: int) -> int:
    """Pixels from a grasp centre beyond which no crop pixel's source lies, at any angle: half the crop's
    diagonal, rounded up, plus the rounding of the source coordinates."""
    return int(np.ceil(crop_px / np.sqrt(2))) + 2


def crop_window(center_rc: np.ndarray, crop_px: int, height: int, width: int) -> tuple[slice, slice]:
    """The (rows, cols) pixel block of an ``height`` × ``width`` image that the crops about ``center_rc``
    ((n ≥ 1, 2) int, row and column) read: every centre ± :func:`crop_margin`, within the image."""
    margin = crop_margin(crop_px)
    lo = np.maximum(np.asarray(center_rc).min(axis=0) - margin, 0)
    hi = np.minimum(np.asarray(center_rc).max(axis=0) + margin + 1, (height, width))
    return slice(int(lo[0]), int(hi[0])), slice(int(lo[1]), int(hi[1]))


def _warp_indices(
    width: int, margin: int, center_rc: np.ndarray, angle: np.ndarray, crop: int, origin: tuple[int, int] = (0, 0)
) -> np.ndarray:
    """(b, crop, crop) int32 flat index, into a buffer of width ``width`` whose pixel (0, 0) is pixel ``origin``
    of the image padded by ``margin`` on every side, of the source pixel of every crop pixel.

    The crop pixel (r, c) sits at d = (c − crop/2, r − crop/2) from the centre of the rotated image; the
    rotation by +θ (counter-clockwise as displayed, cv2's convention) is undone to find its source
    (u, v) = centre + (cos θ dx − sin θ dy, sin θ dx + cos θ dy), rounded half up as cv2's nearest does.
    The margin keeps every source coordinate positive, so truncation is the floor and no bounds test is
    needed. Coordinates are found in the whole padded image and only then moved by the integer ``origin``,
    so a buffer holding part of it gathers exactly the pixels the whole one would.
    """
    offsets = np.arange(crop, dtype=np.float64) - crop // 2
    cos = np.cos(angle)[:, None, None]
    sin = np.sin(angle)[:, None, None]
    base = center_rc.astype(np.float64) + (margin + 0.5)
    dx = offsets[None, None, :]
    dy = offsets[None, :, None]
    # Fixed point with _FRAC_BITS fractional bits, as cv2's warpAffine: the per-row and per-column terms are
    # rounded once, then every pixel is one integer add and one shift.
    one = float(1 << _FRAC_BITS)
    u = np.round((base[:, 1, None, None] + cos * dx) * one).astype(np.int32) - np.round(sin * dy * one).astype(np.int32)
    v = np.round((base[:, 0, None, None] + sin * dx) * one).astype(np.int32) + np.round(cos * dy * one).astype(np.int32)
    u >>= _FRAC_BITS
    v >>= _FRAC_BITS
    u -= np.int32(origin[1])
    v -= np.int32(origin[0])
    v *= np.int32(width)
    v += u
    return v


def grasp_images(
    depth: np.ndarray,
    mask: np.ndarray,
    center_rc: np.ndarray,
    angle: np.ndarray,
    crop_px: int = 96,
    final_px: int = 32,
    origin: tuple[int, int] = (0, 0),
) -> tuple[np.ndarray, np.ndarray]:
    """Cut the grasp images of n grasps out of one rendered view.

    Parameters
    ----------
    depth : (H, W) float32, metres: the image, or a block of it (then ``origin`` is its top-left pixel).
    mask : (H, W) bool, object pixels, the same block.
    center_rc : (n, 2) int, grasp centres as (row, column) of the image.
    angle : (n,) float, grasp angles, radians (jaw axis from +column towards +row).
    crop_px, final_px : crop size about the centre and final size.
    origin : (row, column) of the image at which the block ``depth`` starts. Pixels outside the block read as
        0, as outside the image: a block must hold the image's part of every crop (:func:`crop_window`).

    Returns
    -------
    depth_ims : (n, final, final, 1) float32, metres (0 outside the image).
    masks : (n, final, final, 1) uint8, 255 on the object, else 0.
    """
    h, w = depth.shape
    center_rc = np.asarray(center_rc)
    angle = np.asarray(angle, dtype=np.float64)
    local = center_rc - np.asarray(origin)
    if len(center_rc) and (local.min(axis=0).min() < 0 or (local[:, 0] >= h).any() or (local[:, 1] >= w).any()):
        raise ValueError("grasp centres must lie inside the image")
    n = len(center_rc)
    out_depth = np.empty((n, final_px, final_px, 1), dtype=np.float32)
    out_mask = np.empty((n, final_px, final_px, 1), dtype=np.uint8)
    if n == 0:
        return out_depth, out_mask
    # The gather reads a zero-padded copy of the block the crops reach (zeros stand for cv2's constant
    # border), not of the whole image: a few hundred pixels square instead of (H + 2·margin)².
    margin = crop_margin(crop_px)
    rows, cols = crop_window(local, crop_px, h, w)
    lo = local.min(axis=0)  # the buffer's pixel (0, 0) is the block's (lo − margin), padded (lo)
    shape = (int(local[:, 0].max() - lo[0]) + 2 * margin + 1, int(local[:, 1].max() - lo[1]) + 2 * margin + 1)
    at = (
        slice(rows.start - lo[0] + margin, rows.stop - lo[0] + margin),
        slice(cols.start - lo[1] + margin, cols.stop - lo[1] + margin),
    )
    padded_depth = np.zeros(shape, dtype=np.float32)
    padded_depth[at] = depth[rows, cols]
    padded_mask = np.zeros(shape, dtype=np.uint8)
    padded_mask[at] = mask[rows, cols]
    padded_mask *= np.uint8(255)
    flat_depth, flat_mask = padded_depth.ravel(), padded_mask.ravel()
    weights = bilinear_weights(crop_px, final_px)
    pick = nearest_indices(crop_px, final_px)
    start_rc = (int(lo[0] + origin[0]), int(lo[1] + origin[1]))
    for start in range(0, n, _BATCH):
        sl = slice(start, min(start + _BATCH, n))
        idx = _warp_indices(shape[1], margin, center_rc[sl], angle[sl], crop_px, start_rc)
        crops = flat_depth.take(idx)  # (b, crop, crop)
        out_depth[sl, :, :, 0] = weights @ crops @ weights.T
        out_mask[sl, :, :, 0] = flat_mask.take(idx[:, pick][:, :, pick])
    return out_depth, out_mask
