"""`factory benchmark`: plan with a trained GQ-CNN on objects it has never seen and score each plan with the factory's
own label, as Dex-Net 2.0's physical benchmark did with a robot (RSS §VI-D; dexnet2-facts.md §6.5).

The objects are those of a job spec (SPEC.yaml: another seed, or families left out of training), or those of a job
output's records (the training job's: known objects) with the spec's settings. For every object,
each of its stable poses (most probable first, ``max_poses`` at most) and ``trials`` trials, one trial:

1. draws a camera from the job's camera model and renders the object on the table (as a shard task does);
2. corrupts the whole image with a noise model (:func:`scene_noise`): by default the one the run's training images
   carried, so that the network is judged on images like those it learned from;
3. samples ``num_candidates`` antipodal candidates in the image (:mod:`workers.planning.image_sampler`), on edges
   of the object's pixels (the render's mask, as the segmentation mask of Dex-Net's physical setup);
4. lets four policies choose: ``gqcnn_greedy`` (the best candidate by the GQ-CNN), ``gqcnn_cem`` (the cross-entropy
   method from the first ``num_seed_samples`` candidates), ``random`` (a uniformly drawn candidate) and ``oracle``
   (the candidate with the best analytic label: a success if any candidate is one, the highest robust ε first);
5. maps each chosen image grasp to 3-D with the table known (:mod:`workers.planning.mapping`) and labels it with
   the job's collision check and robust ε (:mod:`workers.planning.labels`): success = the factory's label.

Every draw comes from generators derived from the job seed and the trial's stable id (object content hash, pose
index, trial number; :mod:`factory.core.seeding`): the camera and noise, the candidates, the random pick, the CEM and
the labels each from their own, so two runs give the same trials and the same results (timings aside).

Planning time per image counts what each policy needs: the sampler for all four, then the GQ-CNN over the
candidates (greedy), the CEM's scoring (cem) or the analytic labels of every candidate (oracle).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

from factory.core.errors import CorruptDataError, NotFound
from factory.core.formats import ObjectManifest, read_record
from factory.core.layout import OBJECTS_DIR, record_paths
from factory.core.progress import progress as progress_on_stderr
from factory.core.run_records import POLICY_NAMES
from factory.core.seeding import rng_for
from factory.core.spec import JobSpec, NoiseSpec, PatchSpec
from factory.core.storage import OutputStore
from factory.generation.gripper_mesh import gripper_collision_mesh
from factory.generation.objects import ObjectSource, object_sources, prepare_object
from factory.generation.records import decode_record, record_checksum
from factory.planning.model import Planner
from factory.planning.plan import sampler_params
from factory.training.run_files import RunError
from workers.grasps.collision import GraspCollisionChecker
from workers.images.camera import sample_cameras
from workers.images.noise import apply_noise
from workers.images.rendering import DepthRenderer, make_renderer
from workers.learning.metrics import classification_metrics
from workers.objects.mesh_prep import MeshError
from workers.objects.stable_poses import StablePoses
from workers.planning.image_sampler import SamplerParams, sample_image_grasps
from workers.planning.labels import label_grasps
from workers.planning.mapping import camera_grasp_poses, table_normal_in_camera
from workers.planning.policies import CEMParams, GQCNNQuality, greedy, plan_cem

# z for a two-sided 95 % interval.
Z95 = 1.959963984540054
# Smallest depth-image side kept for the gallery, around the image centre, where the shifted intrinsics put the object.
GALLERY_CROP_PX = 160


@dataclass(frozen=True)
class BenchmarkSettings:
    """trials : per stable pose; num_candidates : the sampler's target; max_poses : per object (None: all);
    cem : the CEM's settings; gallery : trials drawn in the gallery (the first trial of each pose, in order);
    bf16 : the GQ-CNN in bf16 (a converted copy, channels-last; None: on CUDA and on a CPU with native bf16;
        :class:`workers.planning.policies.GQCNNQuality`);
    noise : the noise model each render gets (step 2; :func:`scene_noise_model` chooses it), as a sensor's image
        would; None plans on the clean render (the same cameras and candidates' seeds: a paired comparison that
        separates the noise's effect on the plan and on its 3-D pose from the network's)."""

    trials: int = 2
    num_candidates: int = 400
    max_poses: int | None = None
    cem: CEMParams = field(default_factory=CEMParams)
    gallery: int = 16
    bf16: bool | None = None
    noise: NoiseSpec | None = None


@dataclass
class TrialTile:
    """What the gallery needs of a trial: the depth crop (S, S) metres, its fx, the chosen grasps in crop pixels."""

    depth: np.ndarray
    fx: float
    title: str
    grasps: dict[str, tuple[np.ndarray, float, float, bool]]


@dataclass
class BenchmarkResult:
    """summary : the JSON summary; trials : one record per trial; tiles : the gallery's trials; skipped : objects
    whose mesh could not be prepared (object id → reason)."""

    summary: dict[str, Any]
    trials: list[dict[str, Any]]
    tiles: list[TrialTile]
    skipped: dict[str, str]


NOISE_SOURCES = ("run", "job", "none")  # where a benchmark's scene noise comes from (scene_noise_model)


def scene_noise_model(source: str, planner: Planner, spec: JobSpec) -> NoiseSpec | None:
    """The noise model a benchmark renders with: ``run`` the one the run's training images carried (None if they
    were clean), ``job`` the held-out job's, ``none`` none. :class:`RunError` when ``run`` cannot be known."""
    if source == "none":
        return None
    if source == "job":
        return spec.noise
    if source != "run":
        raise ValueError(f"noise source must be one of {NOISE_SOURCES}, not {source!r}")
    if planner.images_noise is None:
        raise RunError(
            f"{planner.info.get('run')}: the run does not record the noise its training images carried (a run from "
            "before the record, whose dataset is no longer at its path and version); choose --noise job or none"
        )
    model = planner.images_noise["model"]
    return None if model is None else NoiseSpec.model_validate(model)


