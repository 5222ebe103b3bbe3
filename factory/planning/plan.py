"""`factory plan`: the grasp a trained GQ-CNN chooses in one depth image, as numbers and as a picture.

Inputs: a depth image as a ``.npy`` (H, W) float array in metres (0 = no measurement; read with
``allow_pickle=False``), the camera's intrinsics as JSON ``{"fx": …, "fy": …, "cx": …, "cy": …}`` in pixels and,
optionally, the object's segmentation mask as an (H, W) ``.npy`` (non-zero = object), where edges are looked for.
The grasp is returned as its image centre (row, column), angle, depth, its 3-D pose in the camera frame (the planar
grasp: jaw axis perpendicular to the optical axis, approach along it; :mod:`workers.planning.mapping`) and the
predicted quality.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from factory.core.errors import BadInput, NotFound
from factory.core.npy_files import load_npy
from factory.core.seeding import rng_for
from factory.planning.figures import DrawnGrasp, plan_figure
from factory.planning.model import Planner, load_planner
from workers.planning.image_sampler import ImageGraspCandidates, SamplerParams, sample_image_grasps
from workers.planning.mapping import camera_grasp_poses
from workers.planning.policies import CEMParams, GQCNNQuality, PlannedGrasp, plan_cem, plan_greedy

POLICIES = ("greedy", "cem")


class PlanInputError(BadInput, ValueError):
    """A depth image or intrinsics file that cannot be planned on; the message names the file and why."""


@dataclass(frozen=True)
class PlanOutcome:
    """What one plan gives: the choice (None when no candidate was found), the scored candidates, seconds."""

    grasp: PlannedGrasp | None
    candidates: ImageGraspCandidates
    quality: np.ndarray
    seconds: float


def sampler_params(planner_width_m: float, num_candidates: int) -> SamplerParams:
    """The image sampler's parameters for a gripper opening (metres) and a number of candidates."""
    return SamplerParams(gripper_width_m=planner_width_m, num_samples=num_candidates)


# 8192 × 8192: far above any depth sensor's image, and far below what a hostile .npy header can claim.
MAX_IMAGE_PIXELS = 1 << 26


def _read_image(path: Path, what: str) -> np.ndarray:
    """An (H, W) array from a .npy file (an (H, W, 1) one squeezed); NotFound or PlanInputError naming ``what``."""
    if not path.is_file():
        raise NotFound(f"{path}: no such {what}")
    try:
        image = load_npy(path, MAX_IMAGE_PIXELS * 8)
    except (OSError, ValueError, EOFError) as exc:
        raise PlanInputError(f"{path}: not a readable .npy array ({exc})") from None
    return image[:, :, 0] if image.ndim == 3 and image.shape[2] == 1 else image


# Above this median depth an image is taken to be in millimetres (a 0.7 m scene reads 700): no tabletop camera
# Dex-Net's network was trained for sees its scene 20 m away.
MAX_MEDIAN_DEPTH_M = 20.0


def read_depth(path: Path) -> np.ndarray:
    """(H, W) float64 depth, metres, from a .npy file ((H, W) or gqcnn's (H, W, 1)); refuses other shapes,
    non-finite or negative values, and an image whose median depth says millimetres."""
    depth = _read_image(path, "depth image")
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
        raise PlanInputError(f"{path}: a depth image must be a numeric (H, W) array, got {depth.dtype} {depth.shape}")
    depth = depth.astype(np.float64)
    if not np.isfinite(depth).all() or (depth < 0).any():
        raise PlanInputError(f"{path}: depths must be finite and non-negative metres (0 = no measurement)")
    if not (depth > 0).any():
        raise PlanInputError(f"{path}: no pixel has a depth")
    median = float(np.median(depth[depth > 0]))
    if median > MAX_MEDIAN_DEPTH_M:
        raise PlanInputError(
            f"{path}: the median depth is {median:g}, more than {MAX_MEDIAN_DEPTH_M:g} m: depths must be metres "
            f"(millimetres? divide by 1000)"
        )
    return depth


