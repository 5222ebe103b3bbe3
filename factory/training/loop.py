"""The GQ-CNN training loop: one process, or one rank of a distributed (DDP) run.

``train`` reads a merged dataset through :mod:`factory.datasets.reader` (chunk-local, no full copy), augments each batch
in the loader workers (:class:`workers.learning.augment.Augmentation`, keyed by the batch's place in training), trains
:class:`workers.learning.gqcnn.GQCNN` with SGD + momentum under gqcnn's staircase decay, evaluates on the split's
validation part, and writes the run folder (:mod:`factory.training.run_files`). Rank 0 does all the writing.

It reads as three steps: :func:`_set_up` (data, record, model, optimizer, loader: a :class:`Run`), :func:`run_steps`
(the optimisation, with an :class:`Evaluator` at every evaluation point) and the finish in :func:`train`; where
the run stands is a :class:`TrainState`, saved in every checkpoint.

Determinism: the initial weights, the epoch orders and every noise draw derive from the spec's seed, and the batch
sequence does not depend on the number of loader workers, so on one CPU the same spec and dataset give the same
weights, and a run resumed from ``last.safetensors`` (model, momentum, step and batch position) ends with the same
weights as one that was never interrupted.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from rich.progress import Progress

from factory.core.locking import folder_lock
from factory.core.seeding import derive_seed, rng_for
from factory.datasets.dataset import Dataset, default_cache_dir
from factory.datasets.reader import GraspDataset, GraspLoader, make_grasp_loader
from factory.training import run_files as rf
from factory.training.checkpoint import load_optimizer, load_state, read_checkpoint, save_checkpoint
from factory.training.data import (
    SplitData,
    load_split,
    normalization,
    row_object_keys,
    sample_chunks,
    training_noise,
    unseen_positions,
)
from factory.training.inference import (
    autocast_for,
    batch_inputs,
    channels_last_for,
    evaluate_model,
    progress_bar,
    resolve_device,
)
from factory.training.record import check_resume, new_record, objects_record
from factory.training.report import write_card, write_plots
from factory.training.spec import TrainSpec
from workers.learning.augment import Augmentation
from workers.learning.gqcnn import GQCNN
from workers.learning.metrics import classification_metrics
from workers.learning.precision import resolve_precision
from workers.learning.schedule import staircase_lr

LOG_EVERY_S = 60.0  # progress lines when stderr is not a terminal
FINAL_PENDING = "final_evaluation_pending"  # checkpoint state key (see Evaluator.point)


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


@dataclass
class TrainState:
    """Where a run stands, saved in every checkpoint and restored on resume: ``step`` in all, ``epoch`` and
    ``batch`` within the epoch, the ``best`` metrics row so far, and the sum and count of the training losses
    since the last evaluation. Under DDP each rank adds its own losses; :meth:`gather_losses` makes rank 0's the
    sum over every rank (the others start again from zero), so a checkpoint holds every rank's."""

    step: int = 0
    epoch: int = 0
    batch: int = 0
    best: dict[str, Any] | None = None
    loss_sum: float = 0.0
    loss_count: int = 0

    @classmethod
    def restored(cls, saved: Mapping[str, Any], world: World) -> TrainState:
        state = cls(**{f.name: saved[f.name] for f in fields(cls) if f.name in saved})
        if not world.main:  # the saved sums are every rank's: rank 0 carries them on
            state.loss_sum, state.loss_count = 0.0, 0
        return state

    def saved(self, spec: TrainSpec, ds: Dataset, **extra: Any) -> dict[str, Any]:
        """The checkpoint's state: this, and what identifies the run it belongs to."""
        return {
            **asdict(self),
            "variant": spec.model.variant,
            "dataset_version": ds.version,
            "split": spec.split,
            **extra,
        }

    def took_step(self, loss: float) -> None:
        self.step += 1
        self.batch += 1
        self.loss_sum += loss
        self.loss_count += 1

    @property
    def train_loss(self) -> float:
        """The mean training loss since the last evaluation (0 before any step)."""
        return self.loss_sum / max(self.loss_count, 1)

    def gather_losses(self, world: World, device: torch.device) -> None:
        """Every rank calls this at the same step: rank 0's loss sum and count become those of all ranks."""
        if world.size == 1:
            return
        totals = torch.tensor([self.loss_sum, float(self.loss_count)], dtype=torch.float64, device=device)
        torch.distributed.all_reduce(totals)
        if world.main:
            self.loss_sum, self.loss_count = float(totals[0]), round(float(totals[1]))
        else:
            self.loss_sum, self.loss_count = 0.0, 0


