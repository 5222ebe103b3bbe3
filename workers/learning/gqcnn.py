"""The Grasp Quality CNN of Dex-Net 2.0 (Mahler et al., RSS 2017), in PyTorch.

Layer list (facts §6.1; RSS Fig. 4; GQ-2017 ``cfg/tools/train_dex-net_2.0.yaml``). Every convolution has stride 1 and
SAME padding and is followed by a ReLU; LRN comes after the ReLU, max-pooling after the LRN::

    image (1, 32, 32)   conv1_1 7×7/64            → (64, 32, 32)
                        conv1_2 5×5/64, LRN, max-pool 2×2/2 → (64, 16, 16)
                        conv2_1 3×3/64            → (64, 16, 16)
                        conv2_2 3×3/64, LRN (2017: no pool; HEAD: max-pool 2×2/2) → 16,384 (HEAD 4,096) features
                        fc3 1024, ReLU
    gripper depth (1,)  pc1 16, ReLU
                        fc4 = ReLU(W_im·fc3 + W_pose·pc1 + b), 1024
                        fc5 2 (logits; softmax[:, 1] = p(robust))

The 2017 variant has 18,025,826 parameters (the paper's "approximately 18 million"); the HEAD variant 5,442,914.

Inputs are raw: depth in metres and gripper depth in metres. The module holds the normalisation statistics as
buffers (``im_mean``, ``im_std``, ``pose_mean``, ``pose_std``: scalars for the image, one per pose column), so they
travel with the weights in every checkpoint, and normalises inside :meth:`GQCNN.forward` as gqcnn did after its
noise augmentation: ``(x − mean) / std``.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch
from torch import nn

Variant = Literal["2017", "head"]

# TF local_response_normalization settings of the Dex-Net 2.0 network (facts §6.1).
LRN_RADIUS = 2
LRN_ALPHA = 2e-5
LRN_BETA = 0.75
LRN_BIAS = 1.0


class TFLocalResponseNorm(nn.Module):
    """Local response normalisation with TensorFlow's semantics, over channels of (N, C, H, W) tensors.

    TF: ``out = x / (bias + alpha · Σ_{c' = c−r}^{c+r} x_{c'}²) ** beta``, the window clipped at the first and last
    channel. The windowed sum is a 1×1 convolution of x² with the (C, C) band matrix ``alpha · [|c − c'| ≤ r]`` and
    bias ``bias``: one matmul over channels that stays in the input's dtype and memory format, so a bf16
    channels-last network runs it on oneDNN's bf16 kernels. (torch's ``nn.LocalResponseNorm`` averages through
    ``avg_pool3d``, which has no bf16 CPU kernel and copies to NCHW float32: under bf16 it took ~60 % of a forward.)
    The two agree to float rounding (tests/test_gqcnn_model.py).
    """

    def __init__(
        self, radius: int = LRN_RADIUS, alpha: float = LRN_ALPHA, beta: float = LRN_BETA, bias: float = LRN_BIAS
    ) -> None:
        super().__init__()
        self.radius, self.alpha, self.beta, self.bias = int(radius), float(alpha), float(beta), float(bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) → (N, C, H, W), same dtype and memory format."""
        channels = x.shape[1]
        c = torch.arange(channels, device=x.device)
        # Built per call (C² values, microseconds) so that the module holds no state and fits any channel count.
        band = ((c[:, None] - c[None, :]).abs() <= self.radius).to(x.dtype) * self.alpha
        offset = torch.full((channels,), self.bias, dtype=x.dtype, device=x.device)
        denominator = nn.functional.conv2d(x * x, band.view(channels, channels, 1, 1), offset)
        if self.beta == 0.75:
            # d^(−3/4) = d^(−1/2) · d^(−1/4): two vectorised roots, about twice as fast as pow's exp and log on the
            # CPU (in bf16 pow was a fifth of the forward). Within 2e-7 of pow in float32; in-place rsqrt_ is
            # differentiable (its gradient uses its result).
            root = denominator.rsqrt_()
            return x * (root * root.sqrt())
        return x * denominator.pow(-self.beta)

    def extra_repr(self) -> str:
        return f"radius={self.radius}, alpha={self.alpha}, beta={self.beta}, bias={self.bias}"