def scene_noise(depth: np.ndarray, noise: NoiseSpec, patch: PatchSpec, rng: np.random.Generator) -> np.ndarray:
    """The job's depth noise on a whole (H, W) image, metres, at the scale it has on the grasp images.

    Training adds the noise to ``final_px`` grasp images cut from ``crop_px`` crops, so one grasp-image pixel spans
    crop/final image pixels; the correlated field's grid (``gp_scaling_factor``) and kernel bandwidth are scaled by
    that ratio here, so the noise is as smooth relative to the object as in training. The image is zero-padded to a
    multiple of the grid (zeros get no noise) and cropped back. Draws as :func:`workers.images.noise.apply_noise`.
    """
    ratio = patch.crop_px / patch.final_px
    scale = max(int(round(noise.gp_scaling_factor * ratio)), 1)
    scaled = noise.model_copy(update={"gp_scaling_factor": scale, "gp_bandwidth_px": noise.gp_bandwidth_px * ratio})
    h, w = depth.shape
    padded = np.zeros((-(-h // scale) * scale, -(-w // scale) * scale), dtype=np.float32)
    padded[:h, :w] = depth
    return apply_noise(padded[None], scaled, rng)[0, :h, :w]


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """The 95 % Wilson score interval of a binomial proportion; (0, 1) when n = 0."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def difference_interval(a: tuple[int, int], b: tuple[int, int]) -> dict[str, Any]:
    """Rate a − rate b of (successes, trials) pairs with Newcombe's 95 % interval from the two Wilson intervals.

    It treats the rates as independent; for two policies on the same trials (paired) it is conservative."""
    pa, pb = a[0] / max(a[1], 1), b[0] / max(b[1], 1)
    (la, ua), (lb, ub) = wilson_interval(*a), wilson_interval(*b)
    d = pa - pb
    return {
        "difference": d,
        "ci95": [d - math.sqrt((pa - la) ** 2 + (ub - pb) ** 2), d + math.sqrt((ua - pa) ** 2 + (pb - lb) ** 2)],
    }


def failure_causes(rows: list[dict[str, Any]]) -> dict[str, int]:
    """Why a policy's failed choices failed, counted over its ``rows`` (the trials' choices): ``collision`` (the
    gripper collides), ``low_quality`` (collision-free, robust ε under the label threshold), ``no_grasp`` (the
    trial offered no candidate). A network that fails mostly by collision misreads the jaws' clearance in its
    image; one that fails by quality misjudges the contacts."""
    failed = [r for r in rows if not r["success"]]
    none = sum(r["center_rc"] is None for r in failed)
    collision = sum(r["center_rc"] is not None and not r["collision_free"] for r in failed)
    return {"collision": collision, "low_quality": len(failed) - none - collision, "no_grasp": none}


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Per policy: success rate and its Wilson interval, precision (success among grasps the GQ-CNN predicted
    ≥ 0.5; None when there are none), planning time per image (median, p90), the failures by cause
    (:func:`failure_causes`), over ``trials``."""
    out: dict[str, Any] = {}
    for name in POLICY_NAMES:
        rows = [t["policies"][name] for t in trials]
        n, wins = len(rows), sum(r["success"] for r in rows)
        confident = [r for r in rows if r["predicted_quality"] is not None and r["predicted_quality"] >= 0.5]
        times = np.array([r["planning_time_s"] for r in rows]) if rows else np.zeros(0)
        low, high = wilson_interval(wins, n)
        out[name] = {
            "trials": n,
            "successes": wins,
            "success_rate": wins / n if n else None,
            "ci95": [low, high],
            "precision": sum(r["success"] for r in confident) / len(confident) if confident else None,
            "predicted_positive": len(confident),
            "failures": failure_causes(rows),
            "planning_time_s": {
                "median": float(np.median(times)) if n else None,
                "p90": float(np.percentile(times, 90)) if n else None,
            },
        }
    return out


def of_oracle(policies: dict[str, Any]) -> dict[str, float | None]:
    """Each GQ-CNN policy's success rate as a fraction of the oracle's (the best candidate of the same pool by its
    label): what the network makes of the grasps the sampler offers (Dex-Net's planner: none below 0.6 of it).
    None where the oracle never succeeded."""
    best = policies["oracle"]["success_rate"]
    return {name: (policies[name]["success_rate"] / best if best else None) for name in ("gqcnn_greedy", "gqcnn_cem")}


@dataclass(frozen=True)
class BenchmarkObject:
    """An object to plan on: its prepared mesh (object frame, metres), stable poses, content hash and family."""

    mesh: trimesh.Trimesh
    poses: StablePoses
    content_hash: str
    family: str | None


def benchmark_objects(spec: JobSpec) -> list[tuple[str, Callable[[], BenchmarkObject]]]:
    """The objects of a job spec, in catalog order, as (object id, loader); a loader prepares the mesh and finds its
    stable poses, raising :class:`MeshError` for an object the job would quarantine."""

    def loader(source: ObjectSource) -> Callable[[], BenchmarkObject]:
        def load() -> BenchmarkObject:
            prepared, poses = prepare_object(source, spec)
            return BenchmarkObject(prepared.mesh, poses, prepared.content_hash, source.family)

        return load

    return [(source.object_id, loader(source)) for source in object_sources(spec)]


def job_output_objects(uri: str, count: int | None = None) -> list[tuple[str, Callable[[], BenchmarkObject]]]:
    """The objects of a finished job output, from its object records (meshes and stable poses as that job made them:
    for a GQ-CNN trained on it, known objects), in id order, the first ``count``; a record whose checksum does not
    match its manifest, or a manifest that is not one the factory writes (:class:`factory.core.formats.ObjectManifest`),
    is refused as :class:`factory.core.errors.CorruptDataError`."""
    store = OutputStore(uri)
    ids = sorted(name[: -len(".json")] for name in store.list_dir(OBJECTS_DIR) if name.endswith(".json"))
    if not ids:
        raise NotFound(f"{store.url(OBJECTS_DIR)}: no object records (is {uri} a job output?)")

    def loader(object_id: str) -> Callable[[], BenchmarkObject]:
        def load() -> BenchmarkObject:
            data_path, manifest_path = record_paths(object_id)
            meta = read_record(ObjectManifest, store, manifest_path)  # a damaged one: DamagedRecord, a CorruptDataError
            data = store.read_bytes(data_path)
            if meta.sha256 != record_checksum(data):
                raise CorruptDataError(f"{store.url(data_path)}: does not match its manifest {manifest_path}")
            mesh, analysis = decode_record(data)
            return BenchmarkObject(mesh, analysis.poses, meta.content_hash, meta.family)

        return load

    return [(object_id, loader(object_id)) for object_id in ids[:count]]


def _crop(depth: np.ndarray, centers_rc: np.ndarray, margin_px: int) -> tuple[np.ndarray, np.ndarray]:
    """The gallery's square window of a (H, W) depth image: at least ``GALLERY_CROP_PX`` wide about the image centre
    (where the shifted intrinsics put the object), widened to hold the chosen grasps' centres (k, 2) (row, column)
    with ``margin_px`` around them; clipped to the image. Returns the window and its (row, column) origin (2,)."""
    h, w = depth.shape
    center = np.array([h / 2.0, w / 2.0])
    reach = GALLERY_CROP_PX / 2.0
    if len(centers_rc):
        reach = max(reach, float(np.abs(np.asarray(centers_rc, dtype=np.float64) - center).max()) + margin_px)
    s = int(min(2 * reach, h, w))
    origin = np.clip(np.rint(center - s / 2.0).astype(np.int64), 0, [h - s, w - s])
    return depth[origin[0] : origin[0] + s, origin[1] : origin[1] + s].copy(), origin


def run_benchmark(
    planner: Planner,
    spec: JobSpec,
    settings: BenchmarkSettings,
    progress: bool = False,
    objects: list[tuple[str, Callable[[], BenchmarkObject]]] | None = None,
) -> BenchmarkResult:
    """Run the benchmark of the module docstring with ``planner``'s GQ-CNN and ``spec``'s settings, on ``objects``
    (default: ``spec``'s own, :func:`benchmark_objects`)."""
    params = sampler_params(spec.gripper.max_width_m, settings.num_candidates)
    scorer = GQCNNQuality(planner.model, planner.device, planner.patch, bf16=settings.bf16)
    c = spec.camera
    renderer = make_renderer(spec.render.backend, c.width_px, c.height_px, c.z_near_m, c.z_far_m)
    objects = benchmark_objects(spec) if objects is None else objects
    trials: list[dict[str, Any]] = []
    tiles: list[TrialTile] = []
    skipped: dict[str, str] = {}
    columns = (
        TextColumn("benchmark"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.description}"),
    )
    with renderer, progress_on_stderr(*columns, enabled=progress) as bar:
        task = bar.add_task("", total=len(objects))
        for object_id, load in objects:
            bar.update(task, description=object_id)
            try:
                item = load()
            except MeshError as exc:
                skipped[object_id] = exc.reason
                bar.advance(task)
                continue
            checker = GraspCollisionChecker(item.mesh, spec.gripper, spec.collision, gripper_collision_mesh(spec))
            order = np.argsort(-item.poses.probabilities, kind="stable")[: settings.max_poses]
            for pose_index in order:
                T_pose = item.poses.transforms[pose_index]
                renderer.set_object(item.mesh, T_pose)
                for trial in range(settings.trials):
                    key = (item.content_hash, str(int(pose_index)), str(trial))
                    record, tile = _trial(spec, settings, params, scorer, renderer, item.mesh, T_pose, checker, key)
                    record.update(object_id=object_id, family=item.family, pose_index=int(pose_index), trial=trial)
                    trials.append(record)
                    # The gallery shows one trial of each (object, pose), in order, to cover as many objects as it can.
                    if trial == 0 and len(tiles) < settings.gallery:
                        tile.title = f"{object_id} ({item.family}) pose {int(pose_index)} #{trial}"
                        tiles.append(tile)
            bar.advance(task)
    policies = summarize(trials)
    summary = {
        "trials": len(trials),
        "objects": len(objects) - len(skipped),
        "policies": policies,
        "gap_greedy_vs_random": _gap(trials, "gqcnn_greedy", "random"),
        "gap_cem_vs_random": _gap(trials, "gqcnn_cem", "random"),
        "of_oracle": of_oracle(policies),
        "pool_success_rate": float(np.mean([t["pool_success_rate"] for t in trials])) if trials else None,
        "candidates": _candidate_metrics(trials),
        "per_family": {
            str(family): {
                name: policy["success_rate"]
                for name, policy in summarize([t for t in trials if str(t["family"]) == family]).items()
            }
            for family in sorted({str(t["family"]) for t in trials})
        },
    }
    return BenchmarkResult(summary, trials, tiles, skipped)


def _candidate_metrics(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """How the GQ-CNN ranks every candidate of every trial against its analytic label: ROC AUC, accuracy,
    precision and recall at 0.5 (:func:`workers.learning.metrics.classification_metrics`), and the count; and
    the ROC AUC among the collision-free candidates alone (``collision_free_auc``: how it ranks the quality of
    grasps the gripper fits, apart from telling collisions; None when they are all of one label)."""
    labels = np.array([s for t in trials for s in t["pool_success"]], dtype=np.int64)
    probs = np.array([q for t in trials for q in t["pool_quality"]], dtype=np.float64)
    if not len(labels):
        return {"count": 0}
    free = np.array([c for t in trials for c in t["pool_collision_free"]], dtype=bool)
    m = classification_metrics(labels, probs)
    out = {k: m[k] for k in ("count", "positives", "auc", "accuracy", "precision", "recall")}
    out["collision_free"] = int(free.sum())
    out["collision_free_auc"] = classification_metrics(labels[free], probs[free])["auc"] if free.any() else None
    return out


def _gap(trials: list[dict[str, Any]], a: str, b: str) -> dict[str, Any]:
    n = len(trials)
    wins = {name: sum(t["policies"][name]["success"] for t in trials) for name in (a, b)}
    return difference_interval((wins[a], n), (wins[b], n))


def _trial(
    spec: JobSpec,
    settings: BenchmarkSettings,
    params: SamplerParams,
    scorer: GQCNNQuality,
    renderer: DepthRenderer,
    mesh: trimesh.Trimesh,
    T_pose: np.ndarray,
    checker: GraspCollisionChecker,
    key: tuple[str, str, str],
) -> tuple[dict[str, Any], TrialTile]:
    """One trial (module docstring): the record of every policy's choice and the gallery tile."""
    seed = spec.seed
    scene = rng_for(seed, "benchmark", "scene", *key)
    camera = sample_cameras(spec.camera, 1, scene)[0]
    rendered = renderer.render(camera)
    noise = settings.noise
    depth = rendered.depth if noise is None else scene_noise(rendered.depth, noise, scorer.patch, scene)
    K = camera.K
    start = time.perf_counter()
    # The render's object mask stands for the segmentation Dex-Net's physical policy had (background subtraction).
    pool = sample_image_grasps(depth, K, params, rng_for(seed, "benchmark", "candidates", *key), rendered.mask)
    sampling = time.perf_counter() - start
    scorer.set_image(depth)
    start = time.perf_counter()
    quality = scorer(pool.center_rc, pool.angle, pool.depth)
    scoring = time.perf_counter() - start
    normal = table_normal_in_camera(camera.T_table_camera)

    def to_table(center_rc: np.ndarray, angle: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        T = camera_grasp_poses(center_rc, angle, depth_m, K, normal)
        return camera.T_table_camera[None] @ T

    start = time.perf_counter()
    labels = label_grasps(
        mesh,
        T_pose,
        to_table(pool.center_rc, pool.angle, pool.depth),
        checker,
        spec,
        rng_for(seed, "benchmark", "labels", *key),
    )
    labelling = time.perf_counter() - start
    choices: dict[str, tuple[int, float]] = {}
    if len(pool):
        choices["gqcnn_greedy"] = (greedy(quality), sampling + scoring)
        pick = int(rng_for(seed, "benchmark", "random", *key).integers(len(pool)))
        choices["random"] = (pick, sampling)
        best = np.lexsort((-labels.robust_ferrari_canny, ~labels.success))[0]
        choices["oracle"] = (int(best), sampling + labelling)
    policies: dict[str, dict[str, Any]] = {}
    for name, (i, seconds) in choices.items():
        policies[name] = _choice(
            pool.center_rc[i],
            pool.angle[i],
            pool.depth[i],
            float(quality[i]),
            seconds,
            bool(labels.success[i]),
            bool(labels.collision_free[i]),
            float(labels.robust_ferrari_canny[i]),
        )
    start = time.perf_counter()
    seeds = pool.take(np.arange(min(len(pool), settings.cem.num_seed_samples)))
    cem = plan_cem(
        seeds,
        scorer,
        depth.shape,
        K[0, 0],
        params.gripper_width_m,
        settings.cem,
        rng_for(seed, "benchmark", "cem", *key),
        rendered.mask,
    )
    cem_seconds = sampling + time.perf_counter() - start
    if cem is not None:
        cem_label = label_grasps(
            mesh,
            T_pose,
            to_table(cem.center_rc[None], np.array([cem.angle]), np.array([cem.depth])),
            checker,
            spec,
            rng_for(seed, "benchmark", "labels-cem", *key),
        )
        policies["gqcnn_cem"] = _choice(
            cem.center_rc,
            cem.angle,
            cem.depth,
            cem.quality,
            cem_seconds,
            bool(cem_label.success[0]),
            bool(cem_label.collision_free[0]),
            float(cem_label.robust_ferrari_canny[0]),
        )
    for name in POLICY_NAMES:
        policies.setdefault(name, _choice(None, None, None, None, sampling, False, False, 0.0))
    chosen = np.array([p["center_rc"] for p in policies.values() if p["center_rc"] is not None]).reshape(-1, 2)
    crop, origin = _crop(depth, chosen, int(np.ceil(K[0, 0] * params.gripper_width_m / max(depth.max(), 1e-6))))
    tile = TrialTile(
        crop,
        float(K[0, 0]),
        "",
        {
            name: (np.asarray(p["center_rc"]) - origin, p["angle_rad"], p["depth_m"], p["success"])
            for name, p in policies.items()
            if p["center_rc"] is not None
        },
    )
    record = {
        "candidates": len(pool),
        "pool_success_rate": float(labels.success.mean()) if len(pool) else 0.0,
        "pool_success": labels.success.astype(int).tolist(),
        "pool_quality": quality.tolist(),
        "pool_collision_free_rate": float(labels.collision_free.mean()) if len(pool) else 0.0,
        "pool_collision_free": labels.collision_free.astype(int).tolist(),
        "camera": {"T_table_camera": camera.T_table_camera.tolist(), "K": K.tolist()},
        "policies": policies,
    }
    return record, tile


def _choice(
    center_rc: np.ndarray | None,
    angle: float | None,
    depth: float | None,
    predicted: float | None,
    seconds: float,
    success: bool,
    collision_free: bool,
    robust: float,
) -> dict[str, Any]:
    """The record of one policy's choice in one trial (None fields: no candidate was found)."""
    return {
        "center_rc": None if center_rc is None else [int(center_rc[0]), int(center_rc[1])],
        "angle_rad": None if angle is None else float(angle),
        "depth_m": None if depth is None else float(depth),
        "predicted_quality": None if predicted is None else float(predicted),
        "planning_time_s": float(seconds),
        "success": bool(success),
        "collision_free": bool(collision_free),
        "robust_ferrari_canny": float(robust),
    }
