"""Dex-Net depth-image noise and symmetry augmentation, batched over images.

The observation model is y = α·ŷ + ε (RSS §IV-A1): one multiplicative Gamma factor α per image and additive,
spatially correlated Gaussian noise ε on the object and table pixels (depth > 0). The trainer (gqcnn ``_distort``,
facts §4 and §6.3) applies, per image and in this order:

1. :func:`multiplicative_gamma`;
2. :func:`correlated_noise`, with probability ``gp_rate``;
3. :func:`symmetrize`, the random 180° rotation and flips;
4. normalisation, ``(x − mean) / std`` with statistics of the clean images (not here).

:func:`apply_noise` is steps 1 and 2. Dex-Net stored clean renders and drew fresh noise every time an image was used
for training, so the factory stores clean images unless ``NoiseSpec.at_generation`` asks otherwise.

Images are ``(N, H, W)`` or ``(N, H, W, 1)`` floating-point depth in metres; every function returns new arrays of the
input's shape and dtype and leaves its input untouched. Each random draw comes from the ``rng`` argument, in an order
fixed per function and stated in its docstring. Draws are made per batch (all coin flips, then all fields), so the
noise an image receives depends on its position in the batch and on the batch's other images: the same seed and the
same batch give identical output, but splitting a batch differently gives different, equally distributed, noise.
"""

from __future__ import annotations

import functools

import numpy as np

from factory.core.spec import NoiseSpec

# Keys' cubic-convolution parameter; PIL's BICUBIC filter (and so scipy.misc.imresize 'bicubic') uses a = -0.5.
_KEYS_A = -0.5
# Added to the unit-variance squared-exponential correlation matrix before its Cholesky factorisation: its smallest
# eigenvalue is 4.5e-4 for ℓ = √2 px on 32 pixels but falls below round-off from ℓ ≈ 3 px on, where the matrix is
# numerically singular. 1e-8 keeps the factorisation stable for any bandwidth and adds white noise of only 1e-4 σ.
_SE_JITTER = 1e-8


def multiplicative_gamma(depth: np.ndarray, spec: NoiseSpec, rng: np.random.Generator) -> np.ndarray:
    """Multiply each image by its own factor α ~ Gamma(shape, scale).

    With the Dex-Net values (shape 1000, scale 0.001) α has mean 1 and standard deviation √1000 · 0.001 ≈ 0.0316, a
    depth-proportional error of about 3 % (one standard deviation). Zero (missing) pixels stay zero.

    Parameters
    ----------
    depth : (N, H, W) or (N, H, W, 1) float
        Depth images, metres.
    spec : NoiseSpec
        Uses ``gamma_shape`` and ``gamma_scale``.
    rng : numpy.random.Generator
        Draws N Gamma variates, one per image in batch order.

    Returns
    -------
    noisy : same shape and dtype as ``depth``
        ``α_i · depth_i``, metres.
    """
    _check_depth(depth)
    alpha = rng.gamma(spec.gamma_shape, spec.gamma_scale, size=len(depth))
    # Cast α first so float32 images stay float32 (a float64 factor would promote the whole batch).
    return depth * alpha.astype(depth.dtype).reshape((-1,) + (1,) * (depth.ndim - 1))


