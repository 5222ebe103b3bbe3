"""The GQ-CNN training loop: one process, or one rank of a distributed (DDP) run.

``train`` reads a merged dataset through :mod:`factory.datasets.reader` (chunk-local, no full copy), augments each batch
in the loader workers (:class:`workers.learning.augment.Augmentation`, keyed by the batch's place in training), trains
:class:`workers.learning.gqcnn.GQCNN` with SGD + momentum under gqcnn's staircase decay, evaluates on the split's
validation part, and writes the run folder (:mod:`factory.training.run_files`). Rank 0 does all the writing.

Determinism: the initial weights, the epoch orders and every noise draw derive from the spec's seed, and the batch
sequence does not depend on the number of loader workers, so on one CPU the same spec and dataset give the same
weights, and a run resumed from ``last.safetensors`` (model, momentum, step and batch position) ends with the same
weights as one that was never interrupted.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import ValidationError
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from factory.core.locking import folder_lock
from factory.core.progress import progress as progress_on_stderr
from factory.core.provenance import code_version, package_versions
from factory.core.seeding import derive_seed, rng_for
from factory.core.spec import CameraSpec, GripperSpec, PatchSpec, spec_differences
from factory.datasets.dataset import Dataset, default_cache_dir
from factory.datasets.reader import GraspDataset, TrainBatchSampler, iter_batches, make_train_loader
from factory.training import run_files as rf
from factory.training.checkpoint import (
    load_optimizer,
    load_state,
    read_checkpoint,
    save_checkpoint,
)
from factory.training.data import (
    SplitData,
    images_noise,
    load_split,
    normalization,
    row_object_keys,
    sample_chunks,
    training_noise,
    unseen_positions,
)
from factory.training.report import write_card, write_plots
from factory.training.spec import TrainSpec, parse_train_spec
from workers.learning.augment import Augmentation
from workers.learning.gqcnn import GQCNN, robust_probability
from workers.learning.metrics import classification_metrics
from workers.learning.precision import resolve_precision
from workers.learning.schedule import staircase_lr

TRAINING_PACKAGES = ("safetensors", "tensorboardX", "scikit-learn")
LOG_EVERY_S = 60.0  # progress lines when stderr is not a terminal
FINAL_PENDING = "final_evaluation_pending"  # checkpoint state key (see train's evaluation_point)


@dataclass(frozen=True)
class World:
    """This process's place in a distributed run (rank 0 of 1 when alone)."""

    rank: int = 0
    size: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


@dataclass
class TrainResult:
    """What a call of :func:`train` did: steps in all, the last and best evaluation rows, its wall time and its
    training rate (images per second over all ranks; the time of evaluations, checkpoints and plots excluded)."""

    run: Path
    steps: int
    epochs_done: float
    final: dict[str, Any]
    best: dict[str, Any] | None
    seconds: float
    images_per_s: float


