"""Depth noise and symmetry augmentation (workers/images/noise.py), checked against the NoiseSpec parameters.

Statistical tolerances are five standard errors of the estimate for the sample size used, so with the fixed seeds the
tests are deterministic and a real deviation of that size would fail.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from PIL import Image

from factory.core.spec import NoiseSpec
from workers.images.noise import (
    apply_noise,
    apply_symmetry,
    correlated_noise,
    multiplicative_gamma,
    symmetrize,
    symmetry_flips,
)

Z = 5.0  # standard errors allowed


def _depth(n: int, h: int = 32, w: int = 32, dtype: type = np.float32, seed: int = 0) -> np.ndarray:
    """Plausible depth images, metres: 0.6-0.75 m with about 20 % missing (zero) pixels."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.6, 0.75, size=(n, h, w))
    depth[rng.random((n, h, w)) < 0.2] = 0.0
    return depth.astype(dtype)


def _pil_bicubic(grid: np.ndarray, factor: int) -> np.ndarray:
    """GQ-2017's scipy.misc.imresize(grid, factor, 'bicubic', mode='F'): PIL BICUBIC on a float image."""
    h, w = grid.shape
    image = Image.fromarray(grid.astype(np.float32), mode="F")
    return np.asarray(image.resize((w * factor, h * factor), Image.Resampling.BICUBIC), dtype=np.float64)


# -- multiplicative Gamma --------------------------------------------------------------------------------------


@pytest.mark.parametrize(("shape", "scale"), [(1000.0, 0.001), (100.0, 0.02)])
def test_gamma_factor_matches_its_distribution(shape: float, scale: float) -> None:
    n = 20_000
    spec = NoiseSpec(gamma_shape=shape, gamma_scale=scale)
    depth = np.full((n, 2, 3), 0.7, dtype=np.float64)
    ratio = multiplicative_gamma(depth, spec, np.random.default_rng(1)) / 0.7
    # One factor per image, shared by every pixel.
    np.testing.assert_allclose(ratio, ratio[:, :1, :1] * np.ones_like(ratio), rtol=1e-12)
    alpha = ratio[:, 0, 0]
    mean, std = shape * scale, math.sqrt(shape) * scale
    # SE of the sample std: σ·sqrt(1/(2n) + excess kurtosis/(4n)), Gamma excess kurtosis 6/shape.
    std_se = std * math.sqrt(1 / (2 * n) + 6 / shape / (4 * n))
    assert abs(alpha.mean() - mean) < Z * std / math.sqrt(n)
    assert abs(alpha.std(ddof=1) - std) < Z * std_se


def test_default_gamma_is_mean_one_std_0_0316() -> None:
    spec = NoiseSpec()
    assert spec.gamma_shape * spec.gamma_scale == pytest.approx(1.0)
    assert math.sqrt(spec.gamma_shape) * spec.gamma_scale == pytest.approx(0.0316, abs=1e-4)


# -- correlated noise ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["grid", "kernel"])
def test_zero_pixels_stay_zero_and_others_get_noise(kind: str) -> None:
    depth = _depth(200)
    spec = NoiseSpec(gp_kind=kind, gp_rate=1.0)
    for noisy in (
        correlated_noise(depth, spec, np.random.default_rng(2)),
        apply_noise(depth, spec, np.random.default_rng(2)),
    ):
        assert np.all(noisy[depth == 0] == 0)
        # float32 rounding can swallow a noise value below half an ulp (3e-8 m): allow a handful of such pixels.
        assert np.mean(noisy[depth > 0] != depth[depth > 0]) > 0.999


@pytest.mark.parametrize("rate", [0.5, 0.2])
def test_fraction_of_images_with_correlated_noise_is_gp_rate(rate: float) -> None:
    n = 20_000
    depth = np.full((n, 4, 4), 0.7, dtype=np.float64)
    noisy = correlated_noise(depth, NoiseSpec(gp_rate=rate), np.random.default_rng(3))
    changed = np.any(noisy != depth, axis=(1, 2))
    assert abs(changed.mean() - rate) < Z * math.sqrt(rate * (1 - rate) / n)


@pytest.mark.parametrize(("rate", "expected"), [(0.0, False), (1.0, True)])
def test_gp_rate_zero_and_one(rate: float, expected: bool) -> None:
    depth = np.full((50, 8, 8), 0.7, dtype=np.float32)
    noisy = correlated_noise(depth, NoiseSpec(gp_rate=rate), np.random.default_rng(4))
    assert np.all(np.any(noisy != depth, axis=(1, 2)) == expected)