@dataclass
class Data:
    """The dataset a run reads, read before the run folder is locked (a bad dataset leaves no folder behind)."""

    ds: Dataset
    split: SplitData
    noise: Any  # NoiseSpec | None: what training adds
    object_keys: np.ndarray  # (N,) str: each row's object
    objects: tuple[dict[str, Any], list[str]]  # train.json's objects record, the training objects' keys


@dataclass
class Run:
    """What a run works with: set up once by :func:`_set_up`, or once a round by a followed run
    (:mod:`factory.training.follow`)."""

    path: Path
    spec: TrainSpec
    world: World
    dev: torch.device
    precision: str
    data: Data
    model: GQCNN
    trainable: torch.nn.Module  # the model, or its DistributedDataParallel wrapper
    optimizer: torch.optim.Optimizer
    loader: GraspLoader
    val_set: GraspDataset
    per_epoch: int
    total: int | None  # the run's last step (its final evaluation); None while a followed job is unfinished
    stop: int  # where this call of run_steps stops: total, or the end of a followed job's round
    eval_every: int
    metrics_rows: list[dict[str, Any]]
    writer: Any  # tensorboardX SummaryWriter on rank 0, else None
    lr_origin: int = 0  # the step the staircase counts from (a followed job: its first complete round)
    lr_hold: bool = False  # base_lr throughout (a followed job's rounds before it is complete)
    round_index: int | None = None  # a followed job's round (its metrics rows say it)
    round_start: int = 0  # the step that round began at

    def epochs_at(self, step: int) -> float:
        """Passes over the data at ``step``: epochs, or for a followed job the rounds before and the share of this
        one (each round is one pass over its snapshot)."""
        if self.round_index is None:
            return step / self.per_epoch
        return self.round_index + (step - self.round_start) / self.per_epoch

    @property
    def ds(self) -> Dataset:
        return self.data.ds

    def lr_at(self, step: int) -> float:
        opt = self.spec.optimizer
        if self.lr_hold:
            return opt.base_lr
        num_train = len(self.data.split.train)
        return staircase_lr(
            step - self.lr_origin, opt.base_lr, opt.decay_rate, opt.decay_epochs, self.spec.batch_size, num_train
        )

    def save_last(self, state: TrainState, **extra: Any) -> None:
        save_checkpoint(
            rf.last_checkpoint(self.path), self.model, state.saved(self.spec, self.ds, **extra), self.optimizer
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
    path = Path(run_dir)
    dev = resolve_device(device)
    data = read_data(dataset_dir, spec)
    # One driver per run folder (rank 0 holds it for the whole DDP run): a second `factory train` or a --resume
    # while this one runs is refused with the owner's details. The folder is judged only under the lock, so what
    # is said of a run in it is never said of a live one.
    lock = folder_lock(path, "factory train") if world.main else None
    with lock if lock is not None else contextlib.nullcontext():
        run, state, final_pending = _set_up(data, path, spec, dev, resume, world)
        started = time.perf_counter()
        step_at_start = state.step
        with progress_bar(progress and world.main) as bar:
            log_every = LOG_EVERY_S if progress and world.main and not bar.console.is_terminal else 0.0
            evaluator = Evaluator(run, bar, log_every, on_checkpoint)
            overhead = run_steps(run, state, evaluator, bar, log_every, started)
            if final_pending and state.step == step_at_start:  # resumed after a kill in the final evaluation
                evaluator.point(state, True, run.lr_at(state.step - 1))
        seconds = time.perf_counter() - started
        if run.writer is not None:
            run.writer.close()
        if world.main:
            write_card(path, rf.read_record(path), run.metrics_rows, state.best)
        images = (state.step - step_at_start) * spec.batch_size * world.size
        final = run.metrics_rows[-1] if run.metrics_rows else {}
        rate = images / max(seconds - overhead, 1e-9)
        return TrainResult(path, state.step, state.step / run.per_epoch, final, state.best, seconds, rate)


def check_run_folder(path: Path, resume: bool, main: bool = True) -> None:
    """Refuse a new run into a folder that holds one, and a resume of a folder without a checkpoint (RunError).
    ``main``: whether this process owns the folder (only rank 0 judges what it holds)."""
    if main and not resume and (path / rf.TRAIN_FILE).exists():
        how = (
            "continue it with --resume"
            if rf.last_checkpoint(path).exists()
            else "its driver stopped before the first checkpoint: remove the folder to start again"
        )
        raise rf.RunError(f"{path}: already holds a training run; {how}, or choose another --out")
    if resume and not rf.last_checkpoint(path).exists():
        raise rf.RunError(f"{path}: nothing to resume (no {rf.CHECKPOINTS}/{rf.LAST})")


def read_data(dataset_dir: str | Path, spec: TrainSpec, trained_before: Sequence[str] = ()) -> Data:
    """What a run reads of the dataset at ``dataset_dir`` (``trained_before``: :func:`objects_record`'s)."""
    ds = Dataset(dataset_dir, cache_dir=default_cache_dir())  # a remote one: its chunks cached for every epoch
    split = load_split(ds, spec.split, exclude_families=spec.exclude_families)
    noise = training_noise(ds, spec.augment.noise, spec.augment.noise_model)
    object_keys = row_object_keys(ds)
    return Data(ds, split, noise, object_keys, objects_record(object_keys, split, trained_before))


def _set_up(
    data: Data, path: Path, spec: TrainSpec, dev: torch.device, resume: bool, world: World
) -> tuple[Run, TrainState, bool]:
    """The run (refusing a folder that holds another run, or a checkpoint that does not fit), where it stands,
    and whether a final evaluation was pending when its last checkpoint was written."""
    ds, split = data.ds, data.split
    check_run_folder(path, resume, world.main)
    record = check_resume(path, spec, ds, data.objects, world.main) if resume else None
    precision = run_precision(spec, record, dev, world)
    if world.main and record is not None and record.get("precision") != precision:
        record = {**record, "precision": precision}  # a run from before the record
        rf.write_record(path, record)
    if record is not None:
        norm = record["normalization"]
    else:
        norm = train_normalization(data, spec)
        if world.main:
            path.mkdir(parents=True, exist_ok=True)
            rf.write_objects(path, data.objects[1])
            record = new_record(spec, ds, split, data.objects[0], norm, data.noise, dev.type, precision, world.size)
            rf.write_record(path, record)

    model, optimizer = new_model(spec, norm, dev, precision)
    state, final_pending = TrainState(), False
    if resume:
        state, final_pending, saved = restore(rf.last_checkpoint(path), model, optimizer, world)
        check_checkpoint(rf.last_checkpoint(path), saved, model, norm, spec, ds.version)
    trainable = _trainable(model, dev, world)
    loader = train_loader(data, spec, world, dev)
    per_epoch = loader.batches.batches_per_epoch
    if not (0 <= state.batch < per_epoch and state.step == state.epoch * per_epoch + state.batch):
        raise rf.RunError(
            f"{rf.last_checkpoint(path)}: step {state.step} is not epoch {state.epoch} batch {state.batch} at "
            f"{per_epoch} batches an epoch; the checkpoint does not fit this split and batch"
        )
    total = spec.epochs * per_epoch if spec.max_steps is None else min(spec.max_steps, spec.epochs * per_epoch)
    run = Run(
        path=path,
        spec=spec,
        world=world,
        dev=dev,
        precision=precision,
        data=data,
        model=model,
        trainable=trainable,
        optimizer=optimizer,
        loader=loader,
        val_set=GraspDataset(ds.uri, spec.split, "val", rows=split.val),
        per_epoch=per_epoch,
        total=total,
        stop=total,
        eval_every=eval_every(spec, per_epoch),
        metrics_rows=[r for r in rf.read_metrics(path) if r.get("step", 0) <= state.step] if world.main else [],
        writer=tensorboard(path, state.step) if world.main else None,
    )
    return run, state, final_pending


def train_normalization(data: Data, spec: TrainSpec) -> dict[str, Any]:
    """The normalisation statistics of the training part (of a seeded sample of whole chunks where the spec
    limits them)."""
    split = data.split
    rng = rng_for(spec.seed, "normalization")
    return normalization(data.ds, sample_chunks(split.train, data.ds.chunk, spec.normalization_max_datapoints, rng))


def new_model(
    spec: TrainSpec, norm: Mapping[str, Any], dev: torch.device, precision: str
) -> tuple[GQCNN, torch.optim.Optimizer]:
    """The network of ``spec`` with its seeded initial weights and the normalisation ``norm`` (train.json's), on
    ``dev`` (channels-last where the precision wants it), and its SGD optimiser."""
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
    return model, optimizer


def restore(
    last: Path, model: GQCNN, optimizer: torch.optim.Optimizer, world: World
) -> tuple[TrainState, bool, dict[str, Any]]:
    """Load ``last`` (a run's last checkpoint) into ``model`` and ``optimizer``: where the run stands, whether a
    final evaluation was pending, and the checkpoint's saved state (for the caller to check it is this run's)."""
    tensors, saved = read_checkpoint(last)
    load_state(model, tensors, last)
    load_optimizer(optimizer, tensors, last)
    return TrainState.restored(saved, world), bool(saved.get(FINAL_PENDING)), saved


def _trainable(model: GQCNN, dev: torch.device, world: World) -> torch.nn.Module:
    if world.size == 1:
        return model
    ids = [dev.index if dev.index is not None else torch.cuda.current_device()] if dev.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)


