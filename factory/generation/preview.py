"""`factory preview`: one object's stable poses rendered, with every grasp drawn and its grasp images beside.

Each row is one stable pose: the rendered depth image around the object with each grasp's centre and jaw
axis (green: positive; orange: collision-free but robust ε ≤ δ; red: in collision), then the grid of its
32 × 32 grasp images framed in the same colours. This is how a person sees at a glance that the data is
right (users of the original generator reported grasp images "that look like noise").
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from factory.core.seeding import rng_for
from factory.core.spec import JobSpec
from workers.grasps.analysis import ObjectGrasps
from workers.images.datapoints import PoseDatapoints, pose_datapoints
from workers.images.rendering import make_renderer

POSITIVE = (40, 200, 80)
WEAK = (240, 160, 30)
COLLIDING = (220, 50, 50)
BACKGROUND = (255, 255, 255)
VIEW_PX = 240  # side of the depth-image crop, before scaling
VIEW_SCALE = 2
PATCH_SCALE = 3
GRID_COLUMNS = 8


def _colour(collision_free: bool, quality: float, threshold: float) -> tuple[int, int, int]:
    if not collision_free:
        return COLLIDING
    return POSITIVE if quality > threshold else WEAK


def _grey(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """uint8 image of depth, near bright, with zero (no hit) black."""
    scaled = np.clip((hi - depth) / max(hi - lo, 1e-6), 0.0, 1.0)
    out = (40 + 215 * scaled).astype(np.uint8)
    out[depth <= 0] = 0
    return out


def _view(depth: np.ndarray, mask: np.ndarray, d: PoseDatapoints, colours: list) -> Image.Image:
    """The depth image around the object, scaled, with grasps drawn."""
    h, w = depth.shape
    rows, cols = np.nonzero(mask)
    cy, cx = (int(rows.mean()), int(cols.mean())) if len(rows) else (h // 2, w // 2)
    top = int(np.clip(cy - VIEW_PX // 2, 0, h - VIEW_PX))
    left = int(np.clip(cx - VIEW_PX // 2, 0, w - VIEW_PX))
    crop = depth[top : top + VIEW_PX, left : left + VIEW_PX]
    seen = crop[crop > 0]
    lo, hi = (float(seen.min()), float(seen.max())) if seen.size else (0.0, 1.0)
    image = (
        Image.fromarray(_grey(crop, lo, hi))
        .convert("RGB")
        .resize((VIEW_PX * VIEW_SCALE,) * 2, Image.Resampling.NEAREST)
    )
    draw = ImageDraw.Draw(image)
    hp = d.arrays["hand_poses"]
    for i in range(len(d)):
        v, u, _, angle, _, _, width = hp[i]
        x, y = (u - left + 0.5) * VIEW_SCALE, (v - top + 0.5) * VIEW_SCALE
        dx, dy = np.cos(angle) * width / 2 * VIEW_SCALE, np.sin(angle) * width / 2 * VIEW_SCALE
        draw.line([(x - dx, y - dy), (x + dx, y + dy)], fill=colours[i], width=2)
        draw.ellipse([x - 3, y - 3, x + 3, y + 3], outline=colours[i], width=2)
    return image


def _grid(d: PoseDatapoints, colours: list, rows_max: int) -> Image.Image:
    """The grasp images, each framed in its label colour."""
    ims = d.arrays["depth_ims_tf_table"][..., 0]
    n = min(len(ims), GRID_COLUMNS * rows_max)
    side = ims.shape[1] * PATCH_SCALE + 4
    rows = max(1, -(-n // GRID_COLUMNS))
    grid = Image.new("RGB", (GRID_COLUMNS * side, rows * side), BACKGROUND)
    for i in range(n):
        patch = ims[i]
        seen = patch[patch > 0]
        lo, hi = (float(seen.min()), float(seen.max())) if seen.size else (0.0, 1.0)
        tile = Image.fromarray(_grey(patch, lo, hi)).convert("RGB")
        tile = tile.resize((ims.shape[1] * PATCH_SCALE,) * 2, Image.Resampling.NEAREST)
        framed = Image.new("RGB", (side, side), colours[i])
        framed.paste(tile, (2, 2))
        grid.paste(framed, ((i % GRID_COLUMNS) * side, (i // GRID_COLUMNS) * side))
    return grid


def preview_image(
    analysis: ObjectGrasps, mesh, spec: JobSpec, object_id: str, family: str, max_poses: int = 4
) -> Image.Image:
    """Render up to ``max_poses`` stable poses of a prepared object into one picture."""
    camera = spec.camera
    one_view = spec.model_copy(update={"camera": camera.model_copy(update={"images_per_stable_pose": 1})})
    renderer = make_renderer(spec.render.backend, camera.width_px, camera.height_px, camera.z_near_m, camera.z_far_m)
    threshold = spec.quality.label_threshold
    rows = []
    try:
        for k in range(min(len(analysis.poses), max_poses)):
            renderer.set_object(mesh, analysis.poses.transforms[k])
            d = pose_datapoints(analysis, k, 0, one_view, renderer, rng_for(spec.seed, "preview", object_id, str(k)))
            a = d.arrays
            colours = [
                _colour(bool(a["collision_free"][i]), float(a["robust_ferrari_canny"][i]), threshold)
                for i in range(len(d))
            ]
            images = renderer.render(d.cameras[0])
            view = _view(images.depth, images.mask, d, colours)
            grid = _grid(d, colours, rows_max=max(1, view.height // (a["depth_ims_tf_table"].shape[1] * 3 + 4)))
            positives = sum(c == POSITIVE for c in colours)
            title = (
                f"{object_id} ({family})  pose {k}  p = {analysis.poses.probabilities[k]:.3f}  "
                f"{len(d)} grasps in view: {positives} positive, "
                f"{sum(c == WEAK for c in colours)} weak, {sum(c == COLLIDING for c in colours)} colliding"
            )
            row = Image.new("RGB", (view.width + 10 + grid.width, max(view.height, grid.height) + 22), BACKGROUND)
            ImageDraw.Draw(row).text((4, 4), title, fill=(0, 0, 0))
            row.paste(view, (0, 22))
            row.paste(grid, (view.width + 10, 22))
            rows.append(row)
    finally:
        renderer.close()
    if not rows:
        blank = Image.new("RGB", (640, 40), BACKGROUND)
        ImageDraw.Draw(blank).text((4, 12), f"{object_id}: no stable pose kept", fill=(0, 0, 0))
        return blank
    sheet = Image.new("RGB", (max(r.width for r in rows), sum(r.height for r in rows) + 8 * len(rows)), BACKGROUND)
    y = 0
    for row in rows:
        sheet.paste(row, (0, y))
        y += row.height + 8
    return sheet