def test_grid_field_is_pil_bicubic_of_the_documented_draws() -> None:
    """Draw order: N coin flips, then one (H/s, W/s) standard-normal grid per chosen image; ×s upsampling as PIL."""
    n, seed = 40, 5
    spec = NoiseSpec(gp_rate=0.5)
    depth = np.ones((n, 32, 32))
    field = correlated_noise(depth, spec, np.random.default_rng(seed)) - depth
    rng = np.random.default_rng(seed)
    chosen = np.flatnonzero(rng.random(n) < spec.gp_rate)
    grids = spec.gp_sigma_m * rng.standard_normal((chosen.size, 8, 8))
    expected = np.zeros_like(field)
    expected[chosen] = [_pil_bicubic(g, spec.gp_scaling_factor) for g in grids]
    # PIL rounds its intermediate to float32: agreement to float32 precision of the 5 mm field.
    np.testing.assert_allclose(field, expected, rtol=0, atol=1e-6 * spec.gp_sigma_m)


def test_grid_noise_std_matches_bicubic_weights() -> None:
    """The field is linear in the i.i.d. grid, f(p) = Σ_k w_k(p) g_k, so Var f(p) = σ² Σ_k w_k(p)².

    The weights w_k(p) are PIL's own: the upsampled unit impulse at grid cell k, read at pixel p. No output pixel
    lands on a grid point (centres are aligned, (i + ½)/4 − ½ is never an integer), so the std is nowhere exactly σ.
    """
    n, sigma = 10_000, 0.005
    spec = NoiseSpec(gp_rate=1.0, gp_sigma_m=sigma)
    depth = np.ones((n, 32, 32))
    field = correlated_noise(depth, spec, np.random.default_rng(6)) - depth
    impulses = np.eye(64).reshape(64, 8, 8)
    weights = np.stack([_pil_bicubic(e, 4) for e in impulses])  # (64 grid cells, 32, 32)
    expected = sigma * np.sqrt((weights**2).sum(axis=0))
    assert expected.min() == pytest.approx(0.593 * sigma, abs=1e-3 * sigma)
    assert expected.max() == pytest.approx(1.249 * sigma, abs=1e-3 * sigma)
    measured = field.std(axis=0)
    # Per pixel the field is Gaussian: SE of the sample std is std / sqrt(2n).
    assert np.all(np.abs(measured - expected) < Z * expected / math.sqrt(2 * n))
    assert np.abs(field.mean(axis=0)).max() < Z * expected.max() / math.sqrt(n)


@pytest.mark.parametrize("bandwidth", [math.sqrt(2.0), 3.0])
def test_kernel_gp_std_and_correlation(bandwidth: float) -> None:
    n, sigma = 4000, 0.005
    spec = NoiseSpec(gp_kind="kernel", gp_rate=1.0, gp_sigma_m=sigma, gp_bandwidth_px=bandwidth)
    depth = np.ones((n, 32, 32))
    field = (correlated_noise(depth, spec, np.random.default_rng(7)) - depth) / sigma
    per_pixel = field.std(axis=0)
    assert np.all(np.abs(per_pixel - 1.0) < Z / math.sqrt(2 * n))
    # Pooled over all pairs the estimate is far tighter than per pixel: its SE is below 0.003 here.
    for dy, dx in [(0, 1), (0, 2), (1, 0), (2, 0), (1, 1)]:
        a = field[:, : 32 - dy, : 32 - dx]
        b = field[:, dy:, dx:]
        corr = np.mean(a * b)
        assert corr == pytest.approx(math.exp(-(dy**2 + dx**2) / (2 * bandwidth**2)), abs=0.015), (dy, dx)


def test_grid_size_must_be_divisible_by_scaling_factor() -> None:
    with pytest.raises(ValueError, match="gp_scaling_factor"):
        correlated_noise(np.ones((3, 30, 32)), NoiseSpec(gp_rate=1.0), np.random.default_rng(0))


# -- composition, reproducibility, shapes and dtypes ---------------------------------------------------------------


@pytest.mark.parametrize("kind", ["grid", "kernel"])
def test_apply_noise_is_gamma_then_correlated_and_reproducible(kind: str) -> None:
    depth = _depth(64)
    original = depth.copy()
    spec = NoiseSpec(gp_kind=kind)
    first = apply_noise(depth, spec, np.random.default_rng(8))
    again = apply_noise(depth, spec, np.random.default_rng(8))
    rng = np.random.default_rng(8)
    manual = correlated_noise(multiplicative_gamma(depth, spec, rng), spec, rng)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, manual)
    assert not np.array_equal(first, apply_noise(depth, spec, np.random.default_rng(9)))
    np.testing.assert_array_equal(depth, original)  # input untouched