def correlated_noise(depth: np.ndarray, spec: NoiseSpec, rng: np.random.Generator) -> np.ndarray:
    """Add spatially correlated Gaussian noise to a random subset of the images, on pixels with depth > 0 only.

    Each image is chosen independently with probability ``gp_rate``. Its noise field, in metres, is one of:

    ``gp_kind == "grid"`` (the trainer's approximation, GQ-2017 ``deep_optimizer.py``): an (H/s) × (W/s) grid of
        i.i.d. N(0, gp_sigma_m²) values, s = ``gp_scaling_factor``, upsampled ×s to H × W as
        ``scipy.misc.imresize(grid, s, 'bicubic', mode='F')`` did, i.e. PIL's BICUBIC resize of a float image: Keys
        cubic convolution (a = −0.5), pixel centres aligned (output pixel i sits at input coordinate (i + ½)/s − ½),
        and at the border the taps that fall outside the grid are dropped and the rest renormalised to sum 1 (no
        padding). The field is Wy G Wxᵀ with fixed (H × H/s) and (W × W/s) weight matrices, so each pixel's standard
        deviation is gp_sigma_m · ‖Wy[a]‖ · ‖Wx[b]‖: for s = 4, 0.69 to 0.94 gp_sigma_m more than 4 px from the
        border (no output pixel lands on a grid point, so nowhere exactly gp_sigma_m), and 0.59 to 1.25 gp_sigma_m
        within 4 px of it, the maximum at the corners, where the renormalised weights overshoot. gqcnn HEAD replaced
        imresize with skimage ``resize(order=3, mode='constant')``, a cubic B-spline with zero padding (as
        ``scipy.ndimage.zoom(order=3, grid_mode=True, mode='grid-constant')``) whose std falls to 0.59 gp_sigma_m at
        the corners instead of rising; that variant is not reproduced.

    ``gp_kind == "kernel"`` (the paper's model, SUP §I): a zero-mean Gaussian process on the H × W pixel grid with
        covariance gp_sigma_m² · exp(−d² / (2ℓ²)), d the distance in pixels and ℓ = ``gp_bandwidth_px``, sampled
        exactly. The kernel is separable, K = Kx ⊗ Ky, so the field is gp_sigma_m · Ly Z Lxᵀ with Z an H × W
        standard-normal matrix and Ly, Lx the Cholesky factors of the 1-D correlation matrices (jitter 1e-8), computed
        once per (size, ℓ) and cached.

    Parameters
    ----------
    depth : (N, H, W) or (N, H, W, 1) float
        Depth images, metres; pixels ≤ 0 are treated as missing and left unchanged.
    spec : NoiseSpec
        Uses ``gp_rate``, ``gp_sigma_m``, ``gp_kind`` and ``gp_scaling_factor`` (grid, which must divide H and W) or
        ``gp_bandwidth_px`` (kernel).
    rng : numpy.random.Generator
        Draws N uniforms (the coin flips, in batch order), then the standard normals of the chosen images' fields,
        image after image in batch order, each row-major: (H/s)·(W/s) per image for grid, H·W for kernel.

    Returns
    -------
    noisy : same shape and dtype as ``depth``
        Depth with the noise added, metres. The noise is computed in float64 and rounded once to the input dtype.
    """
    _check_depth(depth)
    noisy = depth.copy()
    chosen = np.flatnonzero(rng.random(len(depth)) < spec.gp_rate)
    if chosen.size == 0:
        return noisy
    height, width = depth.shape[1:3]
    field = _noise_fields(chosen.size, height, width, spec, rng)
    images = noisy[..., 0] if noisy.ndim == 4 else noisy  # a view: writes below land in `noisy`
    picked = images[chosen]
    images[chosen] = np.where(picked > 0, picked + field, picked)
    return noisy


def apply_noise(depth: np.ndarray, spec: NoiseSpec, rng: np.random.Generator) -> np.ndarray:
    """The Dex-Net observation noise y = α·ŷ + ε: :func:`multiplicative_gamma`, then :func:`correlated_noise`.

    This is the trainer's order (gqcnn ``_distort``). The trainer then applies :func:`symmetrize` (separate here
    because it must also move companion arrays) and last normalises by the clean-image mean and std. Dex-Net stored
    clean images and drew this noise at training time, fresh for every batch; call it at generation only when
    ``spec.at_generation`` is set.

    Parameters
    ----------
    depth : (N, H, W) or (N, H, W, 1) float
        Clean depth images, metres.
    spec : NoiseSpec
        The noise parameters.
    rng : numpy.random.Generator
        Draws the N Gamma factors, then the draws of :func:`correlated_noise`.

    Returns
    -------
    noisy : same shape and dtype as ``depth``
        Noisy depth images, metres.
    """
    return correlated_noise(multiplicative_gamma(depth, spec, rng), spec, rng)


def symmetry_flips(count: int, rng: np.random.Generator) -> np.ndarray:
    """Draw the trainer's three independent fair coin flips per image (``symmetrize: 1``).

    Parameters
    ----------
    count : int
        Number of images N.
    rng : numpy.random.Generator
        Draws an (N, 3) block of uniforms, row-major (image after image).

    Returns
    -------
    flips : (N, 3) bool
        Columns: rotate 180° about the image centre, fliplr (reverse W), flipud (reverse H); each True with p = 0.5.
    """
    return rng.random((count, 3)) < 0.5


