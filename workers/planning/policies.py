"""Grasping policies over a grasp-quality function: Dex-Net 2.0's greedy policy and the cross-entropy method.

- Greedy (RSS §V; dexnet2-facts.md §6.5): sample O(400) antipodal candidates in the image, score them all with the
  GQ-CNN in batches, execute the best.
- Cross-entropy method (``GQ:gqcnn/grasping/policy/policy.py`` ``CrossEntropyRobustGraspingPolicy``, replication
  yaml; Dex-Net 2.1's defaults): score ``num_seed_samples`` (250) candidates; ``num_iters`` (3) times, fit a Gaussian
  mixture to the best ``gmm_refit_p`` (25 %) of the last scored set and score ``num_gmm_samples`` (50) grasps drawn
  from it (only draws on the object's mask, drawing again up to ``max_resamples_per_iteration`` (100) draws, as
  gqcnn keeps only those in the segmask); execute the best of the last set, as gqcnn does. The mixture has
  ceil(0.4 · elites) components, uniform initial weights and ``reg_covar`` 0.01, and is fit on z-scored grasp
  vectors. A grasp's vector is gqcnn's
  ``Grasp2D.feature_vec``: the two jaw endpoints (centre ∓ half the opening in pixels along the axis, (u, v) each)
  and the depth, so the mixture never has to average angles across the 0/2π seam.

Everything here is plain numpy and torch; the quality function is any callable from candidates to (n,) scores.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from sklearn.mixture import GaussianMixture

from factory.core.spec import PatchSpec
from workers.learning.gqcnn import GQCNN, robust_probability
from workers.learning.precision import use_bf16
from workers.planning.candidates import candidate_inputs
from workers.planning.image_sampler import ImageGraspCandidates

# Quality of the candidates of one image: (center_rc (n, 2) int, angle (n,), depth (n,)) → (n,) float64.
QualityFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class CEMParams:
    """The cross-entropy policy's settings (module docstring; gqcnn replication yaml / Dex-Net 2.1)."""

    num_seed_samples: int = 250
    num_gmm_samples: int = 50
    num_iters: int = 3
    gmm_refit_p: float = 0.25
    gmm_component_frac: float = 0.4
    gmm_reg_covar: float = 0.01
    max_resamples_per_iteration: int = 100


@dataclass(frozen=True)
class CEMResult:
    """best : (d,) the chosen vector; score : its quality; evaluated : how many vectors were scored in all."""

    best: np.ndarray
    score: float
    evaluated: int