@pytest.mark.parametrize("kind", ["grid", "kernel"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("channel", [False, True])
def test_shape_and_dtype_preserved(kind: str, dtype: type, channel: bool) -> None:
    depth = _depth(10, dtype=dtype)
    if channel:
        depth = depth[..., None]
    spec = NoiseSpec(gp_kind=kind, gp_rate=1.0)
    for fn in (multiplicative_gamma, correlated_noise, apply_noise):
        out = fn(depth, spec, np.random.default_rng(10))
        assert out.shape == depth.shape and out.dtype == depth.dtype


def test_channel_axis_gives_the_same_noise() -> None:
    depth = _depth(20)
    spec = NoiseSpec(gp_rate=1.0)
    flat = apply_noise(depth, spec, np.random.default_rng(11))
    channel = apply_noise(depth[..., None], spec, np.random.default_rng(11))
    np.testing.assert_array_equal(flat, channel[..., 0])


def test_invalid_depth_is_refused() -> None:
    spec = NoiseSpec()
    with pytest.raises(TypeError, match="floating"):
        apply_noise(np.ones((2, 32, 32), dtype=np.int32), spec, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"\(N, H, W\)"):
        apply_noise(np.ones((2, 32, 32, 3)), spec, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"\(N, H, W\)"):
        apply_noise(np.ones((32, 32)), spec, np.random.default_rng(0))


# -- symmetrize ----------------------------------------------------------------------------------------------------


def test_symmetry_flips_cover_all_eight_outcomes_uniformly() -> None:
    n = 8000
    flips = symmetry_flips(n, np.random.default_rng(12))
    assert flips.shape == (n, 3) and flips.dtype == bool
    codes = flips @ np.array([4, 2, 1])
    counts = np.bincount(codes, minlength=8)
    p = 1 / 8
    assert np.all(np.abs(counts / n - p) < Z * math.sqrt(p * (1 - p) / n))


@pytest.mark.parametrize("flips", list(itertools.product([False, True], repeat=3)))
def test_each_flip_combination_matches_the_trainer_sequence(flips: tuple[bool, bool, bool]) -> None:
    """The trainer rotates 180° about the pixel-grid centre, then fliplr, then flipud, each if its coin says so."""
    image = np.arange(5 * 7, dtype=np.float32).reshape(5, 7)  # not square, so row and column mix-ups show
    expected = image
    if flips[0]:
        expected = np.rot90(expected, 2)
    if flips[1]:
        expected = np.fliplr(expected)
    if flips[2]:
        expected = np.flipud(expected)
    (out,) = apply_symmetry(np.array([flips]), image[None])
    np.testing.assert_array_equal(out[0], expected)


def test_rotation_is_flipud_of_fliplr() -> None:
    image = np.random.default_rng(13).random((1, 6, 9))
    (rotated,) = apply_symmetry(np.array([[True, False, False]]), image)
    np.testing.assert_array_equal(rotated[0], np.flipud(np.fliplr(image[0])))
    (both_flips,) = apply_symmetry(np.array([[False, True, True]]), image)
    np.testing.assert_array_equal(both_flips, rotated)


def test_symmetrize_moves_companions_with_the_images() -> None:
    n = 300
    images = _depth(n, 6, 9)[..., None]
    masks = (images[..., 0] > 0).astype(np.uint8)
    labels = np.stack([images[..., 0] * k for k in range(3)], axis=-1).astype(np.float64)  # (N, H, W, 3)
    originals = [a.copy() for a in (images, masks, labels)]
    out_images, out_masks, out_labels = symmetrize(images, np.random.default_rng(14), masks, labels)
    for out, original in zip((out_images, out_masks, out_labels), originals, strict=True):
        assert out.shape == original.shape and out.dtype == original.dtype
    np.testing.assert_array_equal(out_masks, (out_images[..., 0] > 0).astype(np.uint8))
    np.testing.assert_array_equal(out_labels[..., 2], 2 * out_images[..., 0].astype(np.float64))
    for array, original in zip((images, masks, labels), originals, strict=True):
        np.testing.assert_array_equal(array, original)  # inputs untouched
    # All four distinct transforms occur: identity, fliplr, flipud and the rotation.
    seen = set()
    for before, after in zip(images[..., 0], out_images[..., 0], strict=True):
        for name, op in [("id", lambda a: a), ("lr", np.fliplr), ("ud", np.flipud), ("rot", lambda a: np.rot90(a, 2))]:
            if np.array_equal(op(before), after):
                seen.add(name)
                break
        else:
            pytest.fail("output is not one of the four symmetries of its input")
    assert seen == {"id", "lr", "ud", "rot"}


def test_symmetrize_is_reproducible_and_uses_symmetry_flips() -> None:
    images = _depth(50, 8, 8)
    (out,) = symmetrize(images, np.random.default_rng(15))
    (expected,) = apply_symmetry(symmetry_flips(50, np.random.default_rng(15)), images)
    np.testing.assert_array_equal(out, expected)


def test_symmetrize_refuses_mismatched_companions() -> None:
    with pytest.raises(ValueError, match="companion"):
        symmetrize(np.zeros((4, 8, 8)), np.random.default_rng(0), np.zeros((4, 8, 7)))
    with pytest.raises(ValueError, match="flips"):
        apply_symmetry(np.zeros((4, 2), dtype=bool), np.zeros((4, 8, 8)))