def train_loader(data: Data, spec: TrainSpec, world: World, dev: torch.device) -> GraspLoader:
    """The loader of the training part (the split's rows as :func:`load_split` left them), augmented and ordered
    by the spec's seed."""
    augmentation = Augmentation(data.noise, spec.augment.symmetry, derive_seed(spec.seed, "aug"))
    train_set = GraspDataset(data.ds.uri, spec.split, "train", transform=augmentation, rows=data.split.train)
    return make_grasp_loader(
        train_set,
        spec.batch_size,
        spec.num_workers,
        derive_seed(spec.seed, "order"),
        num_replicas=world.size,
        rank=world.rank,
        mix_chunks=spec.mix_chunks,
        pin_memory=dev.type == "cuda",
    )


def eval_every(spec: TrainSpec, per_epoch: int) -> int:
    """Steps between evaluations: ``eval_every_steps``, else ``eval_every_epochs`` of ``per_epoch`` batches."""
    if spec.eval_every_steps is not None:
        return spec.eval_every_steps
    return max(1, round(spec.eval_every_epochs * per_epoch))


def run_steps(
    run: Run, state: TrainState, evaluator: Evaluator, bar: Progress, log_every: float, started: float
) -> float:
    """Optimise from ``state`` to ``run.stop`` steps, evaluating every ``run.eval_every`` and at ``run.total``
    (the final evaluation), and checkpointing between; returns the seconds spent evaluating, checkpointing and
    plotting (left out of the training rate, which counts from ``started``)."""
    spec, world, dev = run.spec, run.world, run.dev
    channels_last = channels_last_for(dev, run.precision)
    overhead = 0.0
    step_at_start = state.step
    # Started at the resumed step, so that the first line a log gets says where the run stands.
    unit = "epoch" if run.round_index is None else "round"
    task = bar.add_task(f"[bold]train[/bold] {unit} {state.epoch + 1}", total=run.total, completed=state.step, info="")
    next_log = time.perf_counter() + log_every
    run.model.train()
    while state.step < run.stop:
        run.loader.set_epoch(state.epoch, state.batch)
        for batch in run.loader:
            if state.step >= run.stop:
                break
            lr = run.lr_at(state.step)
            for group in run.optimizer.param_groups:
                group["lr"] = lr
            image, pose = batch_inputs(batch, dev, channels_last)
            with autocast_for(dev, run.precision):
                logits = run.trainable(image, pose)
            loss = F.cross_entropy(logits.float(), batch["label"].to(dev, non_blocking=True))
            run.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            run.optimizer.step()
            value = float(loss.detach())
            if not math.isfinite(value):
                raise rf.RunError(f"training diverged at step {state.step + 1}: loss {value} (lr {lr:g})")
            state.took_step(value)
            # Training time only, as the returned rate: evaluations and checkpoints are left out.
            elapsed = time.perf_counter() - started - overhead
            rate = (state.step - step_at_start) * spec.batch_size * world.size / max(elapsed, 1e-9)
            bar.update(
                task,
                completed=state.step,
                description=f"[bold]train[/bold] {unit} {state.epoch + 1}",
                info=f"loss {value:.4f}  {rate:,.0f} img/s",
            )
            if log_every and time.perf_counter() >= next_log:
                # No terminal (a log file, a Ray Job): a plain line now and then instead of the live bar.
                next_log = time.perf_counter() + log_every
                of = f"/{run.total:,}" if run.total is not None else ""
                bar.console.print(
                    f"step {state.step:,}{of}  {unit} {state.epoch + 1}  loss {value:.4f}  "
                    f"{rate:,.0f} img/s  lr {lr:.3g}",
                    highlight=False,
                )
            if run.writer is not None and state.step % 10 == 0:
                run.writer.add_scalar("train/loss", value, state.step)
                run.writer.add_scalar("train/lr", lr, state.step)
            done = run.total is not None and state.step >= run.total
            if state.batch >= run.per_epoch:
                state.epoch += 1
                state.batch = 0
            begun = time.perf_counter()
            if state.step % run.eval_every == 0 or done:
                evaluator.point(state, done, lr)
            elif state.step % spec.checkpoint_every_steps == 0:
                state.gather_losses(world, dev)  # every rank reaches this step: the checkpoint holds all ranks'
                if world.main:
                    run.save_last(state)
            overhead += time.perf_counter() - begun
            if state.batch == 0:
                break  # the epoch is over: the next set_epoch starts the next one
    return overhead


