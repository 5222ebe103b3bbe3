"""The GQ-CNN, its augmentation and schedule against values derived by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from factory.core.spec import NoiseSpec
from workers.learning.augment import Augmentation, dihedral
from workers.learning.gqcnn import GQCNN, TFLocalResponseNorm
from workers.learning.metrics import classification_metrics
from workers.learning.schedule import staircase_lr


def conv(k: int, cin: int, cout: int) -> int:
    return k * k * cin * cout + cout


def fc(nin: int, nout: int, bias: bool = True) -> int:
    return nin * nout + (nout if bias else 0)


def test_parameter_count_follows_from_the_layer_shapes():
    convs = conv(7, 1, 64) + conv(5, 64, 64) + conv(3, 64, 64) + conv(3, 64, 64)
    head = fc(1, 16) + fc(1024, 1024) + fc(16, 1024, bias=False) + fc(1024, 2)  # pc1, fc4 (one bias), fc5
    expected_2017 = convs + fc(16 * 16 * 64, 1024) + head  # one 2x2 pool: 32 -> 16
    expected_head = convs + fc(8 * 8 * 64, 1024) + head  # two pools: 32 -> 8
    assert expected_2017 == 18_025_826  # dexnet2-facts.md §6.1, computed there independently
    assert sum(p.numel() for p in GQCNN("2017").parameters()) == expected_2017
    assert sum(p.numel() for p in GQCNN("head").parameters()) == expected_head == 5_442_914


def test_lrn_has_tensorflow_semantics():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    radius, alpha, beta, bias = 2, 0.1, 0.75, 1.0
    expected = []
    for c in range(6):  # TF: sum of squares over the window c-r..c+r, clipped at the ends, not averaged
        window = x[max(0, c - radius) : c + radius + 1]
        expected.append(x[c] / (bias + alpha * np.sum(window**2)) ** beta)
    lrn = TFLocalResponseNorm(radius, alpha, beta, bias)
    got = lrn(torch.tensor(x, dtype=torch.float64).reshape(1, 6, 1, 1)).reshape(-1).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_initialisation_is_truncated_he_and_seeded():
    a, b = GQCNN(generator=torch.Generator().manual_seed(1)), GQCNN(initialise=False)
    b.reset_parameters(torch.Generator().manual_seed(1))
    for (name, pa), pb in zip(a.named_parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb), name
    w = a.fc3.weight.detach().numpy().ravel()
    std = np.sqrt(2.0 / (16 * 16 * 64))
    assert np.abs(w).max() <= 2 * std + 1e-9  # truncated at 2σ as TF's truncated_normal
    # A normal truncated at ±2σ has std 0.8796σ.
    assert w.std() == pytest.approx(0.8796 * std, rel=0.01)
    assert torch.count_nonzero(a.fc5.bias) == 0
    # fc4 merges the image stream (1024) and the pose stream (16): gqcnn's init_weights_gaussian draws both matrices
    # and the bias with σ = √(2 / (1024 + 16)).
    fc4 = np.concatenate([a.fc4_im.weight.detach().numpy().ravel(), a.fc4_pose.weight.detach().numpy().ravel()])
    std = np.sqrt(2.0 / (1024 + 16))
    assert np.abs(fc4).max() <= 2 * std + 1e-9
    assert fc4.std() == pytest.approx(0.8796 * std, rel=0.005)
    assert not fc4.std() == pytest.approx(0.8796 * np.sqrt(2.0 / 1024), rel=0.005)  # the fine-tuning path's σ


def test_normalisation_is_inside_the_model():
    m = GQCNN()
    image, pose = torch.rand(4, 1, 32, 32), torch.rand(4, 1)
    base = m(image, pose)
    m.set_normalization(0.5, 2.0, np.array([0.25]), np.array([4.0]))
    np.testing.assert_allclose(m(image * 2 + 0.5, pose * 4 + 0.25).detach(), base.detach(), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="positive std"):
        m.set_normalization(0.5, 0.0, np.array([0.25]), np.array([4.0]))


def test_staircase_schedule_at_known_steps():
    # 1000 training datapoints, batches of 100, a decay every 0.5 epochs = every 5 steps.
    lr = [staircase_lr(s, 0.01, 0.95, 0.5, 100, 1000) for s in (0, 4, 5, 9, 10, 26)]
    assert lr == pytest.approx([0.01, 0.01, 0.0095, 0.0095, 0.009025, 0.01 * 0.95**5])


def test_dihedral_draws_all_eight_symmetries_uniformly():
    base = np.arange(16, dtype=np.float32).reshape(1, 4, 4)
    images = np.repeat(base, 8000, axis=0)
    out = dihedral(images, np.random.default_rng(0))
    group = [np.rot90(base[0], k) for k in range(4)]
    group += [g[:, ::-1] for g in group]
    counts = [int(np.all(out == g, axis=(1, 2)).sum()) for g in group]
    assert sum(counts) == 8000 and min(counts) > 850 and max(counts) < 1150


def test_augmentation_is_keyed_and_noise_only_on_images():
    batch = {"image": np.full((8, 1, 32, 32), 0.7, np.float32), "pose": np.full((8, 1), 0.7, np.float32)}
    aug = Augmentation(NoiseSpec(), "d4", seed=5)
    a, b, c = aug(batch, (0, 0, 3)), aug(batch, (0, 0, 3)), aug(batch, (0, 0, 4))
    assert np.array_equal(a["image"], b["image"]) and not np.array_equal(a["image"], c["image"])
    assert np.array_equal(a["pose"], batch["pose"]) and a["image"].dtype == np.float32
    assert np.array_equal(batch["image"], np.full((8, 1, 32, 32), 0.7, np.float32))  # input untouched
    plain = Augmentation(None, "none", seed=5)(batch, (0, 0, 3))
    assert np.array_equal(plain["image"], batch["image"])
    with pytest.raises(ValueError, match="symmetry"):
        Augmentation(None, "rot45", seed=1)


def _top_down_grasp(jaw: tuple[float, float, float], height: float) -> np.ndarray:
    """(4, 4) table-frame grasp approaching straight down (x = −z), jaw axis ``jaw``, centred at ``height`` m."""
    x, y = np.array([0.0, 0.0, -1.0]), np.asarray(jaw, dtype=np.float64)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, np.cross(x, y), (0.0, 0.0, height)
    return T


def test_a_quarter_turn_of_a_grasp_image_is_another_grasp_with_another_label():
    """Why d4 is not label-preserving: a grasp image's jaw axis is its centre row, so turning the image 90° shows
    the grasp turned 90° about its approach. On a 3 × 8 × 5 cm box the grasp across the 3 cm side succeeds; the same
    centre turned 90° closes across 8 cm, wider than the 5 cm gripper, and collides (the project's own labeller)."""
    import trimesh

    from factory.core.spec import parse_spec
    from workers.grasps.collision import GraspCollisionChecker
    from workers.planning.labels import label_grasps

    spec = parse_spec({"name": "box", "seed": 1})
    assert spec.gripper.max_width_m < 0.08
    box = trimesh.creation.box(extents=(0.03, 0.08, 0.05))
    T_table_obj = np.eye(4)
    T_table_obj[2, 3] = 0.025  # resting on the table on its 3 × 8 cm face
    grasps = np.stack([_top_down_grasp((1.0, 0.0, 0.0), 0.025), _top_down_grasp((0.0, 1.0, 0.0), 0.025)])
    checker = GraspCollisionChecker(box, spec.gripper, spec.collision)
    labels = label_grasps(box, T_table_obj, grasps, checker, spec, np.random.default_rng(0))
    assert labels.success.tolist() == [True, False]
    assert labels.robust_ferrari_canny[0] > spec.quality.label_threshold and labels.robust_ferrari_canny[1] == 0


def test_the_default_symmetries_keep_the_jaw_axis_on_the_centre_row():
    """Every image the default augmentation makes shows the grasp its label is of: a jaw axis drawn on the centre
    row stays the only marked row (d4's quarter turns move it to the centre column)."""
    from factory.training.spec import default_train_spec

    size = 32
    image = np.zeros((1, size, size), dtype=np.float32)
    image[0, size // 2, :] = np.linspace(1.0, 2.0, size)  # the jaw axis, with a direction along it
    batch = {"image": np.repeat(image[:, None], 64, axis=0), "pose": np.ones((64, 1), np.float32)}
    default = Augmentation(None, default_train_spec().augment.symmetry, seed=3)
    seen = set()
    for key in range(20):
        for im in default(batch, (0, 0, key))["image"][:, 0]:
            marked = np.flatnonzero(np.abs(im).sum(axis=1))
            # One full row: the centre one, or its mirror under flipud (an even size has no middle row).
            assert marked.tolist() in ([size // 2], [size // 2 - 1]) and np.all(im[marked[0]] > 0), marked
            seen.add((float(im[marked[0], 0]), float(im[marked[0], -1])))
    assert seen == {(1.0, 2.0), (2.0, 1.0)}  # both directions along the axis: the 180° turn and fliplr are drawn
    d4 = Augmentation(None, "d4", seed=3)(batch, (0, 0, 0))["image"][:, 0]
    rows_marked = (np.abs(d4).sum(axis=2) > 0).sum(axis=1)
    assert (rows_marked == size).any()  # d4: some image has its axis on a column instead, spanning every row


def test_classification_metrics_by_hand():
    labels = np.array([1, 1, 0, 0, 0])
    probs = np.array([0.9, 0.4, 0.6, 0.2, 0.1])
    m = classification_metrics(labels, probs)
    assert m["confusion"] == {"tn": 2, "fp": 1, "fn": 1, "tp": 1}
    assert m["accuracy"] == pytest.approx(3 / 5) and m["baseline_accuracy"] == pytest.approx(3 / 5)
    assert m["precision"] == pytest.approx(1 / 2) and m["recall"] == pytest.approx(1 / 2)
    # Pairs (positive, negative) ranked correctly: 0.9 beats all 3; 0.4 beats 0.2 and 0.1: 5 of 6.
    assert m["auc"] == pytest.approx(5 / 6)
    single = classification_metrics(np.zeros(3, int), np.array([0.1, 0.2, 0.7]))
    assert single["auc"] is None and single["recall"] is None


@pytest.mark.parametrize("beta", [0.75, 0.5])  # 0.75 takes the two-root path, other exponents pow
def test_lrn_matches_torch_local_response_norm(beta):
    # torch's LocalResponseNorm averages the squares over `size` channels: TF's alpha times size gives TF's sum.
    radius, alpha, bias = 2, 2e-5, 1.0
    reference = torch.nn.LocalResponseNorm(2 * radius + 1, alpha=alpha * (2 * radius + 1), beta=beta, k=bias)
    lrn = TFLocalResponseNorm(radius, alpha, beta, bias)
    x64 = torch.relu(torch.randn(3, 64, 5, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 80)
    x64.requires_grad_(True)
    expected = reference(x64)
    (grad_expected,) = torch.autograd.grad(expected.square().sum(), x64)
    for layout in (torch.contiguous_format, torch.channels_last):
        x = x64.detach().float().contiguous(memory_format=layout).requires_grad_(True)
        got = lrn(x)
        assert got.dtype == torch.float32 and got.is_contiguous(memory_format=layout)
        # float32 rounding: a few ulp of the largest output (activations up to ~300 give outputs up to ~10).
        np.testing.assert_allclose(got.detach().double(), expected.detach(), rtol=1e-6, atol=1e-6)
        (grad,) = torch.autograd.grad(got.square().sum(), x)
        # The gradient sums terms of both signs: float32 leaves ~1e-6 of its largest entry (torch's own LRN, run in
        # float32, is off from its float64 gradient by the same amount).
        np.testing.assert_allclose(
            grad.double(), grad_expected, rtol=1e-5, atol=1e-6 * float(grad_expected.abs().max())
        )


def test_bf16_layers_stay_close_to_float32_and_normalise_in_float32():
    m = GQCNN().eval()
    m.reset_parameters(torch.Generator().manual_seed(2))
    m.set_normalization(0.65, 0.02, np.array([0.64]), np.array([0.02]))
    g = torch.Generator().manual_seed(3)
    image, pose = 0.65 + 0.02 * torch.randn(64, 1, 32, 32, generator=g), 0.64 + 0.02 * torch.randn(64, 1, generator=g)
    with torch.no_grad():
        full = m(image, pose)
        half = m.cast_layers(torch.bfloat16)(image, pose)
    assert m.fc3.weight.dtype == torch.bfloat16 and m.im_mean.dtype == torch.float32 and half.dtype == torch.bfloat16
    # bf16 rounds every layer's inputs and weights to 8 significant bits (relative 2^-9) and accumulates in float32;
    # over the 7 layers between image and logits the relative errors add up to about 7 · 2 · 2^-9 ≈ 3 % of the
    # logits' scale. Normalising in bf16 instead would round 0.65 m to 2^-8 m (4 mm = 0.2 std): errors of order 1.
    scale = float(full.abs().max())
    assert float((half.float() - full).abs().max()) < 0.03 * scale