#: How far outside the training camera's range a scene's distance or focal length may be before planning warns:
#: the object then appears in the grasp images more than a quarter larger or smaller than any it was trained on.
CAMERA_TOLERANCE = 1.25


def camera_warnings(depth: np.ndarray, K: np.ndarray, camera: dict[str, Any] | None) -> list[str]:
    """Warnings for an image unlike the network's training images: its median depth (metres, of (H, W) ``depth``)
    or its focal length (``K`` (3, 3), pixels) beyond :data:`CAMERA_TOLERANCE` of the training camera's range
    (``camera``: radius_m and focal_px ranges; None for a run that did not record them: no check)."""
    if camera is None:
        return []
    warnings = []
    median = float(np.median(depth[depth > 0]))
    (near, far), (f_low, f_high) = camera["radius_m"], camera["focal_px"]
    if not near / CAMERA_TOLERANCE <= median <= far * CAMERA_TOLERANCE:
        warnings.append(
            f"the scene's median depth is {median:.2f} m; the network was trained on images taken from "
            f"{near:g} to {far:g} m, so objects here look {'smaller' if median > far else 'larger'} than any it saw"
        )
    focal = float(np.sqrt(K[0, 0] * K[1, 1]))
    if not f_low / CAMERA_TOLERANCE <= focal <= f_high * CAMERA_TOLERANCE:
        warnings.append(
            f"the focal length is {focal:.0f} px; the network was trained at {f_low:g} to {f_high:g} px, so objects "
            f"here look {'larger' if focal > f_high else 'smaller'} than any it saw"
        )
    return warnings


