"""Antipodal grasp candidates found in a depth image: gqcnn's ``AntipodalDepthImageGraspSampler``.

Dex-Net 2.0's planner (dexnet2-facts.md §6.5; ``GQ:gqcnn/grasping/image_grasp_sampler.py``, values of
``GQ:cfg/examples/replication/dex-net_2.0.yaml``; the supplement's Algorithm 1) samples planar grasps in the image:

1. smooth the depth image with a Gaussian (σ = 1 px), downsample it ×2 (PIL bilinear, as perception's ``resize``)
   and take as edges the pixels whose depth-gradient magnitude exceeds 0.0025 m per (downsampled) pixel, mapped
   back to full-resolution coordinates (×2);
2. give each edge pixel the 2-D normal of the smoothed full-resolution gradient (``np.gradient``), which points
   from the nearer surface (the object) towards the farther one (the table): outward;
3. pair edges closer than the gripper's opening in pixels at the image's smallest depth whose normals are opposed,
   n₁·n₂ < −cos(arctan µ), and whose normals both lie inside the friction cone about the line between them;
4. take the pairs in random order (at most ``max_rejection_samples`` of them per µ), drop those whose contacts are
   farther apart than the opening in 3-D, whose centre lies within ``min_dist_from_boundary_px`` of the border
   or farther than ``max_dist_from_center_px`` from the image centre, or lies within ``min_grasp_dist`` of a grasp
   already kept (distance = centre distance in pixels + ``angle_dist_weight`` × axis angle in radians);
5. give each kept pair ``depth_samples_per_grasp`` (1) depths drawn uniformly in [d + ``min_depth_offset_m``,
   d + ``max_depth_offset_m``], d the smallest depth in the ``depth_window_px`` window at the centre (gqcnn's
   ``depth_sample_win_height``/``width`` 1: rows and columns centre − 1 and centre, as its slice takes them); a
   pair whose window has no measurement gets none.

Where the sources differ. The replication yaml uses one friction coefficient, µ = 0.8; the supplement's Algorithm 1
starts at µ = 0.4 and raises it by 0.2, up to 1.0, whenever the pairs at the current µ are used up before enough
grasps are found. This module follows Algorithm 1 (the issue asks for the raised µ); at µ = 0.8 it includes every
pair the yaml's sampler could take. For the depth the yaml draws one depth per pair uniformly in
[d + 0.005, d + 0.04] m below the window's nearest surface; Algorithm 1 steps from the centre pixel's depth down
to the table by δh = 0.01 m. This module follows the yaml, the planner Dex-Net 2.0 was benchmarked with: every
candidate is a distinct (centre, axis), where fixed steps spent four of the 400 on each pair, and the network, not
the grid, decides how deep to go. The yaml's image inpainting (rendered images have no holes) and its random
centre/angle perturbations (σ = 0 there) are not reproduced.

Image coordinates: pixel (row, column); a grasp's angle is that of its jaw axis, from +column towards +row
(:mod:`workers.images.projection`), in [0, 2π).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.spatial import cKDTree

from workers.images.patches import bilinear_weights

# Pairs de-duplicated together (module docstring, step 4): one distance matrix per block instead of one per pair.
_DEDUP_BLOCK = 64


@dataclass(frozen=True)
class SamplerParams:
    """Parameters of the antipodal depth-image sampler (module docstring; replication yaml unless noted).

    gaussian_sigma_px : pre-smoothing σ, pixels (1.0).
    downsample : edge detection on the image downsampled by this integer factor (2).
    depth_grad_thresh_m : edge when the gradient magnitude exceeds this, metres per downsampled pixel (0.0025).
    friction_start, friction_step, friction_max : the µ schedule of SUP Algorithm 1 (0.4, +0.2, up to 1.0).
    max_rejection_samples : pairs drawn per µ (4000).
    gripper_width_m : the opening, metres (the job's ``gripper.max_width_m``; 0.05).
    min_dist_from_boundary_px : smallest centre distance from the border, pixels (45).
    max_dist_from_center_px : largest centre distance from the image centre, pixels (160).
    min_grasp_dist : de-duplication distance, pixels + weighted radians (2.5).
    angle_dist_weight : weight of the axis angle in that distance, pixels per radian (5.0).
    min_depth_offset_m, max_depth_offset_m : the range the depth is drawn in, below the window's nearest surface,
        metres (0.005, 0.04).
    depth_samples_per_grasp : depths drawn per pair (1).
    depth_window_px : half-size of the window at the centre whose smallest depth the range starts from (1).
    num_samples : candidates wanted (gqcnn's greedy policy: O(400); SUP: 1000).
    """

    gaussian_sigma_px: float = 1.0
    downsample: int = 2
    depth_grad_thresh_m: float = 0.0025
    friction_start: float = 0.4
    friction_step: float = 0.2
    friction_max: float = 1.0
    max_rejection_samples: int = 4000
    gripper_width_m: float = 0.05
    min_dist_from_boundary_px: int = 45
    max_dist_from_center_px: float = 160.0
    min_grasp_dist: float = 2.5
    angle_dist_weight: float = 5.0
    min_depth_offset_m: float = 0.005
    max_depth_offset_m: float = 0.04
    depth_samples_per_grasp: int = 1
    depth_window_px: int = 1
    num_samples: int = 400

    def friction_schedule(self) -> np.ndarray:
        """(k,) the µ values tried in turn: start, start + step, … up to and including max."""
        count = int(np.floor((self.friction_max - self.friction_start) / self.friction_step + 1e-9)) + 1
        return self.friction_start + self.friction_step * np.arange(max(count, 1))


@dataclass(frozen=True)
class ImageGraspCandidates:
    """n planar grasp candidates in one depth image.

    center_rc : (n, 2) int64, grasp centre (row, column).
    angle : (n,) float64, jaw-axis angle, radians in [0, 2π), from +column towards +row.
    depth : (n,) float64, camera-frame z of the grasp centre, metres (the GQ-CNN's pose input).
    contacts_rc : (n, 2, 2) int64, the two edge pixels (row, column) the pair was found at.
    friction : (n,) float64, the µ of the schedule at which the pair was first antipodal.
    """

    center_rc: np.ndarray
    angle: np.ndarray
    depth: np.ndarray
    contacts_rc: np.ndarray
    friction: np.ndarray

    def __len__(self) -> int:
        return len(self.depth)

    def take(self, index: np.ndarray) -> ImageGraspCandidates:
        """The candidates at ``index`` (an integer or boolean (n,) array), in that order."""
        return ImageGraspCandidates(
            self.center_rc[index], self.angle[index], self.depth[index], self.contacts_rc[index], self.friction[index]
        )


def image_grasp_distance(
    center_a: np.ndarray, angle_a: np.ndarray, center_b: np.ndarray, angle_b: np.ndarray, weight: float
) -> np.ndarray:
    """gqcnn's ``Grasp2D.image_dist``: ‖c_a − c_b‖ (pixels) + weight · arccos|cos(θ_a − θ_b)| (axes, radians).

    Broadcasts: centres (..., 2), angles (...). The axis term ignores the jaw's direction, so θ and θ + π
    are the same grasp.
    """
    point = np.linalg.norm(np.asarray(center_a, float) - np.asarray(center_b, float), axis=-1)
    axis = np.arccos(np.clip(np.abs(np.cos(np.asarray(angle_a) - np.asarray(angle_b))), 0.0, 1.0))
    return point + weight * axis


def find_edges(
    depth: np.ndarray, params: SamplerParams, segmask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Depth edges and their outward 2-D normals (steps 1 and 2 of the module docstring).

    Parameters
    ----------
    depth : (H, W) float, metres; 0 = no measurement (never an edge).
    segmask : (H, W) bool, optional: keep only edges on these pixels (gqcnn's segmask: the object).

    Returns
    -------
    edges_rc : (e, 2) int64, full-resolution (row, column) of each edge, in row-major order of the
        downsampled image.
    normals : (e, 2) float64, unit (d/drow, d/dcol) of the smoothed depth at the edge ((0, 1) where flat).
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    f = params.downsample
    r0, c0 = 0, 0
    if segmask is not None:
        segmask = np.asarray(segmask, dtype=bool)
        if not segmask.any():
            return np.zeros((0, 2), np.int64), np.zeros((0, 2))
        if depth.shape[0] % f == 0 and depth.shape[1] % f == 0:
            # Only edges on the mask count, so only the mask's bounding box is filtered, widened by what the filters
            # reach (4σ of the Gaussian, the downsampling's support, the gradient's neighbour) and aligned to the
            # downsampling grid, so that the resampling weights are those of the whole image: same edges, less work.
            reach = int(np.ceil(4 * params.gaussian_sigma_px)) + 3 * f
            rows, cols = np.nonzero(segmask)
            r0, c0 = (max(int(v.min()) - reach, 0) // f * f for v in (rows, cols))
            r1, c1 = (
                min(-(-(int(v.max()) + reach + 1) // f) * f, n)
                for v, n in ((rows, depth.shape[0]), (cols, depth.shape[1]))
            )
            depth, segmask = depth[r0:r1, c0:c1], segmask[r0:r1, c0:c1]
    smooth = gaussian_filter(depth, params.gaussian_sigma_px)
    h, w = depth.shape
    small_h, small_w = h // f, w // f
    small = bilinear_weights(h, small_h).astype(np.float64) @ smooth @ bilinear_weights(w, small_w).astype(np.float64).T
    g_row, g_col = np.gradient(small)
    magnitude = np.hypot(g_row, g_col)
    rows, cols = np.nonzero(magnitude > params.depth_grad_thresh_m)
    edges = np.stack([rows, cols], axis=1).astype(np.int64) * f
    keep = depth[edges[:, 0], edges[:, 1]] > 0
    if segmask is not None:
        keep &= segmask[edges[:, 0], edges[:, 1]]
    edges = edges[keep]
    full_row, full_col = np.gradient(smooth)
    normals = np.stack([full_row[edges[:, 0], edges[:, 1]], full_col[edges[:, 0], edges[:, 1]]], axis=1)
    length = np.linalg.norm(normals, axis=1)
    flat = length == 0
    normals[flat] = (0.0, 1.0)
    normals[~flat] /= length[~flat, None]
    return edges + np.array([r0, c0]), normals


def pair_friction_angles(
    edges_rc: np.ndarray, normals: np.ndarray, max_width_px: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every edge pair (i < j) closer than ``max_width_px`` and the friction-cone half-angle it needs.

    A pair is antipodal at µ when n_i·n_j < −cos(arctan µ) and both contact angles, between n_i and the
    direction from j to i and between n_j and the direction from i to j, are below arctan µ (gqcnn's two
    tests); so it is antipodal at every µ with arctan µ greater than the returned angle
    max(π − arccos(n_i·n_j), β_i, β_j).

    Parameters: edges_rc (e, 2) int pixels, normals (e, 2) unit outward normals, max_width_px pixels.
    Returns i (p,) int64, j (p,) int64 and the needed half-angle (p,) float64, radians, sorted by (i, j).
    """
    points = np.asarray(edges_rc, dtype=np.float64)
    if len(points) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    # A k-d tree finds the close pairs without the (e, e) distance matrix; query_pairs' radius is inclusive.
    pairs = cKDTree(points).query_pairs(np.nextafter(max_width_px, 0.0), output_type="ndarray").astype(np.int64)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    i, j = pairs[:, 0], pairs[:, 1]
    diff = points[i] - points[j]  # from j to i
    dist = np.linalg.norm(diff, axis=1)
    ok = dist > 0
    i, j, v = i[ok], j[ok], diff[ok] / dist[ok, None]
    opposed = np.pi - np.arccos(np.clip(np.einsum("pk,pk->p", normals[i], normals[j]), -1.0, 1.0))
    beta_i = np.arccos(np.clip(np.einsum("pk,pk->p", normals[i], v), -1.0, 1.0))
    beta_j = np.arccos(np.clip(np.einsum("pk,pk->p", normals[j], -v), -1.0, 1.0))
    return i, j, np.maximum(opposed, np.maximum(beta_i, beta_j))


def _deproject(K: np.ndarray, rc: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(n, 3) camera-frame points of pixels rc (n, 2) (row, column) at depths z (n,), metres."""
    u, v = rc[:, 1].astype(np.float64), rc[:, 0].astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)


def window_depth(depth: np.ndarray, centers: np.ndarray, half: int) -> np.ndarray:
    """(m,) the smallest depth, metres, in the window rows r − half … r + half − 1 and columns c − half … c + half − 1
    of each centre (r, c) of ``centers`` (m, 2), as gqcnn slices it (cut at the image's border); 0 where the window
    holds a pixel without a measurement (0 or NaN), which gqcnn skips."""
    h, w = depth.shape
    centers = np.asarray(centers, dtype=np.int64).reshape(-1, 2)
    steps = np.arange(-half, half)
    # Indices clipped to the image repeat border pixels the cut window holds anyway: the same minimum.
    rows = np.clip(centers[:, :1, None] + steps[None, :, None], 0, h - 1)  # (m, 2·half, 1)
    cols = np.clip(centers[:, 1:, None] + steps[None, None, :], 0, w - 1)  # (m, 1, 2·half)
    # The width is explicit: with no centres, reshape(0, -1) cannot infer it.
    block = depth[rows, cols].reshape(len(centers), len(steps) ** 2)
    smallest = block.min(axis=1) if block.size else np.zeros(len(centers))
    return np.where(np.isfinite(smallest) & (smallest > 0), smallest, 0.0)


def sample_image_grasps(
    depth: np.ndarray,
    K: np.ndarray,
    params: SamplerParams,
    rng: np.random.Generator,
    segmask: np.ndarray | None = None,
) -> ImageGraspCandidates:
    """Antipodal grasp candidates in a depth image (module docstring), at most ``params.num_samples``.

    Parameters
    ----------
    depth : (H, W) float, metres (0 = no measurement).
    K : (3, 3) float, the camera intrinsics (pixels).
    params : the sampler's parameters.
    rng : draws the order of the pairs, one permutation per µ of the schedule, in turn, and after each accepted
        pair its depths.
    segmask : (H, W) bool, optional, the object's pixels: edges elsewhere are ignored, as gqcnn does with a
        segmentation mask (Dex-Net's physical policy had one from background subtraction). Without it a noisy
        table is full of spurious edges.

    Returns
    -------
    ImageGraspCandidates, in the order they were accepted: by µ, then in the drawn order of the pairs,
    then by depth.
    """
    depth = np.asarray(depth, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    h, w = depth.shape
    found = depth[depth > 0]
    empty = ImageGraspCandidates(
        np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(0), np.zeros((0, 2, 2), np.int64), np.zeros(0)
    )
    if not len(found):
        return empty
    edges, normals = find_edges(depth, params, segmask)
    max_width_px = K[0, 0] * params.gripper_width_m / float(found.min())
    pi, pj, needed = pair_friction_angles(edges, normals, max_width_px)
    image_center = np.array([(h - 1) / 2.0, (w - 1) / 2.0])
    kept_center = np.zeros((0, 2))
    kept_angle = np.zeros(0)
    rows: list[tuple[np.ndarray, float, float, np.ndarray, float]] = []
    previous = -1.0
    for mu in params.friction_schedule():
        if len(rows) >= params.num_samples:
            break
        limit = np.arctan(mu)
        fresh = np.flatnonzero((needed < limit) & (needed >= previous))
        previous = limit
        if not len(fresh):
            continue
        order = rng.permutation(fresh)[: params.max_rejection_samples]
        p1, p2 = edges[pi[order]], edges[pj[order]]
        x1 = _deproject(K, p1, depth[p1[:, 0], p1[:, 1]])
        x2 = _deproject(K, p2, depth[p2[:, 0], p2[:, 1]])
        centers = (p1 + p2) // 2
        axis = (p2 - p1).astype(np.float64)
        angles = np.mod(np.arctan2(axis[:, 0], axis[:, 1]), 2 * np.pi)
        margin = params.min_dist_from_boundary_px
        ok = np.linalg.norm(x2 - x1, axis=1) <= params.gripper_width_m
        ok &= (centers[:, 0] >= margin) & (centers[:, 0] <= h - margin)
        ok &= (centers[:, 1] >= margin) & (centers[:, 1] <= w - margin)
        ok &= np.linalg.norm(centers - image_center, axis=1) <= params.max_dist_from_center_px
        passing = np.flatnonzero(ok)
        base = window_depth(depth, centers[passing], params.depth_window_px)
        passing, base = passing[base > 0], base[base > 0]
        # De-duplication is sequential (a pair is compared with the ones kept before it); blocks of pairs are
        # compared with the kept set and among themselves in one go, then resolved in order.
        for start in range(0, len(passing), _DEDUP_BLOCK):
            if len(rows) >= params.num_samples:
                break
            block = passing[start : start + _DEDUP_BLOCK]
            block_base = base[start : start + _DEDUP_BLOCK]
            c, a = centers[block], angles[block]
            far = np.ones(len(block), dtype=bool)
            if len(kept_angle):
                gap = image_grasp_distance(
                    c[:, None], a[:, None], kept_center[None], kept_angle[None], params.angle_dist_weight
                )
                far = gap.min(axis=1) > params.min_grasp_dist
            close = image_grasp_distance(c[:, None], a[:, None], c[None], a[None], params.angle_dist_weight)
            close = close <= params.min_grasp_dist
            accepted: list[int] = []
            for b in np.flatnonzero(far):
                if len(rows) >= params.num_samples:
                    break
                if accepted and close[b, accepted].any():
                    continue
                k = block[b]
                span = params.max_depth_offset_m - params.min_depth_offset_m
                values = block_base[b] + params.min_depth_offset_m + span * rng.random(params.depth_samples_per_grasp)
                accepted.append(int(b))
                contacts = np.stack([p1[k], p2[k]])
                rows.extend((centers[k], angles[k], float(z), contacts, float(mu)) for z in values)
            kept_center = np.concatenate([kept_center, c[accepted]])
            kept_angle = np.concatenate([kept_angle, a[accepted]])
    rows = rows[: params.num_samples]
    if not rows:
        return empty
    return ImageGraspCandidates(
        center_rc=np.array([r[0] for r in rows], dtype=np.int64),
        angle=np.array([r[1] for r in rows], dtype=np.float64),
        depth=np.array([r[2] for r in rows], dtype=np.float64),
        contacts_rc=np.array([r[3] for r in rows], dtype=np.int64),
        friction=np.array([r[4] for r in rows], dtype=np.float64),
    )
