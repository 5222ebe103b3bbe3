"""Checkpoints as safetensors files: tensors only, never pickles, written atomically.

A checkpoint holds the model's state (weights and the normalisation buffers ``im_mean``, ``im_std``, ``pose_mean``,
``pose_std``) under ``model.<name>``, optionally the SGD momentum buffers under ``optim.<index>`` (index of the
parameter in ``model.parameters()`` order), and a JSON ``state`` in the file's metadata: the step, epoch and batch
where training continues, the model variant and the dataset version. ``last.safetensors`` has all three;
``best.safetensors`` the model and state only.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load as load_bytes
from safetensors.torch import save as save_bytes

from factory.core.errors import BadInput
from factory.core.storage import write_file_atomic
from workers.learning.gqcnn import GQCNN

FORMAT = "grasp-factory-gqcnn/1"
# The largest checkpoint, last.safetensors of the 2017 network, is ~145 MB (72 MB of weights, as much momentum).
MAX_CHECKPOINT_BYTES = 1 << 30
NORMALISATION_SCALES = ("im_std", "pose_std")
MODEL_PREFIX = "model."
OPTIM_PREFIX = "optim."


class CheckpointError(BadInput, ValueError):
    """A checkpoint that cannot be used; the message names the file and why."""


def save_checkpoint(
    path: Path, model: torch.nn.Module, state: dict[str, Any], optimizer: torch.optim.Optimizer | None = None
) -> None:
    """Write ``model`` (and ``optimizer``'s momentum buffers) with ``state`` to ``path`` atomically."""
    tensors = {MODEL_PREFIX + k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    if optimizer is not None:
        params = [p for group in optimizer.param_groups for p in group["params"]]
        for i, p in enumerate(params):
            buf = optimizer.state.get(p, {}).get("momentum_buffer")
            if buf is not None:
                tensors[f"{OPTIM_PREFIX}{i}"] = buf.detach().cpu().contiguous()
    metadata = {"format": FORMAT, "state": json.dumps(state, sort_keys=True)}
    write_file_atomic(path, save_bytes(tensors, metadata=metadata))


def read_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The tensors and the ``state`` of a checkpoint file; refuses anything else: a path that is not a regular
    file (a link to a device would be read without end), one over :data:`MAX_CHECKPOINT_BYTES`, and tensors that
    are not finite (:class:`CheckpointError`, naming the file and the tensor)."""
    data = _bounded_read(path)
    try:
        tensors = load_bytes(data)
        header_len = int.from_bytes(data[:8], "little")
        metadata = json.loads(data[8 : 8 + header_len]).get("__metadata__") or {}
    except (SafetensorError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from None
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {metadata.get('format')!r}, expected {FORMAT!r}")
    try:
        state = json.loads(metadata["state"])
    except (KeyError, ValueError) as exc:
        raise CheckpointError(f"{path}: no readable training state in its metadata ({exc})") from None
    for name, t in tensors.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(f"{path}: {name} has {bad} NaN or infinite value(s) of {t.numel()}")
    return tensors, state


def _bounded_read(path: Path) -> bytes:
    """The bytes of ``path``, a regular file of at most :data:`MAX_CHECKPOINT_BYTES`."""
    try:
        with open(path, "rb") as f:
            info = os.fstat(f.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise CheckpointError(f"{path}: not a regular file (a directory, device or pipe), not a checkpoint")
            # Bounded even if the file grows after the fstat.
            data = f.read(MAX_CHECKPOINT_BYTES + 1)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if len(data) > MAX_CHECKPOINT_BYTES:
        raise CheckpointError(
            f"{path}: larger than {MAX_CHECKPOINT_BYTES // 2**20} MiB, far beyond any GQ-CNN checkpoint: not one"
        )
    return data


def load_model(path: Path, device: str | torch.device = "cpu") -> tuple[GQCNN, dict[str, Any]]:
    """The GQ-CNN of a checkpoint (weights and normalisation), in eval mode, and its state."""
    tensors, state = read_checkpoint(path)
    model = GQCNN(state.get("variant", "2017"), initialise=False)  # every parameter is loaded (load_state)
    load_state(model, tensors, path)
    return model.to(device).eval(), state


def load_state(model: torch.nn.Module, tensors: dict[str, torch.Tensor], path: Path) -> None:
    """Load the ``model.`` tensors into ``model``, refusing missing, extra or misshapen ones by name."""
    weights = {k[len(MODEL_PREFIX) :]: v for k, v in tensors.items() if k.startswith(MODEL_PREFIX)}
    expected = model.state_dict()
    missing, extra = sorted(set(expected) - set(weights)), sorted(set(weights) - set(expected))
    if missing or extra:
        raise CheckpointError(f"{path}: tensors do not match the model (missing {missing}, unexpected {extra})")
    for k, v in weights.items():
        if tuple(v.shape) != tuple(expected[k].shape):
            raise CheckpointError(f"{path}: {k} has shape {tuple(v.shape)}, the model {tuple(expected[k].shape)}")
    for k in NORMALISATION_SCALES:
        scale = weights.get(k)
        if scale is not None and not bool((scale > 0).all()):
            raise CheckpointError(
                f"{path}: {k} is {scale.tolist()}: a normalisation scale must be positive (inputs are divided by it)"
            )
    model.load_state_dict(weights)


def load_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], path: Path) -> None:
    """Restore the momentum buffers saved by :func:`save_checkpoint`."""
    params = [p for group in optimizer.param_groups for p in group["params"]]
    for i, p in enumerate(params):
        buf = tensors.get(f"{OPTIM_PREFIX}{i}")
        if buf is None:
            continue
        if buf.shape != p.shape:
            raise CheckpointError(f"{path}: momentum buffer {i} has shape {tuple(buf.shape)}, not {tuple(p.shape)}")
        optimizer.state[p]["momentum_buffer"] = buf.to(p.device, p.dtype).clone()