def read_segmask(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool object mask from a .npy file (non-zero = object) of the depth image's ``shape``."""
    mask = _read_image(path, "segmentation mask")
    if mask.shape != shape:
        raise PlanInputError(f"{path}: the mask is {mask.shape}, the depth image {shape}")
    return mask != 0


def read_intrinsics(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """(3, 3) intrinsics from a JSON file with positive ``fx``, ``fy`` and finite ``cx``, ``cy`` (pixels): plain
    keys, or autolab_core's ``.intr`` (gqcnn's calibration files: ``_fx`` …, with ``_width`` and ``_height``). Where
    the file gives the image size, it must be the depth image's (H, W) ``shape``."""
    if not path.is_file():
        raise NotFound(f"{path}: no such intrinsics file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            raise TypeError(f"a JSON object is needed, not {type(data).__name__}")
        if "fx" not in data and "_fx" in data:  # autolab_core CameraIntrinsics.save
            data = {key[1:]: value for key, value in data.items() if key.startswith("_")}
        fx, fy, cx, cy = (float(data[k]) for k in ("fx", "fy", "cx", "cy"))
        size = (int(data["height"]), int(data["width"])) if "height" in data and "width" in data else None
    except (OSError, ValueError, TypeError, KeyError) as exc:
        raise PlanInputError(
            f"{path}: intrinsics must be JSON with numbers fx, fy, cx, cy (or autolab_core's _fx, _fy, _cx, _cy) "
            f"({exc!r})"
        ) from None
    if not (fx > 0 and fy > 0 and math.isfinite(fx + fy + cx + cy)):
        raise PlanInputError(f"{path}: fx and fy must be positive and all four finite, got {fx}, {fy}, {cx}, {cy}")
    if size is not None and shape is not None and size != tuple(shape):
        raise PlanInputError(
            f"{path}: the intrinsics are of a {size[1]}×{size[0]} image, the depth image is {shape[1]}×{shape[0]}"
        )
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def plan_image(
    depth: np.ndarray,
    K: np.ndarray,
    scorer: GQCNNQuality,
    params: SamplerParams,
    policy: str,
    rng: np.random.Generator,
    cem: CEMParams | None = None,
    segmask: np.ndarray | None = None,
) -> PlanOutcome:
    """Sample candidates in ``depth`` (H, W) metres with intrinsics ``K`` (3, 3), score them and choose by
    ``policy`` ('greedy' or 'cem'), with edges only on ``segmask`` (H, W) bool when given. ``rng`` draws the
    sampler's pair orders, then the CEM's mixtures. The time covers sampling, scoring and choosing."""
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, not {policy!r}")
    start = time.perf_counter()
    candidates = sample_image_grasps(depth, K, params, rng, segmask)
    scorer.set_image(depth)
    if policy == "greedy":
        quality = scorer(candidates.center_rc, candidates.angle, candidates.depth)
        grasp = plan_greedy(candidates, quality)
    else:
        cem = cem or CEMParams()
        seeds = candidates.take(np.arange(min(len(candidates), cem.num_seed_samples)))
        grasp = plan_cem(seeds, scorer, depth.shape, K[0, 0], params.gripper_width_m, cem, rng, segmask)
        quality = np.full(len(candidates), np.nan)
    return PlanOutcome(grasp, candidates, quality, time.perf_counter() - start)


def grasp_record(grasp: PlannedGrasp, K: np.ndarray) -> dict[str, Any]:
    """The JSON form of a planned grasp: image centre, angle, depth, camera-frame pose, predicted quality."""
    T = camera_grasp_poses(grasp.center_rc[None], np.array([grasp.angle]), np.array([grasp.depth]), K)[0]
    return {
        "center_rc": [int(grasp.center_rc[0]), int(grasp.center_rc[1])],
        "angle_rad": grasp.angle,
        "depth_m": grasp.depth,
        "T_camera_grasp": T.tolist(),
        "center_camera_m": T[:3, 3].tolist(),
        "jaw_axis_camera": T[:3, 1].tolist(),
        "approach_camera": T[:3, 0].tolist(),
        "predicted_quality": grasp.quality,
    }


def plan_command(
    run: Path,
    depth_path: Path,
    intrinsics_path: Path,
    policy: str = "greedy",
    png: Path | None = None,
    segmask_path: Path | None = None,
    checkpoint: str = "best",
    device: str = "cpu",
    seed: int = 0,
    num_candidates: int = 400,
    bf16: bool | None = None,
) -> dict[str, Any]:
    """Plan on one image with a run's GQ-CNN, write the PNG (default: beside the depth file, ``<name>.plan.png``)
    and return the result; the candidates' order comes from ``rng_for(seed, "plan", file name)``; ``bf16`` as
    :class:`workers.planning.policies.GQCNNQuality`."""
    depth = read_depth(depth_path)
    K = read_intrinsics(intrinsics_path, depth.shape)
    segmask = None if segmask_path is None else read_segmask(segmask_path, depth.shape)
    planner: Planner = load_planner(run, checkpoint, device)
    params = sampler_params(planner.gripper.max_width_m, num_candidates)
    scorer = GQCNNQuality(planner.model, planner.device, planner.patch, bf16=bf16)
    outcome = plan_image(depth, K, scorer, params, policy, rng_for(seed, "plan", depth_path.name), segmask=segmask)
    png = png or depth_path.with_suffix(".plan.png")
    result: dict[str, Any] = {
        "policy": policy,
        "bf16": scorer.bf16,
        "model": planner.info,
        "depth": str(depth_path),
        "candidates": len(outcome.candidates),
        "planning_time_s": outcome.seconds,
        "grasp": None if outcome.grasp is None else grasp_record(outcome.grasp, K),
        "png": str(png),
        "warnings": camera_warnings(depth, K, planner.camera),
    }
    chosen = outcome.grasp
    title = (
        f"{policy}: no antipodal candidate found"
        if chosen is None
        else f"{policy}: q = {chosen.quality:.3f} of {len(outcome.candidates)} candidates ({outcome.seconds:.2f} s)"
    )
    drawn = DrawnGrasp(chosen.center_rc, chosen.angle, chosen.depth, "red", "chosen") if chosen else None
    plan_figure(png, depth, outcome.candidates, outcome.quality, drawn, K[0, 0], params.gripper_width_m, title)
    return result