class GQCNNQuality:
    """The GQ-CNN as a quality function over the candidates of one depth image, batched on ``device``.

    ``model`` is a :class:`workers.learning.gqcnn.GQCNN` in eval mode (weights and normalisation); it is not
    modified. With ``bf16`` (None: auto, :func:`workers.learning.precision.use_bf16`: bf16 on CUDA and on a CPU
    with native bf16) the scorer runs a copy whose layers are bf16 and channels-last (:meth:`GQCNN.cast_layers`,
    converted once here, no autocast), the normalisation still float32; otherwise the model itself in float32
    (the default on other CPUs: the scores of ``factory evaluate``). ``batch_size`` None: 64 on the CPU, where a
    batch's activations stay in cache and so run faster than bigger batches, 512 on a GPU
    (``bench/bench_planning.py`` measures both precisions and how far bf16 moves p(robust)).
    """

    def __init__(
        self,
        model: GQCNN,
        device: torch.device,
        patch: PatchSpec,
        batch_size: int | None = None,
        bf16: bool | None = None,
    ) -> None:
        self.device, self.patch = device, patch
        self.batch_size = int(batch_size) if batch_size is not None else (512 if device.type == "cuda" else 64)
        self.bf16 = use_bf16(bf16, device)
        if self.bf16:
            layers = copy.deepcopy(model).cast_layers(torch.bfloat16)
            # torch's stubs lack Module.to's memory_format keyword (the training loop has the same ignore).
            self.model = layers.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        else:
            self.model = model
        self.depth: np.ndarray | None = None

    def set_image(self, depth: np.ndarray) -> None:
        """The (H, W) depth image, metres, whose candidates the next calls score."""
        self.depth = np.asarray(depth, dtype=np.float32)

    def __call__(self, center_rc: np.ndarray, angle: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(n,) float64 p(robust) of candidates of the current image (see :data:`QualityFn`)."""
        if self.depth is None:
            raise RuntimeError("set_image() first")
        if not len(depth):
            return np.zeros(0)
        images, poses = candidate_inputs(self.depth, center_rc, angle, depth, self.patch)
        out = []
        with torch.inference_mode():
            for start in range(0, len(poses), self.batch_size):
                image = torch.from_numpy(images[start : start + self.batch_size]).to(self.device)
                if self.bf16:
                    image = image.contiguous(memory_format=torch.channels_last)
                pose = torch.from_numpy(poses[start : start + self.batch_size]).to(self.device)
                out.append(robust_probability(self.model(image, pose)))
        return np.concatenate(out)


def greedy(quality: np.ndarray) -> int:
    """Index of the highest quality (n,), the first of ties; −1 when there is no candidate."""
    return int(np.argmax(quality)) if len(quality) else -1


def cross_entropy_method(
    seeds: np.ndarray,
    score: Callable[[np.ndarray], np.ndarray],
    params: CEMParams,
    rng: np.random.Generator,
    valid: Callable[[np.ndarray], np.ndarray] | None = None,
) -> CEMResult:
    """Maximise ``score`` by the cross-entropy method from ``seeds`` (module docstring).

    Parameters
    ----------
    seeds : (n, d) float, the initial vectors (the first ``num_seed_samples`` are used).
    score : maps (m, d) vectors to (m,) qualities; −inf marks a vector that is no valid grasp (chosen last).
    rng : seeds the mixture's k-means initialisation and its draws, one integer per fit and per round of draws.
    valid : maps (m, d) vectors to (m,) bool, the grasps a draw may yield (in the image, on the object's mask).
        As gqcnn, an iteration draws ``num_gmm_samples`` at a time and keeps the valid ones until it has
        ``num_gmm_samples`` of them or has made ``max_resamples_per_iteration`` draws. None: every draw is kept.

    A mixture is fitted to at least two elites (sklearn's needs two samples): with fewer than two seeds of finite
    score there is nothing to refine, and the best seed is the answer; an iteration that draws no valid grasp keeps
    the previous set.
    """
    current = np.asarray(seeds, dtype=np.float64)[: params.num_seed_samples]
    if not len(current):
        raise ValueError("the cross-entropy method needs at least one seed vector")
    values = score(current)
    evaluated = len(current)
    for _ in range(params.num_iters):
        finite = int(np.isfinite(values).sum())
        if finite < 2:
            break
        n_elite = min(max(int(math.ceil(params.gmm_refit_p * len(current))), 2), finite)
        elite = current[np.argsort(-values, kind="stable")[:n_elite]]
        mean, std = elite.mean(axis=0), elite.std(axis=0)
        std = np.where(std > 0, std, 1.0)
        components = min(max(int(math.ceil(params.gmm_component_frac * n_elite)), 1), n_elite)
        gmm = GaussianMixture(
            n_components=components,
            weights_init=np.full(components, 1.0 / components),
            reg_covar=params.gmm_reg_covar,
            random_state=int(rng.integers(2**31 - 1)),
        )
        gmm.fit((elite - mean) / std)
        drawn = _valid_draws(gmm, params, mean, std, valid, rng)
        if not len(drawn):
            break
        current, values = drawn, score(drawn)
        evaluated += len(drawn)
    best = greedy(values)
    return CEMResult(best=current[best], score=float(values[best]), evaluated=evaluated)


def _valid_draws(
    gmm: GaussianMixture,
    params: CEMParams,
    mean: np.ndarray,
    std: np.ndarray,
    valid: Callable[[np.ndarray], np.ndarray] | None,
    rng: np.random.Generator,
) -> np.ndarray:
    """The valid vectors of rounds of ``num_gmm_samples`` draws from ``gmm`` (fitted on z-scores: mean and std undo
    them), in draw order, until there are ``num_gmm_samples`` or ``max_resamples_per_iteration`` draws were made
    (gqcnn's CrossEntropyRobustGraspingPolicy). The first round draws with the fit's own seed; each further round
    with a new one from ``rng`` (sklearn's sample repeats itself for a fixed random_state)."""
    count = params.num_gmm_samples
    draws = gmm.sample(count)[0] * std + mean
    if valid is None:
        return draws
    kept, tries = [draws[valid(draws)]], count
    while sum(map(len, kept)) < count and tries < params.max_resamples_per_iteration:
        gmm.random_state = int(rng.integers(2**31 - 1))
        draws = gmm.sample(count)[0] * std + mean
        kept.append(draws[valid(draws)])
        tries += count
    return np.concatenate(kept)


def grasp_vectors(center_rc: np.ndarray, angle: np.ndarray, depth: np.ndarray, fx: float, width_m: float) -> np.ndarray:
    """(n, 5) gqcnn feature vectors [u1, v1, u2, v2, depth]: jaw endpoints at the opening in pixels (fx·width/depth).

    center_rc (n, 2) pixels (row, column); angle (n,) radians; depth (n,) metres; fx pixels; width_m metres.
    """
    c = np.asarray(center_rc, dtype=np.float64)
    half = 0.5 * fx * width_m / np.asarray(depth, dtype=np.float64)
    axis = np.stack([np.cos(angle), np.sin(angle)], axis=1) * half[:, None]  # (u, v)
    uv = c[:, ::-1]
    return np.concatenate([uv - axis, uv + axis, np.asarray(depth, dtype=np.float64)[:, None]], axis=1)


def from_grasp_vectors(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`grasp_vectors`: centres (n, 2) float (row, column), angles (n,) in [0, 2π), depths (n,)."""
    v = np.asarray(vectors, dtype=np.float64)
    p1, p2 = v[:, 0:2], v[:, 2:4]
    center_uv = (p1 + p2) / 2.0
    d = p2 - p1
    return center_uv[:, ::-1], np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi), v[:, 4]


@dataclass(frozen=True)
class PlannedGrasp:
    """A policy's choice in one image.

    center_rc : (2,) int64 (row, column); angle : radians; depth : metres; quality : the quality function's score;
    index : its row in the candidates (−1 for a CEM grasp, which is drawn from the mixture); evaluated : grasps scored.
    """

    center_rc: np.ndarray
    angle: float
    depth: float
    quality: float
    index: int
    evaluated: int


def plan_greedy(candidates: ImageGraspCandidates, quality: np.ndarray) -> PlannedGrasp | None:
    """The greedy policy's choice among scored ``candidates`` ((n,) ``quality``); None without candidates."""
    i = greedy(quality)
    if i < 0:
        return None
    c = candidates
    return PlannedGrasp(c.center_rc[i], float(c.angle[i]), float(c.depth[i]), float(quality[i]), i, len(c))


def plan_cem(
    candidates: ImageGraspCandidates,
    quality_fn: QualityFn,
    image_shape: tuple[int, int],
    fx: float,
    width_m: float,
    params: CEMParams,
    rng: np.random.Generator,
    segmask: np.ndarray | None = None,
) -> PlannedGrasp | None:
    """The cross-entropy policy from ``candidates`` (its first ``num_seed_samples`` are the seeds).

    Mixture draws are rounded to whole pixels (grasp images are cut at integer centres, as in generation); a draw
    counts only when its centre falls inside the (H, W) ``image_shape``, on ``segmask`` ((H, W) bool: the object's
    pixels) when given, and its depth is positive; others are drawn again (:func:`cross_entropy_method`). The seeds
    are scored as they are (the sampler made them; gqcnn masks only the mixture's draws), −inf outside the image.
    """
    if not len(candidates):
        return None
    h, w = image_shape
    mask = None if segmask is None else np.asarray(segmask, dtype=bool)
    if mask is not None and mask.shape != (h, w):
        raise ValueError(f"segmask is {mask.shape}, the image {(h, w)}")

    def pixels(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        center, angle, depth = from_grasp_vectors(vectors)
        rc = np.rint(center).astype(np.int64)
        ok = (rc[:, 0] >= 0) & (rc[:, 0] < h) & (rc[:, 1] >= 0) & (rc[:, 1] < w) & (depth > 0)
        return rc, angle, depth, ok

    def valid(vectors: np.ndarray) -> np.ndarray:
        rc, _, _, ok = pixels(vectors)
        if mask is not None:
            ok[ok] = mask[rc[ok, 0], rc[ok, 1]]
        return ok

    def score(vectors: np.ndarray) -> np.ndarray:
        rc, angle, depth, ok = pixels(vectors)
        out = np.full(len(vectors), -np.inf)
        out[ok] = quality_fn(rc[ok], angle[ok], depth[ok])
        return out

    seeds = grasp_vectors(candidates.center_rc, candidates.angle, candidates.depth, fx, width_m)
    result = cross_entropy_method(seeds, score, params, rng, valid)
    if not np.isfinite(result.score):
        return None
    center, angle, depth = from_grasp_vectors(result.best[None])
    return PlannedGrasp(
        np.rint(center[0]).astype(np.int64), float(angle[0]), float(depth[0]), result.score, -1, result.evaluated
    )
