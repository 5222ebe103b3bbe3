"""Depth noise and symmetrisation: the training-time augmentation cost per batch of 32 × 32 grasp images.

One batch of 10,000 float32 images (0.6-0.75 m, a fifth of the pixels missing) with the Dex-Net defaults
(gp_rate 0.5): ``apply_noise`` with the trainer's bicubic grid and with the exact squared-exponential GP, and
``symmetrize`` with one companion mask. The first call of each kind builds and caches its weight matrices.
"""

from __future__ import annotations

import numpy as np
from common import best_of, emit

from factory.core.spec import NoiseSpec
from workers.images.noise import apply_noise, symmetrize

BATCH = 10_000
SIZE = 32
SEED = 20170712


def main() -> None:
    rng = np.random.default_rng(SEED)
    depth = rng.uniform(0.6, 0.75, size=(BATCH, SIZE, SIZE)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    shape = {"batch": BATCH, "size_px": SIZE}
    for kind in ("grid", "kernel"):
        spec = NoiseSpec(gp_kind=kind)
        apply_noise(depth, spec, rng)  # warm the factor cache
        t = best_of(lambda spec=spec: apply_noise(depth, spec, rng))
        emit("noise", f"apply_noise_{kind}", BATCH / t, "images/s", gp_rate=spec.gp_rate, **shape)
    mask = depth > 0
    t = best_of(lambda: symmetrize(depth, rng, mask))
    emit("noise", "symmetrize_with_mask", BATCH / t, "images/s", **shape)


if __name__ == "__main__":
    main()
