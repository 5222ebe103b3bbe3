"""Training-time augmentation of grasp-image batches: Dex-Net's noise, then the image symmetries.

Order (gqcnn ``_distort``, facts §6.3): multiplicative Gamma noise, correlated noise with p = ``gp_rate``
(:func:`workers.images.noise.apply_noise`), then a random symmetry of each image. Normalisation follows inside the model
(:class:`workers.learning.gqcnn.GQCNN`), with statistics of the clean training images.

Symmetries (``symmetry``):

``"gqcnn"`` (default; gqcnn ``symmetrize: 1``, its 2017 ``deep_optimizer`` and HEAD ``trainer_tf``)
    three fair coin flips, rotate 180°, fliplr, flipud (:func:`workers.images.noise.symmetrize`): 4 symmetries, each
    1/4, all keeping the jaw axis on the centre row, so the image still shows the grasp its label is of.
``"d4"`` (the seed overview: "rotation (multiples of 90°), horizontal/vertical flips"; not label-preserving)
    each image gets one of the 8 symmetries of the square, uniformly: a rotation by k·90°, k ~ U{0..3}, then a
    left-right flip with p = 0.5 (the other flips and rotations are compositions of these). A 90° turn puts the jaw
    axis on the image's column: the image then shows the perpendicular grasp, whose label may differ (across a
    box's long side instead of its short one), under the original label.
``"none"``

The gripper depth is unchanged by every symmetry (gqcnn, ``legacy_parallel_jaw``).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from factory.core.spec import NoiseSpec
from workers.images.noise import apply_noise, symmetrize

Symmetry = Literal["d4", "gqcnn", "none"]
SYMMETRIES = ("d4", "gqcnn", "none")


def dihedral(images: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Apply a uniformly drawn symmetry of the square to each image.

    Parameters
    ----------
    images : (N, H, H, ...) any dtype
        Square images; axes 1 and 2 are rows and columns.
    rng : numpy.random.Generator
        Draws N integers k in {0, 1, 2, 3} (quarter turns, counter-clockwise as ``np.rot90``), then N uniforms (a
        left-right flip after the turn when < 0.5).

    Returns
    -------
    transformed : same shape and dtype as ``images``, a new array
    """
    if images.ndim < 3 or images.shape[1] != images.shape[2]:
        raise ValueError(f"images must be (N, H, H, ...) with square images, got shape {images.shape}")
    turns = rng.integers(0, 4, size=len(images))
    flip = rng.random(len(images)) < 0.5
    out = images.copy()
    for k in (1, 2, 3):
        sel = np.flatnonzero(turns == k)
        out[sel] = np.rot90(out[sel], k, axes=(1, 2))
    out[flip] = out[flip, :, ::-1]
    return out


class Augmentation:
    """A picklable batch transform for :class:`factory.datasets.reader.GraspDataset`: noise, then a symmetry.

    Every draw of batch ``key`` = (epoch, rank, batch number) comes from ``numpy.random.default_rng([seed, *key])``,
    so a batch is augmented the same way in any process and on every resume.

    Parameters
    ----------
    noise : NoiseSpec or None
        The observation noise to add (None: none).
    symmetry : "d4", "gqcnn" or "none"
        See the module docstring.
    seed : int
        Training seed (>= 0).
    """

    def __init__(self, noise: NoiseSpec | None, symmetry: Symmetry, seed: int) -> None:
        if symmetry not in SYMMETRIES:
            raise ValueError(f"symmetry must be one of {SYMMETRIES}, not {symmetry!r}")
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        self.noise, self.symmetry, self.seed = noise, symmetry, int(seed)

    def __call__(self, batch: dict[str, np.ndarray], key: tuple[int, int, int]) -> dict[str, np.ndarray]:
        """``batch["image"]`` (B, 1, H, W) float32 depth, metres, augmented; the other arrays unchanged."""
        rng = np.random.default_rng([self.seed, *(int(k) for k in key)])
        images = batch["image"][:, 0]  # (B, H, W)
        if self.noise is not None:
            images = apply_noise(images, self.noise, rng)
        if self.symmetry == "d4":
            images = dihedral(images, rng)
        elif self.symmetry == "gqcnn":
            (images,) = symmetrize(images, rng)
        out = dict(batch)
        out["image"] = np.ascontiguousarray(images[:, None])
        return out