def resolve_device(device: str) -> torch.device:
    """'cpu', 'cuda' (refused when no GPU is visible) or 'auto' (cuda when available)."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise rf.RunError("--device cuda: no CUDA GPU is visible to torch on this machine")
    if device not in ("cpu", "cuda"):
        raise rf.RunError(f"device must be cpu, cuda or auto, not {device!r}")
    return torch.device(device)


def _torch_seed(seed: int, *parts: str) -> torch.Generator:
    return torch.Generator().manual_seed(derive_seed(seed, *parts) % 2**63)


def objects_record(keys: np.ndarray, split: SplitData) -> tuple[dict[str, Any], list[str]]:
    """What a run records of the objects it trained and validates on (train.json's ``dataset.objects``): counts,
    the validation datapoints of objects with none in training (``val_unseen``: all of an object-wise split's, none
    of an image-wise one's) and the digest of the training objects' keys; and those keys, sorted (the objects file,
    which lets ``factory evaluate`` tell unseen objects on another dataset). ``keys`` (N,) from
    :func:`row_object_keys`."""
    train = sorted(set(keys[split.train]))
    unseen = unseen_positions(keys, split.val, set(train))
    record = {
        "train": len(train),
        "val": len(set(keys[split.val])),
        "val_unseen": len(set(keys[split.val[unseen]])),
        "val_unseen_datapoints": len(unseen),
        "train_sha256": rf.objects_digest(train),
    }
    return record, train


def _record(
    spec: TrainSpec,
    ds: Dataset,
    split: SplitData,
    objects: dict[str, Any],
    norm: dict[str, Any],
    noise,
    device: str,
    precision: str,
    world: World,
) -> dict:
    packages = package_versions(TRAINING_PACKAGES)
    return {
        "format_version": rf.FORMAT_VERSION,
        "spec": spec.model_dump(mode="json"),
        "precision": precision,  # what the spec's precision resolved to on the device that started the run
        "dataset": {
            "path": ds.absolute_uri,
            "version_id": ds.version,
            "split": spec.split,
            "train": len(split.train),
            "val": len(split.val),
            "train_positive_fraction": float(split.train_labels.mean()),
            "val_positive_fraction": float(split.val_labels.mean()),
            "threshold": split.threshold,
            "objects": objects,
        },
        "normalization": norm,
        "noise": None if noise is None else noise.model_dump(mode="json"),
        "images_noise": images_noise(ds, noise),
        # What planning must cut its grasp images with: the training dataset's geometry, kept with the run so that
        # a plan never depends on the dataset still being where it was.
        "planning": planning_geometry(ds),
        "device": device,
        "world_size": world.size,
        "code": code_version(),
        "packages": packages,
    }


def _run_precision(spec: TrainSpec, record: dict[str, Any] | None, dev: torch.device, world: World) -> str:
    """The arithmetic a run computes in: on a GPU bf16 autocast always; on a CPU what the run started with (kept on
    resume, on any machine), else the spec's, auto resolved by this CPU. Every rank of a DDP run takes rank 0's, so
    CPU nodes of different kinds never mix precisions."""
    if dev.type == "cuda":
        return "bf16"
    precision = resolve_precision((record or {}).get("precision") or spec.precision, dev)
    if world.size > 1:
        chosen = [precision]
        torch.distributed.broadcast_object_list(chosen, src=0)
        precision = chosen[0]
    return precision


def planning_geometry(ds: Dataset) -> dict[str, Any]:
    """The patch and gripper sections of the config of the job that made ``ds`` (JSON), each the defaults where the
    config has no such section (an import records no job: Dex-Net 2.0's own geometry), with where they came from.
    A section that is not valid is refused (:class:`RunError`), naming it."""
    config = ds.meta.get("config") or {}
    found: dict[str, Any] = {}
    for name, model in (("patch", PatchSpec), ("gripper", GripperSpec)):
        try:
            found[name] = model.model_validate(config.get(name, {})).model_dump(mode="json")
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


def _check_resume(
    run: Path, spec: TrainSpec, ds: Dataset, objects: tuple[dict[str, Any], list[str]], write: bool
) -> dict[str, Any]:
    record = rf.read_record(run)
    stored = parse_train_spec(record["spec"], str(run / rf.TRAIN_FILE)).model_dump(mode="json")
    if "mix_chunks" not in record["spec"]:
        stored["mix_chunks"] = 1  # a run from before the field batched one chunk at a time
    given = spec.model_dump(mode="json")
    diffs = spec_differences(
        {**stored, **{k: None for k in RESUME_MUTABLE}}, {**given, **{k: None for k in RESUME_MUTABLE}}
    )
    if diffs:
        raise rf.RunError(f"{run}: --resume with a different training spec; stored → given:\n  " + "\n  ".join(diffs))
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


def predict(
    model: torch.nn.Module,
    dataset: GraspDataset,
    positions: np.ndarray,
    batch_size: int,
    device: torch.device,
    precision: str = "fp32",
    on_batch: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Labels (n,) int64 and p(robust) (n,) float64 of items ``positions`` of ``dataset``, and the summed
    cross-entropy (nats). Inputs are the stored images, without noise or symmetries; arithmetic as
    :func:`autocast_for` with ``precision``. ``on_batch(done)`` is called after each batch with the items done."""
    model.eval()
    labels, probs, loss = [], [], 0.0
    with torch.no_grad(), autocast_for(device, precision):
        for i in range(0, len(positions), batch_size):
            batch = dataset.batch(positions[i : i + batch_size])
            image, pose = _inputs(batch, device, channels_last_for(device, precision))
            logits = model(image, pose).float()
            loss += float(F.cross_entropy(logits, batch["label"].to(device), reduction="sum"))
            probs.append(robust_probability(logits))
            labels.append(batch["label"].numpy())
            if on_batch is not None:
                on_batch(min(i + batch_size, len(positions)))
    if not probs:
        return np.zeros(0, np.int64), np.zeros(0), 0.0
    return np.concatenate(labels), np.concatenate(probs), loss


def _inputs(
    batch: dict[str, torch.Tensor], device: torch.device, channels_last: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    image = batch["image"].to(device, non_blocking=True)
    if channels_last:
        image = image.contiguous(memory_format=torch.channels_last)
    return image, batch["pose"].to(device, non_blocking=True)


def channels_last_for(device: torch.device, precision: str = "fp32") -> bool:
    """Whether the network runs channels-last: on a GPU, and on the CPU under bf16 (oneDNN's AMX kernels are NHWC)."""
    return device.type == "cuda" or precision == "bf16"


def autocast_for(device: torch.device, precision: str = "fp32") -> contextlib.AbstractContextManager:
    """bf16 autocast on a GPU, and on the CPU with ``precision`` bf16 (the run's, resolved); otherwise nothing: CPU
    float32, deterministic. The weights stay float32 either way (autocast casts them per operation)."""
    if device.type == "cuda" or precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def evaluate_model(
    model: torch.nn.Module,
    dataset: GraspDataset,
    positions: np.ndarray,
    batch_size: int,
    device: torch.device,
    precision: str = "fp32",
    on_batch: Callable[[int], None] | None = None,
) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
    """Metrics of ``model`` on items ``positions`` of ``dataset`` (:func:`predict`); also the labels and
    probabilities."""
    labels, probs, loss = predict(model, dataset, positions, batch_size, device, precision, on_batch)
    metrics = classification_metrics(labels, probs)
    metrics["loss"] = loss / len(positions)
    return metrics, labels, probs


def progress_bar(enabled: bool) -> Progress:
    """Training's and evaluation's bar on stderr: each task's description, bar, count, ``info`` field, time left."""
    return progress_on_stderr(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeRemainingColumn(),
        enabled=enabled,
    )


def train(
    dataset_dir: str | Path,
    run_dir: str | Path,
    spec: TrainSpec,
    *,
    device: str = "cpu",
    resume: bool = False,
    progress: bool = True,
    world: World | None = None,
    on_checkpoint: Callable[[Path | None, dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train a GQ-CNN on ``spec.split`` of the dataset at ``dataset_dir`` into the run folder ``run_dir``.

    ``resume`` continues from ``RUN/checkpoints/last.safetensors`` (refused unless the stored spec and dataset
    version equal the given ones). ``world`` is this process's rank in a DDP run (torch.distributed initialised by
    the caller); only rank 0 evaluates and writes. ``on_checkpoint(path, metrics)`` is called on every rank after
    each evaluation, at the same point: on rank 0 with ``last.safetensors`` and the metrics row just written, on the
    others with (None, {}) (Ray Train's report is a barrier that every rank must reach).
    """
    world = world or World()
    run = Path(run_dir)
    dev = resolve_device(device)
    ds = Dataset(dataset_dir, cache_dir=default_cache_dir())  # a remote one: its chunks cached for every epoch
    split = load_split(ds, spec.split, exclude_families=spec.exclude_families)
    noise = training_noise(ds, spec.augment.noise, spec.augment.noise_model)
    object_keys = row_object_keys(ds)
    objects = objects_record(object_keys, split)

    # One driver per run folder (rank 0 holds it for the whole DDP run): a second `factory train` or a --resume
    # while this one runs is refused with the owner's details. The folder is judged only under the lock, so what
    # is said of a run in it is never said of a live one.
    lock = folder_lock(run, "factory train") if world.main else None
    with lock if lock is not None else contextlib.nullcontext():
        if world.main and not resume and (run / rf.TRAIN_FILE).exists():
            how = (
                "continue it with --resume"
                if rf.last_checkpoint(run).exists()
                else "its driver stopped before the first checkpoint: remove the folder to start again"
            )
            raise rf.RunError(f"{run}: already holds a training run; {how}, or choose another --out")
        if resume and not rf.last_checkpoint(run).exists():
            raise rf.RunError(f"{run}: nothing to resume (no {rf.CHECKPOINTS}/{rf.LAST})")
        record = _check_resume(run, spec, ds, objects, world.main) if resume else None
        precision = _run_precision(spec, record, dev, world)
        if world.main and record is not None and record.get("precision") != precision:
            record = {**record, "precision": precision}  # a run from before the record
            rf.write_record(run, record)
        if record is not None:
            norm = record["normalization"]
        else:
            sample = sample_chunks(
                split.train, ds.chunk, spec.normalization_max_datapoints, rng_for(spec.seed, "normalization")
            )
            norm = normalization(ds, sample)
            if world.main:
                run.mkdir(parents=True, exist_ok=True)
                rf.write_objects(run, objects[1])
                record = _record(spec, ds, split, objects[0], norm, noise, dev.type, precision, world)
                rf.write_record(run, record)

        model = GQCNN(spec.model.variant, generator=_torch_seed(spec.seed, "init"))
        model.set_normalization(norm["im_mean"], norm["im_std"], norm["pose_mean"], norm["pose_std"])
        model.to(dev)
        if channels_last_for(dev, precision):
            # Module.to takes memory_format at run time; torch's overloads of it leave the keyword out.
            model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        opt = spec.optimizer
        optimizer = torch.optim.SGD(
            model.parameters(), lr=opt.base_lr, momentum=opt.momentum, weight_decay=opt.l2_regularizer
        )
        state: dict[str, Any] = {"step": 0, "epoch": 0, "batch": 0, "best": None, "loss_sum": 0.0, "loss_count": 0}
        final_pending = False  # the last checkpoint was written before an evaluation at the end that never finished
        if resume:
            tensors, saved = read_checkpoint(rf.last_checkpoint(run))
            load_state(model, tensors, rf.last_checkpoint(run))
            load_optimizer(optimizer, tensors, rf.last_checkpoint(run))
            state.update({k: saved[k] for k in state if k in saved})
            final_pending = bool(saved.get(FINAL_PENDING))
            _check_checkpoint(rf.last_checkpoint(run), saved, model, norm, spec, ds)
        trainable: torch.nn.Module = model
        if world.size > 1:
            ids = [dev.index if dev.index is not None else torch.cuda.current_device()] if dev.type == "cuda" else None
            trainable = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)

        augmentation = Augmentation(noise, spec.augment.symmetry, derive_seed(spec.seed, "aug"))
        # The split's parts as load_split left them (without exclude_families), not the whole parts.
        train_set = GraspDataset(ds.uri, spec.split, "train", transform=augmentation, rows=split.train)
        val_set = GraspDataset(ds.uri, spec.split, "val", rows=split.val)
        loader = make_train_loader(
            train_set,
            spec.batch_size,
            spec.num_workers,
            derive_seed(spec.seed, "order"),
            num_replicas=world.size,
            rank=world.rank,
            mix_chunks=spec.mix_chunks,
            pin_memory=dev.type == "cuda",
        )
        sampler = loader.sampler  # the TrainBatchSampler (batch_size=None: the DataLoader sees it as its sampler)
        assert isinstance(sampler, TrainBatchSampler)  # noqa: S101 - narrows the type: make_train_loader set it
        per_epoch = sampler.batches_per_epoch
        if not (0 <= state["batch"] < per_epoch and state["step"] == state["epoch"] * per_epoch + state["batch"]):
            raise rf.RunError(
                f"{rf.last_checkpoint(run)}: step {state['step']} is not epoch {state['epoch']} batch "
                f"{state['batch']} at {per_epoch} batches an epoch; the checkpoint does not fit this split and batch"
            )
        total = spec.epochs * per_epoch if spec.max_steps is None else min(spec.max_steps, spec.epochs * per_epoch)
        eval_every = max(1, round(spec.eval_every_epochs * per_epoch))
        num_train = len(split.train)

        metrics_rows = [r for r in rf.read_metrics(run) if r.get("step", 0) <= state["step"]] if world.main else []
        writer = _tensorboard(run, state["step"]) if world.main else None
        val_positions = np.arange(len(val_set))
        # The validation datapoints of objects training never sees: the figure that does not flatter.
        unseen_val = unseen_positions(object_keys, split.val, set(objects[1]))

        overhead_seconds = 0.0  # evaluations, checkpoints and plots: left out of the training rate

        def evaluate(final: bool, bar: Progress, log_every: float) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
            """The metrics, labels (n,) and robust probabilities (n,) on the validation part (a subset unless
            ``final``), in the run's precision, with its own line on ``bar`` (and a plain line every ``log_every``
            seconds when that is not 0: the final evaluation of a large dataset takes minutes on a CPU). The
            metrics hold ``unseen``: those of the validation datapoints of objects not in training (None: none)."""
            positions = val_positions
            if not final and spec.eval_max_datapoints is not None:
                # Chunks drawn for this step alone, so that a resumed run evaluates on the same subsets.
                rng = rng_for(spec.seed, "eval-subset", str(state["step"]))
                chosen = sample_chunks(val_set.indices, ds.chunk, spec.eval_max_datapoints, rng)
                positions = np.flatnonzero(np.isin(val_set.indices, chosen))
            what = f"[bold]evaluate[/bold] step {state['step']:,}"
            task = bar.add_task(what, total=len(positions), info="")
            begun = time.perf_counter()
            next_log = begun + log_every

            def on_batch(done: int) -> None:
                nonlocal next_log
                rate = done / max(time.perf_counter() - begun, 1e-9)
                bar.update(task, completed=done, info=f"{rate:,.0f} datapoints/s")
                if log_every and time.perf_counter() >= next_log:
                    next_log = time.perf_counter() + log_every
                    bar.console.print(
                        f"evaluate step {state['step']:,}: {done:,}/{len(positions):,} validation datapoints  "
                        f"{rate:,.0f}/s",
                        highlight=False,
                    )

            try:
                metrics, labels, probs = evaluate_model(
                    model, val_set, positions, spec.eval_batch_size, dev, precision, on_batch
                )
            finally:
                bar.remove_task(task)
            model.train()
            unseen = np.isin(positions, unseen_val)
            metrics["unseen"] = classification_metrics(labels[unseen], probs[unseen]) if unseen.any() else None
            return metrics, labels, probs

        def lr_at(step: int) -> float:
            return staircase_lr(step, opt.base_lr, opt.decay_rate, opt.decay_epochs, spec.batch_size, num_train)

        def evaluation_point(final: bool, lr: float, bar: Progress, log_every: float) -> None:
            """Evaluate, record the metrics and plots and write the checkpoints (rank 0); every rank meets at the
            barriers and calls ``on_checkpoint``. Before the final evaluation, which can take many minutes, the last
            checkpoint is written, marked :data:`FINAL_PENDING`, so that a kill keeps the steps and a resume
            evaluates."""
            _barrier(world)
            row: dict[str, Any] = {}
            if world.main:
                if final:
                    pending = {**_ckpt_state(spec, ds, state), FINAL_PENDING: True}
                    save_checkpoint(rf.last_checkpoint(run), model, pending, optimizer)
                metrics, labels, probs = evaluate(final, bar, log_every)
                row = _metrics_row(state, per_epoch, spec.batch_size, lr, metrics, world)
                metrics_rows.append(row)
                state["loss_sum"], state["loss_count"] = 0.0, 0
                if state["best"] is None or row["val_accuracy"] > state["best"]["val_accuracy"]:
                    state["best"] = row
                    save_checkpoint(rf.best_checkpoint(run), model, _ckpt_state(spec, ds, state))
                save_checkpoint(rf.last_checkpoint(run), model, _ckpt_state(spec, ds, state), optimizer)
                rf.write_metrics(run, metrics_rows)
                _log_eval(writer, row)
                write_plots(run, metrics_rows, labels, probs)
            if on_checkpoint is not None:
                on_checkpoint(rf.last_checkpoint(run) if world.main else None, row)
            _barrier(world)

        started = time.perf_counter()
        step_at_start = state["step"]
        model.train()
        with progress_bar(progress and world.main) as bar:
            task = bar.add_task(f"[bold]train[/bold] epoch {state['epoch'] + 1}", total=total, info="")
            bar.update(task, completed=state["step"])
            log_every = LOG_EVERY_S if progress and world.main and not bar.console.is_terminal else 0.0
            next_log = time.perf_counter() + log_every
            while state["step"] < total:
                sampler.set_epoch(state["epoch"], state["batch"])
                for batch in iter_batches(loader):
                    if state["step"] >= total:
                        break
                    lr = lr_at(state["step"])
                    for group in optimizer.param_groups:
                        group["lr"] = lr
                    image, pose = _inputs(batch, dev, channels_last_for(dev, precision))
                    with autocast_for(dev, precision):
                        logits = trainable(image, pose)
                    loss = F.cross_entropy(logits.float(), batch["label"].to(dev, non_blocking=True))
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    value = float(loss.detach())
                    if not math.isfinite(value):
                        raise rf.RunError(f"training diverged at step {state['step'] + 1}: loss {value} (lr {lr:g})")
                    state["step"] += 1
                    state["batch"] += 1
                    state["loss_sum"] += value
                    state["loss_count"] += 1
                    # Training time only, as the returned rate: evaluations and checkpoints are left out.
                    elapsed = time.perf_counter() - started - overhead_seconds
                    rate = (state["step"] - step_at_start) * spec.batch_size * world.size / max(elapsed, 1e-9)
                    bar.update(
                        task,
                        completed=state["step"],
                        description=f"[bold]train[/bold] epoch {state['epoch'] + 1}",
                        info=f"loss {value:.4f}  {rate:,.0f} img/s",
                    )
                    if log_every and time.perf_counter() >= next_log:
                        # No terminal (a log file, a Ray Job): a plain line now and then instead of the live bar.
                        next_log = time.perf_counter() + log_every
                        bar.console.print(
                            f"step {state['step']:,}/{total:,}  epoch {state['epoch'] + 1}  loss {value:.4f}  "
                            f"{rate:,.0f} img/s  lr {lr:.3g}",
                            highlight=False,
                        )
                    if writer is not None and state["step"] % 10 == 0:
                        writer.add_scalar("train/loss", value, state["step"])
                        writer.add_scalar("train/lr", lr, state["step"])
                    done = state["step"] >= total
                    if state["batch"] >= per_epoch:
                        state["epoch"] += 1
                        state["batch"] = 0
                    begun = time.perf_counter()
                    if state["step"] % eval_every == 0 or done:
                        evaluation_point(done, lr, bar, log_every)
                    elif state["step"] % spec.checkpoint_every_steps == 0 and world.main:
                        save_checkpoint(rf.last_checkpoint(run), model, _ckpt_state(spec, ds, state), optimizer)
                    overhead_seconds += time.perf_counter() - begun
                    if state["batch"] == 0:
                        break  # the epoch is over: the next set_epoch starts the next one
            if final_pending and state["step"] == step_at_start:  # resumed after a kill in the final evaluation
                evaluation_point(True, lr_at(state["step"] - 1), bar, log_every)
        seconds = time.perf_counter() - started
        images = (state["step"] - step_at_start) * spec.batch_size * world.size
        if writer is not None:
            writer.close()
        final = metrics_rows[-1] if metrics_rows else {}
        if world.main:
            write_card(run, rf.read_record(run), metrics_rows, state["best"])
        rate = images / max(seconds - overhead_seconds, 1e-9)
        return TrainResult(run, state["step"], state["step"] / per_epoch, final, state["best"], seconds, rate)


def _check_checkpoint(path: Path, saved: dict, model: GQCNN, norm: dict, spec: TrainSpec, ds: Dataset) -> None:
    """Refuse a last.safetensors that does not belong to this run: another dataset version, split or variant, or
    normalisation buffers other than train.json's (the statistics of the training split)."""
    want = {"dataset_version": ds.version, "split": spec.split, "variant": spec.model.variant}
    wrong = [f"{k} {saved.get(k)!r} (the run: {v!r})" for k, v in want.items() if saved.get(k) != v]
    stored = [float(model.im_mean), float(model.im_std), *model.pose_mean.tolist(), *model.pose_std.tolist()]
    recorded = [norm["im_mean"], norm["im_std"], *norm["pose_mean"], *norm["pose_std"]]
    if not np.allclose(stored, recorded, rtol=1e-6, atol=0):
        wrong.append(f"normalisation {stored} (train.json: {recorded})")
    if wrong:
        raise rf.RunError(f"{path}: not this run's checkpoint: " + "; ".join(wrong))


def _barrier(world: World) -> None:
    if world.size > 1:
        torch.distributed.barrier()


def _ckpt_state(spec: TrainSpec, ds: Dataset, state: dict[str, Any]) -> dict[str, Any]:
    return {**state, "variant": spec.model.variant, "dataset_version": ds.version, "split": spec.split}


def _metrics_row(state: dict[str, Any], per_epoch: int, batch_size: int, lr: float, m: dict, world: World) -> dict:
    unseen = m.get("unseen")
    return {
        "epoch": round(state["step"] / per_epoch, 4),
        "step": state["step"],
        "lr": lr,
        "train_loss": state["loss_sum"] / max(state["loss_count"], 1),
        "val_loss": m["loss"],
        "val_accuracy": m["accuracy"],
        "val_auc": m["auc"],
        "val_precision": m["precision"],
        "val_recall": m["recall"],
        "val_baseline_accuracy": m["baseline_accuracy"],
        "val_count": m["count"],
        "val_confusion": m["confusion"],
        # Validation datapoints of objects with none in training (an image-wise split has none: None and 0).
        "val_unseen_accuracy": unseen["accuracy"] if unseen else None,
        "val_unseen_auc": unseen["auc"] if unseen else None,
        "val_unseen_baseline_accuracy": unseen["baseline_accuracy"] if unseen else None,
        "val_unseen_count": unseen["count"] if unseen else 0,
        "images_seen": state["step"] * world.size * batch_size,
    }


def _tensorboard(run: Path, step: int):
    from tensorboardX import SummaryWriter

    # purge_step drops events a resumed run is about to write again.
    return SummaryWriter(str(run / rf.TENSORBOARD), purge_step=step if step else None)


def _log_eval(writer, row: dict[str, Any]) -> None:
    if writer is None:
        return
    keys = ("val_loss", "val_accuracy", "val_auc", "val_precision", "val_recall", "val_unseen_accuracy", "train_loss")
    for key in keys:
        if row.get(key) is not None:
            writer.add_scalar(key.replace("_", "/", 1), row[key], row["step"])
    writer.flush()