class Evaluator:
    """A run's evaluation points: the metrics on the validation part (a subset between, all of it at the end),
    recorded with the plots, the best and last checkpoints written, on rank 0; every rank meets at the barriers
    and calls ``on_checkpoint``."""

    def __init__(
        self,
        run: Run,
        bar: Progress,
        log_every: float,
        on_checkpoint: Callable[[Path | None, dict[str, Any]], None] | None,
    ) -> None:
        self.run, self.bar, self.log_every, self.on_checkpoint = run, bar, log_every, on_checkpoint
        split = run.data.split
        # The validation datapoints of objects training never sees: the figure that does not flatter.
        self.unseen = unseen_positions(run.data.object_keys, split.val, set(run.data.objects[1]))

    def point(self, state: TrainState, final: bool, lr: float) -> None:
        """Before the final evaluation, which can take many minutes, the last checkpoint is written, marked
        :data:`FINAL_PENDING`, so that a kill keeps the steps and a resume evaluates."""
        run, world = self.run, self.run.world
        _barrier(world)
        state.gather_losses(world, run.dev)
        row: dict[str, Any] = {}
        if world.main:
            if final:
                run.save_last(state, **{FINAL_PENDING: True})
            metrics, labels, probs = self.metrics(state, final)
            row = _metrics_row(state, run.epochs_at(state.step), run.spec.batch_size, lr, metrics, world)
            if run.round_index is not None:
                row["round"] = run.round_index
            run.metrics_rows.append(row)
        state.loss_sum, state.loss_count = 0.0, 0
        if world.main:
            if state.best is None or row["val_accuracy"] > state.best["val_accuracy"]:
                state.best = row
                save_checkpoint(rf.best_checkpoint(run.path), run.model, state.saved(run.spec, run.ds))
            run.save_last(state)
            if run.spec.keep_evaluation_checkpoints:
                save_checkpoint(rf.step_checkpoint(run.path, state.step), run.model, state.saved(run.spec, run.ds))
            rf.write_metrics(run.path, run.metrics_rows)
            _log_eval(run.writer, row)
            write_plots(run.path, run.metrics_rows, labels, probs)
        if self.on_checkpoint is not None:
            self.on_checkpoint(rf.last_checkpoint(run.path) if world.main else None, row)
        _barrier(world)

    def metrics(self, state: TrainState, final: bool) -> tuple[dict[str, Any], np.ndarray, np.ndarray]:
        """The metrics, labels (n,) and robust probabilities (n,) on the validation part (a subset unless
        ``final``), in the run's precision, with its own line on the bar (and a plain line every ``log_every``
        seconds when that is not 0: the final evaluation of a large dataset takes minutes on a CPU). The metrics
        hold ``unseen``: those of the validation datapoints of objects not in training (None: none)."""
        run, spec = self.run, self.run.spec
        positions = np.arange(len(run.val_set))
        if not final and spec.eval_max_datapoints is not None:
            # Chunks drawn for this step alone, so that a resumed run evaluates on the same subsets.
            rng = rng_for(spec.seed, "eval-subset", str(state.step))
            chosen = sample_chunks(run.val_set.indices, run.ds.chunk, spec.eval_max_datapoints, rng)
            positions = np.flatnonzero(np.isin(run.val_set.indices, chosen))
        task = self.bar.add_task(f"[bold]evaluate[/bold] step {state.step:,}", total=len(positions), info="")
        begun = time.perf_counter()
        next_log = begun + self.log_every

        def on_batch(done: int) -> None:
            nonlocal next_log
            rate = done / max(time.perf_counter() - begun, 1e-9)
            self.bar.update(task, completed=done, info=f"{rate:,.0f} datapoints/s")
            if self.log_every and time.perf_counter() >= next_log:
                next_log = time.perf_counter() + self.log_every
                self.bar.console.print(
                    f"evaluate step {state.step:,}: {done:,}/{len(positions):,} validation datapoints  {rate:,.0f}/s",
                    highlight=False,
                )

        try:
            metrics, labels, probs = evaluate_model(
                run.model, run.val_set, positions, spec.eval_batch_size, run.dev, run.precision, on_batch
            )
        finally:
            self.bar.remove_task(task)
        run.model.train()
        unseen = np.isin(positions, self.unseen)
        metrics["unseen"] = classification_metrics(labels[unseen], probs[unseen]) if unseen.any() else None
        return metrics, labels, probs


def _torch_seed(seed: int, *parts: str) -> torch.Generator:
    return torch.Generator().manual_seed(derive_seed(seed, *parts) % 2**63)


def run_precision(spec: TrainSpec, record: dict[str, Any] | None, dev: torch.device, world: World) -> str:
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


def check_checkpoint(path: Path, saved: dict, model: GQCNN, norm: dict, spec: TrainSpec, version: str) -> None:
    """Refuse a last.safetensors that does not belong to this run: another dataset ``version``, split or variant,
    or normalisation buffers other than train.json's (the statistics of the training split)."""
    want = {"dataset_version": version, "split": spec.split, "variant": spec.model.variant}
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


def _metrics_row(state: TrainState, epochs: float, batch_size: int, lr: float, m: dict, world: World) -> dict:
    unseen = m.get("unseen")
    return {
        "epoch": round(epochs, 4),
        "step": state.step,
        "lr": lr,
        "train_loss": state.train_loss,  # every rank's batches since the last evaluation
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
        "images_seen": state.step * world.size * batch_size,
    }


def tensorboard(run: Path, step: int):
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
