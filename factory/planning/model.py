"""A trained run as a planner: its checkpoint (safetensors: weights and normalisation) on the chosen device, and the
job spec of the dataset it was trained on (patch sizes and gripper width, so planning cuts the images it learned)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError

from factory.dataset import Dataset, DatasetError
from factory.spec import GripperSpec, JobSpec, PatchSpec
from factory.training.evaluate import load_run_checkpoint
from workers.learning.gqcnn import GQCNN


@dataclass(frozen=True)
class Planner:
    """model : the GQ-CNN in eval mode on ``device``; patch, gripper : of the training dataset's job (defaults for an
    import without one); info : what was loaded (run, checkpoint, step, dataset version), for reports."""

    model: GQCNN
    device: torch.device
    patch: PatchSpec
    gripper: GripperSpec
    info: dict[str, Any]


def training_job(record: dict[str, Any]) -> JobSpec | None:
    """The job spec of the dataset a run was trained on, or None when the dataset is gone or has none (an import)."""
    try:
        config = Dataset(record["dataset"]["path"]).meta.get("config")
        return JobSpec.model_validate(config) if config else None
    except (DatasetError, KeyError, TypeError, ValidationError):
        return None


def load_planner(run: str | Path, checkpoint: str = "best", device: str = "cpu") -> Planner:
    """The planner of a training run folder: ``checkpoint`` 'best' or 'last', ``device`` cpu, cuda or auto."""
    run = Path(run)
    record, path, model, state, dev = load_run_checkpoint(run, checkpoint, device)
    job = training_job(record)
    info = {
        "run": str(run.resolve()),
        "checkpoint": path.name,
        "checkpoint_step": state.get("step"),
        "variant": state.get("variant", "2017"),
        "trained_on": record["dataset"]["version_id"],
        "device": dev.type,
    }
    return Planner(model, dev, job.patch if job else PatchSpec(), job.gripper if job else GripperSpec(), info)