def apply_symmetry(flips: np.ndarray, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """Apply per-image flips from :func:`symmetry_flips` to image-aligned arrays.

    The three operations commute and the 180° rotation about the pixel-grid centre ((H − 1)/2, (W − 1)/2, as gqcnn's
    ``im_center``) equals fliplr∘flipud, so each image undergoes one of four transforms: identity, fliplr, flipud or
    rotation, each with probability 1/4.

    Parameters
    ----------
    flips : (N, 3) bool
        Rotate 180°, fliplr, flipud per image.
    *arrays : (N, H, W, ...) any dtype
        Arrays whose axes 1 and 2 are image rows and columns: depth images, masks, ...

    Returns
    -------
    transformed : tuple of arrays
        One new array per input, same shape and dtype, image i transformed by flips[i].
    """
    flips = np.asarray(flips, dtype=bool)
    if flips.ndim != 2 or flips.shape[1] != 3:
        raise ValueError(f"flips must be (N, 3) bool, got shape {flips.shape}")
    rotate, lr, ud = flips.T
    reverse_w = np.flatnonzero(rotate ^ lr)
    reverse_h = np.flatnonzero(rotate ^ ud)
    out = []
    for array in arrays:
        if array.ndim < 3 or len(array) != len(flips):
            raise ValueError(f"arrays must be (N, H, W, ...) with N = {len(flips)}, got shape {array.shape}")
        result = array.copy()
        result[reverse_w] = result[reverse_w, :, ::-1]
        result[reverse_h] = result[reverse_h, ::-1]
        out.append(result)
    return tuple(out)


def symmetrize(images: np.ndarray, rng: np.random.Generator, *companions: np.ndarray) -> tuple[np.ndarray, ...]:
    """Randomly rotate images by 180° and flip them left-right and up-down, each with p = 0.5, independently.

    The same transform is applied to every companion array (masks, other channels), image by image. The trainer
    left the Dex-Net 2.0 pose input (gripper depth) unchanged under all three.

    Parameters
    ----------
    images : (N, H, W, ...) any dtype
        Images; axes 1 and 2 are rows and columns.
    rng : numpy.random.Generator
        Draws the flips of :func:`symmetry_flips` for N images.
    *companions : (N, H, W, ...) any dtype
        Arrays transformed like ``images``; their first three dimensions must equal those of ``images``.

    Returns
    -------
    transformed : tuple of arrays
        ``(images, *companions)`` transformed, each a new array of its input's shape and dtype.
    """
    for companion in companions:
        if companion.shape[:3] != images.shape[:3]:
            raise ValueError(
                f"companion arrays must share the images' (N, H, W) {images.shape[:3]}, got {companion.shape}"
            )
    return apply_symmetry(symmetry_flips(len(images), rng), images, *companions)


# -- noise fields -----------------------------------------------------------------------------------------------


def _check_depth(depth: np.ndarray) -> None:
    if not (isinstance(depth, np.ndarray) and np.issubdtype(depth.dtype, np.floating)):
        raise TypeError(f"depth must be a floating-point numpy array, got {type(depth).__name__} {depth.dtype!r}")
    if not (depth.ndim == 3 or (depth.ndim == 4 and depth.shape[3] == 1)):
        raise ValueError(f"depth must be (N, H, W) or (N, H, W, 1), got shape {depth.shape}")


def _noise_fields(count: int, height: int, width: int, spec: NoiseSpec, rng: np.random.Generator) -> np.ndarray:
    """``count`` noise fields of shape (height, width), float64 metres, drawn as :func:`correlated_noise` states."""
    if spec.gp_kind == "grid":
        s = spec.gp_scaling_factor
        if height % s or width % s:
            raise ValueError(f"gp_scaling_factor {s} must divide the image size {height} × {width}")
        grid = rng.standard_normal((count, height // s, width // s))
        left, right = _bicubic_upsampling(height // s, s), _bicubic_upsampling(width // s, s)
    else:
        grid = rng.standard_normal((count, height, width))
        left, right = _se_cholesky(height, spec.gp_bandwidth_px), _se_cholesky(width, spec.gp_bandwidth_px)
    return spec.gp_sigma_m * _separable(grid, left, right)


def _separable(stack: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``left @ stack[i] @ right.T`` for every i: (M, h, w) with (H, h) and (W, w) gives (M, H, W).

    Written as two tensordots so each side is a single large matrix product rather than M small ones.
    """
    columns = np.tensordot(stack, right, axes=(2, 1))  # (M, h, W)
    return np.tensordot(left, columns, axes=(1, 1)).transpose(1, 0, 2)  # (H, M, W) -> (M, H, W)


def _keys_cubic(x: np.ndarray) -> np.ndarray:
    """Keys' cubic-convolution kernel with a = −0.5; support (−2, 2), interpolating (1 at 0, 0 at ±1, ±2)."""
    x = np.abs(x)
    a = _KEYS_A
    near = ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    far = ((x - 5.0) * x + 8.0) * x * a - 4.0 * a
    return np.where(x < 1.0, near, np.where(x < 2.0, far, 0.0))


@functools.lru_cache(maxsize=32)
def _bicubic_upsampling(size: int, factor: int) -> np.ndarray:
    """The (size·factor, size) matrix of PIL's BICUBIC upsampling along one axis, read-only.

    Output pixel i samples the input at (i + ½)/factor − ½ (pixel centres aligned); input taps beyond the edge are
    dropped and each row renormalised to sum 1, as PIL's resampling does.
    """
    centres = (np.arange(size * factor) + 0.5) / factor  # in input pixel units, input pixel j spanning [j, j + 1)
    weights = _keys_cubic(np.arange(size) + 0.5 - centres[:, None])
    weights /= weights.sum(axis=1, keepdims=True)
    weights.setflags(write=False)
    return weights


@functools.lru_cache(maxsize=32)
def _se_cholesky(size: int, bandwidth_px: float) -> np.ndarray:
    """Lower Cholesky factor L of the (size, size) correlation exp(−d²/(2ℓ²)) + jitter·I: L Lᵀ ≈ it. Read-only."""
    offsets = np.arange(size, dtype=np.float64)
    distance = (offsets[:, None] - offsets[None, :]) / bandwidth_px
    factor = np.linalg.cholesky(np.exp(-0.5 * distance**2) + _SE_JITTER * np.eye(size))
    factor.setflags(write=False)
    return factor
