"""What a training run records of itself in train.json (:mod:`factory.training.run_files` reads and writes it): its
spec, its dataset and split, the objects it trained on, the geometry planning must use, and the check that a
resume continues the same run."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from factory.core.gripper_spec import GripperSpec
from factory.core.provenance import code_version, package_versions
from factory.core.spec import CameraSpec, PatchSpec, recorded_section
from factory.core.spec_files import spec_differences
from factory.datasets.dataset import Dataset
from factory.training import run_files as rf
from factory.training.data import SplitData, images_noise, training_noise, unseen_positions
from factory.training.spec import TrainSpec, parse_train_spec

TRAINING_PACKAGES = ("safetensors", "tensorboardX", "scikit-learn")


def objects_record(
    keys: np.ndarray, split: SplitData, trained_before: Sequence[str] = ()
) -> tuple[dict[str, Any], list[str]]:
    """What a run records of the objects it trained and validates on (train.json's ``dataset.objects``): counts,
    the validation datapoints of objects with none in training (``val_unseen``: all of an object-wise split's, none
    of an image-wise one's) and the digest of the training objects' keys; and those keys, sorted (the objects file,
    which lets ``factory evaluate`` tell unseen objects on another dataset). ``keys`` (N,) from
    :func:`row_object_keys`. ``trained_before``: keys of objects the run trained on before (a followed run's
    earlier rounds), counted as trained on too, so that an object is never scored as unseen after it was seen."""
    train = sorted(set(keys[split.train]) | set(trained_before))
    unseen = unseen_positions(keys, split.val, set(train))
    record = {
        "train": len(train),
        "val": len(set(keys[split.val])),
        "val_unseen": len(set(keys[split.val[unseen]])),
        "val_unseen_datapoints": len(unseen),
        "train_sha256": rf.objects_digest(train),
    }
    return record, train


def new_record(
    spec: TrainSpec,
    ds: Dataset,
    split: SplitData,
    objects: dict[str, Any],
    norm: dict[str, Any],
    noise,
    device: str,
    precision: str,
    world_size: int,
) -> dict:
    """train.json's content for a new run of ``spec`` on the ``split`` of ``ds``: the spec, the dataset version
    and counts, the normalisation, noise, planning geometry, and the code and packages that ran it."""
    packages = package_versions(TRAINING_PACKAGES)
    return {
        "format_version": rf.FORMAT_VERSION,
        "spec": spec.model_dump(mode="json"),
        "precision": precision,  # what the spec's precision resolved to on the device that started the run
        "dataset": dataset_section(spec, ds, split, objects),
        "normalization": norm,
        "noise": None if noise is None else noise.model_dump(mode="json"),
        "images_noise": images_noise(ds, noise),
        # What planning must cut its grasp images with: the training dataset's geometry, kept with the run so that
        # a plan never depends on the dataset still being where it was.
        "planning": planning_geometry(ds),
        "device": device,
        "world_size": world_size,
        "code": code_version(),
        "packages": packages,
    }


def dataset_section(spec: TrainSpec, ds: Dataset, split: SplitData, objects: dict[str, Any]) -> dict[str, Any]:
    """train.json's ``dataset``: the version and split trained on, the parts' sizes and positive shares, δ, and
    the objects record (:func:`objects_record`)."""
    return {
        "path": ds.absolute_uri,
        "version_id": ds.version,
        "split": spec.split,
        "train": len(split.train),
        "val": len(split.val),
        "train_positive_fraction": float(split.train_labels.mean()),
        "val_positive_fraction": float(split.val_labels.mean()),
        "threshold": split.threshold,
        "objects": objects,
    }


def planning_geometry(ds: Dataset) -> dict[str, Any]:
    """The patch and gripper sections of the config of the job that made ``ds`` (JSON), each the defaults where the
    config has no such section (an import records no job: Dex-Net 2.0's own geometry), with where they came from.
    A section that is not valid is refused (:class:`RunError`), naming it."""
    config = ds.meta.get("config") or {}
    found: dict[str, Any] = {}
    for name, model in (("patch", PatchSpec), ("gripper", GripperSpec)):
        try:
            section = recorded_section(name, config[name]) if name in config else {}
            found[name] = model.model_validate(section).model_dump(mode="json")
        except ValidationError as exc:
            raise rf.RunError(f"{ds.uri}: the {name} section of its job config is not valid: {exc}") from None
    recorded = [name for name in ("patch", "gripper") if name in config]
    found["source"] = f"the dataset's job ({', '.join(recorded)})" if recorded else "the defaults: no job recorded them"
    try:
        camera = CameraSpec.model_validate(config.get("camera", {}))
    except ValidationError as exc:
        raise rf.RunError(f"{ds.uri}: the camera section of its job config is not valid: {exc}") from None
    # What the network's images assume of the camera: grasp images are crops of fixed pixel size, so the scene's
    # distance and the focal length set how large an object appears in them.
    found["camera"] = {"radius_m": list(camera.radius_m), "focal_px": list(camera.focal_px)}
    return found


# Fields a resumed run may change: how long it runs and how it reads, evaluates and checkpoints, none of which
# changes the weights at a given step (the learning rate depends on the step, not on the number of epochs).
RESUME_MUTABLE = ("epochs", "max_steps", "num_workers", "eval_batch_size", "checkpoint_every_steps")


def check_resume_spec(run: Path, record: dict[str, Any], spec: TrainSpec) -> None:
    """Refuse (RunError, listing the differences) a resume of the run whose train.json is ``record`` with a spec
    that differs from its stored one in a field that changes the weights (any but :data:`RESUME_MUTABLE`)."""
    stored = parse_train_spec(record["spec"], str(run / rf.TRAIN_FILE)).model_dump(mode="json")
    if "mix_chunks" not in record["spec"]:
        stored["mix_chunks"] = 1  # a run from before the field batched one chunk at a time
    given = spec.model_dump(mode="json")
    diffs = spec_differences(
        {**stored, **{k: None for k in RESUME_MUTABLE}}, {**given, **{k: None for k in RESUME_MUTABLE}}
    )
    if diffs:
        raise rf.RunError(f"{run}: --resume with a different training spec; stored → given:\n  " + "\n  ".join(diffs))


def check_resume(
    run: Path, spec: TrainSpec, ds: Dataset, objects: tuple[dict[str, Any], list[str]], write: bool
) -> dict[str, Any]:
    record = rf.read_record(run)
    if record.get("follow"):
        raise rf.RunError(f"{run}: trained on the job {record['follow']['job']} as it ran; resume it with --follow")
    check_resume_spec(run, record, spec)
    given = spec.model_dump(mode="json")
    if record["dataset"].get("version_id") != ds.version:
        raise rf.RunError(
            f"{run}: trained on dataset version {record['dataset'].get('version_id')}, "
            f"but {ds.uri} is version {ds.version}"
        )
    if spec.exclude_families and "planning" not in record:
        raise rf.RunError(
            f"{run}: trained before exclude_families applied to the rows a run reads (it trained and validated on "
            f"every family, {', '.join(spec.exclude_families)} too); start a new run"
        )
    updated = dict(record)
    if given != record["spec"]:  # a changed mutable field, or a field the stored record predates
        updated["spec"] = given
    if "planning" not in record:  # a run from before the record: its dataset is here, at its version
        updated["planning"] = planning_geometry(ds)
    if "images_noise" not in record:
        updated["images_noise"] = images_noise(ds, training_noise(ds, spec.augment.noise, spec.augment.noise_model))
    if record["dataset"].get("objects") != objects[0]:  # before the record, or an objects file to write again
        updated["dataset"] = {**record["dataset"], "objects": objects[0]}
        if write:
            rf.write_objects(run, objects[1])
    if updated != record and write:
        rf.write_record(run, updated)
    return updated
