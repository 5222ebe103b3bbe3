"""A trained run as a planner: its checkpoint (safetensors: weights and normalisation) on the chosen device, and the
patch sizes and gripper width of the dataset it was trained on, as the run recorded them (so planning cuts the
images it learned, wherever the dataset is now)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError

from factory.core.gripper_spec import GripperSpec
from factory.core.spec import PatchSpec, recorded_section
from factory.datasets.dataset import Dataset, DatasetError
from factory.training import run_files as rf
from factory.training.data import images_noise
from factory.training.evaluate import load_run_checkpoint
from factory.training.record import planning_geometry
from workers.learning.gqcnn import GQCNN


@dataclass(frozen=True)
class Planner:
    """model : the GQ-CNN in eval mode on ``device``; patch, gripper : what the run recorded of its training dataset's
    job (:func:`planning_specs`); info : what was loaded (run, checkpoint, step, dataset version), for reports."""

    model: GQCNN
    device: torch.device
    patch: PatchSpec
    gripper: GripperSpec
    info: dict[str, Any]
    camera: dict[str, Any] | None = None  # the training data's camera ranges (radius_m, focal_px); None: unrecorded
    images_noise: dict[str, Any] | None = None  # the training images' noise (train.json images_noise); None: unknown


def planning_specs(run: Path, record: dict[str, Any]) -> tuple[PatchSpec, GripperSpec]:
    """The patch and gripper a run's network learned: recorded in its train.json (``planning``); for a run made
    before that record, from its training dataset's job, when that dataset is still at its path at the version the
    run trained on. Refused (:class:`RunError`, naming why) otherwise: other sizes would feed the network images
    unlike any it saw."""
    where = run / rf.TRAIN_FILE
    geometry = record.get("planning")
    if geometry is not None:
        try:
            gripper = GripperSpec.model_validate(recorded_section("gripper", geometry["gripper"]))
            return PatchSpec.model_validate(geometry["patch"]), gripper
        except (KeyError, TypeError, ValidationError) as exc:
            raise rf.RunError(f"{where}: damaged planning record ({exc})") from None
    path, version = record["dataset"].get("path"), record["dataset"].get("version_id")
    try:
        ds = Dataset(path)
    except (DatasetError, TypeError) as exc:
        raise rf.RunError(
            f"{where} records no patch and gripper (a run from before they were kept), and its dataset {path} cannot "
            f"be read for them: {exc}"
        ) from None
    if ds.version != version:
        raise rf.RunError(
            f"{where} records no patch and gripper, and the dataset at {path} is version {ds.version}, not the "
            f"{version} the run trained on"
        )
    geometry = planning_geometry(ds)
    return PatchSpec.model_validate(geometry["patch"]), GripperSpec.model_validate(geometry["gripper"])


def training_images_noise(record: dict[str, Any]) -> dict[str, Any] | None:
    """The noise the run's training images carried (:func:`factory.training.data.images_noise`): recorded in its
    train.json; for a run made before that record, the noise training added, else its dataset's, when that dataset
    is still at its path at the version the run trained on; None when it cannot be known."""
    if "images_noise" in record:
        return record["images_noise"]
    if record.get("noise") is not None:
        return {"model": record["noise"], "added": "training"}
    try:
        ds = Dataset(record["dataset"].get("path"))
    except (DatasetError, TypeError):
        return None
    return images_noise(ds, None) if ds.version == record["dataset"].get("version_id") else None


def load_planner(run: str | Path, checkpoint: str = "best", device: str = "cpu") -> Planner:
    """The planner of a training run folder: ``checkpoint`` 'best' or 'last', ``device`` cpu, cuda or auto."""
    run = Path(run)
    record, path, model, state, dev = load_run_checkpoint(run, checkpoint, device)
    patch, gripper = planning_specs(run, record)
    camera = (record.get("planning") or {}).get("camera")
    info = {
        "run": str(run.resolve()),
        "checkpoint": path.name,
        "checkpoint_step": state.get("step"),
        "variant": state.get("variant", "2017"),
        "trained_on": record["dataset"]["version_id"],
        "device": dev.type,
    }
    return Planner(model, dev, patch, gripper, info, camera, training_images_noise(record))