class GQCNN(nn.Module):
    """Dex-Net 2.0's GQ-CNN: logits (N, 2) from a depth grasp image and the gripper depth.

    Parameters
    ----------
    variant : "2017" or "head"
        "2017" (default, the paper's network): one max-pool, 16·16·64 features into fc3. "head": gqcnn HEAD's
        replication config, a second max-pool after conv2_2 (8·8·64 features).
    image_size : int
        Side of the square grasp images, pixels (32). Must be a multiple of the total pooling factor.
    pose_dim : int
        Width of the pose input (1: the gripper depth).
    generator : torch.Generator, optional
        The draw of :meth:`reset_parameters` (None: torch's global generator).
    initialise : bool
        False: skip :meth:`reset_parameters` (the layers keep torch's default initialisation), for a model whose
        weights are loaded next.
    """

    # The normalisation buffers (registered in __init__), declared so that type checkers see tensors, not the
    # ``Tensor | Module`` of ``nn.Module.__getattr__``.
    im_mean: torch.Tensor
    im_std: torch.Tensor
    pose_mean: torch.Tensor
    pose_std: torch.Tensor

    def __init__(
        self,
        variant: Variant = "2017",
        image_size: int = 32,
        pose_dim: int = 1,
        generator: torch.Generator | None = None,
        initialise: bool = True,
    ) -> None:
        super().__init__()
        if variant not in ("2017", "head"):
            raise ValueError(f"variant must be '2017' or 'head', not {variant!r}")
        pool = 4 if variant == "head" else 2
        if image_size < pool or image_size % pool:
            raise ValueError(f"image_size {image_size} must be a positive multiple of {pool} for variant {variant!r}")
        if pose_dim < 1:
            raise ValueError(f"pose_dim must be >= 1, got {pose_dim}")
        self.variant, self.image_size, self.pose_dim = variant, int(image_size), int(pose_dim)
        self.conv1_1 = nn.Conv2d(1, 64, 7, padding=3)
        self.conv1_2 = nn.Conv2d(64, 64, 5, padding=2)
        self.conv2_1 = nn.Conv2d(64, 64, 3, padding=1)
        self.conv2_2 = nn.Conv2d(64, 64, 3, padding=1)
        self.lrn = TFLocalResponseNorm()
        self.pool = nn.MaxPool2d(2, 2)
        side = image_size // pool
        self.fc3 = nn.Linear(64 * side * side, 1024)
        self.pc1 = nn.Linear(pose_dim, 16)
        self.fc4_im = nn.Linear(1024, 1024)  # fc4's bias b lives here
        self.fc4_pose = nn.Linear(16, 1024, bias=False)
        self.fc5 = nn.Linear(1024, 2)
        self.register_buffer("im_mean", torch.zeros(()))
        self.register_buffer("im_std", torch.ones(()))
        self.register_buffer("pose_mean", torch.zeros(pose_dim))
        self.register_buffer("pose_std", torch.ones(pose_dim))
        if initialise:  # off for weights loaded next: the draw of 18 M values costs seconds on a CPU
            self.reset_parameters(generator)

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """He initialisation as GQ-2017: truncated normal (±2σ, as TF's truncated_normal), σ = √(2 / fan_in).

        Biases are drawn the same way, except fc5's, which is 0. fc4 merges two streams: both of its matrices and
        its bias are drawn with fan_in = fan_im + fan_pose (1024 + 16), as GQ-2017's ``init_weights_gaussian`` (the
        from-scratch path of ``neural_networks.py``) and gqcnn HEAD do; only GQ-2017's fine-tuning re-initialisation
        (``reinitialize_layers``) used the image side's 1024. ``generator`` makes the draw reproducible.
        """
        fans = {
            "conv1_1": 7 * 7 * 1,
            "conv1_2": 5 * 5 * 64,
            "conv2_1": 3 * 3 * 64,
            "conv2_2": 3 * 3 * 64,
            "fc3": self.fc3.in_features,
            "pc1": self.pose_dim,
            "fc4_im": self.fc4_im.in_features + self.fc4_pose.in_features,
            "fc4_pose": self.fc4_im.in_features + self.fc4_pose.in_features,
            "fc5": 1024,
        }
        with torch.no_grad():
            for name, fan_in in fans.items():
                layer = getattr(self, name)
                std = math.sqrt(2.0 / fan_in)
                nn.init.trunc_normal_(layer.weight, 0.0, std, -2 * std, 2 * std, generator=generator)
                if layer.bias is not None:
                    if name == "fc5":
                        layer.bias.zero_()
                    else:
                        nn.init.trunc_normal_(layer.bias, 0.0, std, -2 * std, 2 * std, generator=generator)

    def set_normalization(self, im_mean: float, im_std: float, pose_mean: np.ndarray, pose_std: np.ndarray) -> None:
        """Store the training split's statistics: image mean/std in metres (scalars), pose mean/std (pose_dim,)."""
        pose_mean = np.asarray(pose_mean, dtype=np.float64).reshape(-1)
        pose_std = np.asarray(pose_std, dtype=np.float64).reshape(-1)
        if pose_mean.shape != (self.pose_dim,) or pose_std.shape != (self.pose_dim,):
            raise ValueError(f"pose statistics need {self.pose_dim} values, got {pose_mean.shape}, {pose_std.shape}")
        values = [float(im_mean), float(im_std), *pose_mean, *pose_std]
        if not all(math.isfinite(v) for v in values) or im_std <= 0 or (pose_std <= 0).any():
            raise ValueError(f"normalisation statistics must be finite with positive std, got {values}")
        with torch.no_grad():
            self.im_mean.fill_(float(im_mean))
            self.im_std.fill_(float(im_std))
            self.pose_mean.copy_(torch.from_numpy(pose_mean))
            self.pose_std.copy_(torch.from_numpy(pose_std))

    def forward(self, image: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """Logits (N, 2) for raw depth images (N, 1, S, S) in metres and raw poses (N, pose_dim) in metres.

        The normalisation runs in the inputs' and buffers' float32, then the result is cast to the layers' dtype (a
        no-op unless :meth:`cast_layers` made them bf16): bf16 resolves only ~3 mm at 0.7 m, too coarse for raw
        depths, but ample for the normalised values around 0. The logits have the layers' dtype.
        """
        dtype = self.conv1_1.weight.dtype
        x = ((image - self.im_mean) / self.im_std).to(dtype)
        z = ((pose - self.pose_mean) / self.pose_std).to(dtype)
        # In-place ReLUs on the convolutions' fresh outputs: one allocation less each (the gradient uses the result).
        x = self.conv1_1(x).relu_()
        x = self.pool(self.lrn(self.conv1_2(x).relu_()))
        x = self.conv2_1(x).relu_()
        x = self.lrn(self.conv2_2(x).relu_())
        if self.variant == "head":
            x = self.pool(x)
        x = torch.relu(self.fc3(torch.flatten(x, 1)))
        z = torch.relu(self.pc1(z))
        x = torch.relu(self.fc4_im(x) + self.fc4_pose(z))
        return self.fc5(x)

    def cast_layers(self, dtype: torch.dtype) -> GQCNN:
        """Cast the weights and biases to ``dtype`` in place, leaving the normalisation buffers float32 (see
        :meth:`forward`); returns self. For inference: bf16 layers run on the CPU's AMX / the GPU's tensor cores
        without autocast's per-call weight casts. Training keeps float32 weights (bf16 runs under autocast)."""
        for child in self.children():
            child.to(dtype)
        return self


def robust_probability(logits: torch.Tensor) -> np.ndarray:
    """p(robust) (N,) float64 on the CPU from the network's logits (N, 2): softmax(logits)[:, 1], computed in
    float32 whatever the logits' precision."""
    return torch.softmax(logits.float(), dim=1)[:, 1].double().cpu().numpy()
