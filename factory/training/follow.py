"""`factory train --follow JOB_OUTPUT`: train a GQ-CNN on a generation job's shards while the job commits them.

A followed run trains in **rounds**. A round begins with a snapshot of what the job has committed: a partial merge
(:func:`factory.datasets.merge.merge_job`, ``allow_partial``, the shard layout with hard links where it can) into
``RUN/rounds/<version id>/``, so every shard is verified exactly as merge verifies it, and the round's data is a
dataset like any other, read by the ordinary loader. The round is one pass over the snapshot's training part;
then the next round snapshots again (or, when nothing new was committed, passes over the same snapshot again).

* **Validation objects** are fixed before any data exists: the objects the job's *plan* holds out
  (:func:`factory.datasets.merge.held_out_objects`: the job's seed, ``train_pct`` 0.8, as merge's object-wise
  split draws), with every object that shares a mesh with one of them. Each snapshot's ``object_wise`` split is
  that one (recorded ``held_out: "plan"``), so no round trains on a validation object, and the held-out set is
  the same for every run that follows the job.
* **Order.** Round ``r`` is epoch ``r`` of the ordinary loader (the spec's seed) over the snapshot's training
  rows, so the batches are fixed by the seed, the round number and the set of shards the round saw. The
  normalisation is that of round 0's training part, kept for the whole run.
* **Learning rate.** ``base_lr`` while the job is incomplete (its epoch is not yet defined); from the first round
  over the complete job, gqcnn's staircase counted from that round's first step over the complete training part.
  The run ends ``epochs`` passes after that step (or at ``max_steps``), with the final evaluation on every
  validation datapoint of the complete job.
* **Record.** ``rounds.jsonl`` says which snapshot each step trained on (a round's first step, its version, counts,
  when it began) and ``rounds/<version>.shards.json`` the shard ids of each snapshot; the snapshot of the current
  round is kept (the last one stays: the run's dataset, in train.json, for ``factory evaluate`` and ``browse``).

Consequences a user can rely on: a follow run started on a *finished* job has one snapshot, the complete one, and
is the ordinary run ``factory train RUN/rounds/<version> --split object_wise`` of it (the same weights, step for
step); a run stopped anywhere resumes with ``--resume`` to the weights it would have reached uninterrupted, since
each round's snapshot is recorded and kept until the round is over. Which shards an early round sees depends on
when it began; ``rounds.jsonl`` records it, and the same arrivals give the same weights.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from rich.progress import Progress

from factory.core.errors import NotFound
from factory.core.formats import dump
from factory.core.layout import JOB_FILE, MANIFEST_DIR, PLAN_FILE
from factory.core.locking import folder_lock, lock_state
from factory.core.run_records import RoundRow
from factory.core.storage import OutputStore
from factory.datasets.dataset import write_json
from factory.datasets.merge import NothingCommitted, held_out_objects, merge_job
from factory.datasets.reader import GraspDataset
from factory.generation.job_output import absolute_uri, read_job, read_plan
from factory.training import run_files as rf
from factory.training.data import EmptyPart
from factory.training.inference import progress_bar, resolve_device
from factory.training.loop import (
    LOG_EVERY_S,
    Data,
    Evaluator,
    Run,
    TrainResult,
    TrainState,
    World,
    check_checkpoint,
    check_run_folder,
    eval_every,
    new_model,
    read_data,
    restore,
    run_precision,
    run_steps,
    tensorboard,
    train_loader,
    train_normalization,
)
from factory.training.record import check_resume_spec, dataset_section, new_record
from factory.training.report import write_card
from factory.training.run_files import ROUNDS, ROUNDS_FILE, append_round, read_rounds
from factory.training.spec import TrainSpec

TRAIN_PCT = 0.8  # the share of the planned objects that train (merge's default split)
_NEXT = ".next"  # where a snapshot is merged before it is named by its version


def batches(rows: int, batch_size: int) -> int:
    """Batches in one pass over ``rows`` training rows (one process: the last, short batch kept)."""
    return -(-rows // batch_size)


class JobStopped(rf.RunError):
    """The followed job stopped before it committed what the run needs; the message says how to go on."""


@dataclass
class _Job:
    """The job a run follows: its store, config hash and the plan's held-out objects."""

    store: OutputStore
    config_hash: str
    held_out: frozenset[str]

    def record(self) -> dict[str, Any]:
        return {
            "job": self.store.uri,
            "config_hash": self.config_hash,
            "train_pct": TRAIN_PCT,
            "held_out": sorted(self.held_out),
        }

    def running(self) -> bool:
        state = lock_state(self.store)
        return bool(state and state.get("alive"))

    def committed(self) -> int:
        """Shard manifests in the job output now (what a new snapshot could hold: a cheap test for change)."""
        return sum(1 for name in self.store.list_dir(MANIFEST_DIR) if name.endswith(".json"))


def follow(
    job_output: str,
    run_dir: str | Path,
    spec: TrainSpec,
    *,
    device: str = "cpu",
    resume: bool = False,
    progress: bool = True,
    poll_s: float = 10.0,
    on_round: Callable[[RoundRow], None] | None = None,
) -> TrainResult:
    """Train ``spec`` (split ``object_wise``) on the job at ``job_output`` as it generates, into ``run_dir``.

    Waits (polling every ``poll_s`` seconds) while the job runs and has committed no trainable snapshot (both
    classes in training, a validation datapoint); refuses (:class:`JobStopped`) when the job is not running and
    cannot give what the run needs. ``resume`` continues from ``RUN/checkpoints/last.safetensors``.
    ``on_round(row)`` is called as each round begins, with its rounds.jsonl row."""
    if spec.split != "object_wise":
        raise rf.RunError(
            f"--follow validates on objects held out from the job's plan: the split must be object_wise, not "
            f"{spec.split!r}"
        )
    path = Path(run_dir)
    dev = resolve_device(device)
    job = _open_job(job_output, spec, poll_s)
    with folder_lock(path, "factory train --follow"):
        check_run_folder(path, resume)
        return _Follower(job, path, spec, dev, progress, poll_s, on_round).run(resume)


def _open_job(job_output: str, spec: TrainSpec, poll_s: float) -> _Job:
    """The job at ``job_output`` once its plan exists (waited for while its driver runs), refused when its plan
    cannot give ``spec`` a training and a validation part (too few objects, a family to exclude it lacks)."""
    store = OutputStore(absolute_uri(job_output))
    job = _Job(store, "", frozenset())
    # A job started at the same time is waited for: its driver holds the output's lock before it writes anything.
    while not store.exists(JOB_FILE) and job.running():
        time.sleep(poll_s)
    if not store.exists(JOB_FILE):
        raise NotFound(f"{store.uri}: no {JOB_FILE}: not a job output")
    record, job_spec = read_job(store)
    job.config_hash = record.config_hash
    while not store.exists(PLAN_FILE):
        if not job.running():
            raise JobStopped(f"{store.uri}: no {PLAN_FILE} and no driver running: start the job first")
        time.sleep(poll_s)
    plan = read_plan(store)
    job.held_out = held_out_objects(plan, job_spec.seed, TRAIN_PCT)
    if not job.held_out or len(job.held_out) == len(plan.objects):
        part = "validation" if not job.held_out else "training"
        raise rf.RunError(
            f"{store.uri}: its plan's {len(plan.objects)} object(s) leave no {part} object when {TRAIN_PCT:.0%} of "
            "them train; follow a job of more objects"
        )
    families = {o.family for o in plan.objects}
    unknown = sorted(set(spec.exclude_families) - families)
    if unknown:
        raise rf.RunError(
            f"{store.uri}: cannot exclude families {', '.join(unknown)}: not in the job's plan (its families: "
            f"{', '.join(sorted(f for f in families if f)) or 'none recorded'})"
        )
    return job


class _Follower:
    """One `factory train --follow` call: the rounds from where the run stands to its end."""

    def __init__(
        self,
        job: _Job,
        path: Path,
        spec: TrainSpec,
        dev: torch.device,
        progress: bool,
        poll_s: float,
        on_round: Callable[[RoundRow], None] | None,
    ) -> None:
        self.job, self.path, self.spec, self.dev = job, path, spec, dev
        self.progress, self.poll_s, self.on_round = progress, poll_s, on_round
        self.world = World()
        self.rounds: list[RoundRow] = []
        self.record: dict[str, Any] | None = None
        self.precision = "fp32"  # the run's (run_precision), set when its record is read or written
        self.attempted: int | None = None  # the manifests the last snapshot attempt saw (None: none yet)

    def run(self, resume: bool) -> TrainResult:
        path, spec, world = self.path, self.spec, self.world
        model = optimizer = None
        state, final_pending = TrainState(), False
        if resume:
            self.record = rf.read_record(path)
            self._check_resume()
            self.rounds = read_rounds(path)
            self.precision = run_precision(spec, self.record, self.dev, world)
            model, optimizer = new_model(spec, self.record["normalization"], self.dev, self.precision)
            state, final_pending, saved = restore(rf.last_checkpoint(path), model, optimizer, world)
            norm = self.record["normalization"]
            check_checkpoint(rf.last_checkpoint(path), saved, model, norm, spec, self._written_in(state, saved))
        elif (path / ROUNDS_FILE).exists():  # a run killed before its record (check_run_folder found none)
            shutil.rmtree(path / ROUNDS, ignore_errors=True)
            (path / ROUNDS_FILE).unlink()
        metrics_rows = [r for r in rf.read_metrics(path) if r.get("step", 0) <= state.step] if resume else []
        writer = tensorboard(path, state.step) if resume else None
        started = time.perf_counter()
        step_at_start, overhead = state.step, 0.0
        run: Run | None = None
        with progress_bar(self.progress) as bar:
            log_every = LOG_EVERY_S if self.progress and not bar.console.is_terminal else 0.0
            while True:
                begun = time.perf_counter()
                row = self._round(state, bar)
                data = read_data(self._snapshot(row.version_id), spec, self._trained_before())
                if model is None or optimizer is None:  # round 0 of a new run: its normalisation and record
                    norm = train_normalization(data, spec)
                    self.precision = run_precision(spec, None, self.dev, world)
                    model, optimizer = new_model(spec, norm, self.dev, self.precision)
                    self._write_record(data, norm)
                    writer = tensorboard(path, 0)
                else:
                    self._update_record(data)
                run = self._round_run(row, data, model, optimizer, state, metrics_rows, writer)
                if state.batch == 0 and state.epoch == row.round:  # its first step: the checkpoint names it
                    if row.round and row.version_id != self.rounds[row.round - 1].version_id:
                        # Another validation set: the best so far was measured on a smaller one.
                        state.best = None
                    run.save_last(state)
                self._prune(row.version_id)  # the last checkpoint is of this round: the snapshots before can go
                for task in list(bar.task_ids):  # the rounds before's lines
                    bar.remove_task(task)
                evaluator = Evaluator(run, bar, log_every, None)
                now = time.perf_counter()
                overhead += now - begun  # the snapshot, and any wait for shards: not training time
                overhead += run_steps(run, state, evaluator, bar, log_every, now)
                if final_pending and state.step == step_at_start:  # resumed after a kill in the final evaluation
                    evaluator.point(state, True, run.lr_at(state.step - 1))
                final_pending = False
                if run.total is not None and state.step >= run.total:
                    break
                run.save_last(state)  # the round is over: a kill while the next one snapshots keeps its steps
        seconds = time.perf_counter() - started
        assert run is not None and self.record is not None  # noqa: S101 - the loop ran at least one round
        if writer is not None:
            writer.close()
        write_card(path, rf.read_record(path), run.metrics_rows, state.best)
        images = (state.step - step_at_start) * spec.batch_size
        complete = next((r for r in self.rounds if r.complete), None)
        epochs = (state.step - complete.start_step) / run.per_epoch if complete is not None else 0.0
        final = run.metrics_rows[-1] if run.metrics_rows else {}
        rate = images / max(seconds - overhead, 1e-9)
        return TrainResult(path, state.step, epochs, final, state.best, seconds, rate)

    def _written_in(self, state: TrainState, saved: dict[str, Any]) -> str:
        """The snapshot version the last checkpoint must name: its round's, or at a round's first step the one
        before's (a checkpoint written as that round ended, before the new one was recorded and saved)."""
        if not self.rounds:
            raise rf.DamagedRun(f"{self.path}: a checkpoint but no {ROUNDS_FILE}")
        rounds = self.rounds
        allowed = {rounds[min(state.epoch, len(rounds) - 1)].version_id}
        if state.batch == 0 and 0 < state.epoch <= len(rounds):
            allowed.add(rounds[state.epoch - 1].version_id)
        named = saved.get("dataset_version")
        return named if named in allowed else sorted(allowed)[0]

    def _check_resume(self) -> None:
        assert self.record is not None  # noqa: S101 - read by the caller
        recorded = self.record.get("follow")
        if recorded is None:
            raise rf.RunError(f"{self.path}: not a --follow run (it trained on {self.record['dataset']['path']})")
        given = self.job.record()
        wrong = [f"{k} {recorded.get(k)!r} (now: {v!r})" for k, v in given.items() if recorded.get(k) != v]
        if wrong:
            raise rf.RunError(f"{self.path}: followed another job: " + "; ".join(wrong))
        check_resume_spec(self.path, self.record, self.spec)
        if self.record["spec"] != self.spec.model_dump(mode="json"):  # a field that may change did
            self.record = {**self.record, "spec": self.spec.model_dump(mode="json")}
            rf.write_record(self.path, self.record)

    # -- rounds ------------------------------------------------------------------------------------------------

    def _round(self, state: TrainState, bar: Progress) -> RoundRow:
        """The round ``state`` is in: a recorded one (resumed mid-round), else a new one, snapshotted now."""
        if state.epoch < len(self.rounds):
            return self.rounds[state.epoch]
        if self.rounds and self._finished(state.step):  # resumed at the end: no new round to open
            return self.rounds[-1]
        if state.epoch != len(self.rounds) or state.batch != 0:
            raise rf.RunError(
                f"{rf.last_checkpoint(self.path)}: round {state.epoch} batch {state.batch}, but {ROUNDS_FILE} "
                f"records {len(self.rounds)} round(s)"
            )
        row = self._new_round(state.step, bar)
        self.rounds.append(row)
        append_round(self.path, row)
        if self.on_round is not None:
            self.on_round(row)
        return row

    def _finished(self, step: int) -> bool:
        """Whether ``step`` is the run's last: ``max_steps``, or ``epochs`` passes after the first complete round
        (of its training part's batches: one process keeps every batch)."""
        total = self._total()
        return total is not None and step >= total

    def _total(self) -> int | None:
        """The run's last step: ``epochs`` passes after the first complete round began, or ``max_steps`` if
        sooner; None while neither is known."""
        spec = self.spec
        complete = next((r for r in self.rounds if r.complete), None)
        ends = [] if spec.max_steps is None else [spec.max_steps]
        if complete is not None:
            ends.append(complete.start_step + spec.epochs * batches(complete.train, spec.batch_size))
        return min(ends) if ends else None

    def _new_round(self, step: int, bar: Progress) -> RoundRow:
        last = self.rounds[-1] if self.rounds else None
        if last is not None and last.complete:
            return self._row(len(self.rounds), step, last, bar)
        waited = False
        while True:
            running = self.job.running()  # before the snapshot: a job that ends meanwhile is seen next time
            committed = self.job.committed()
            if committed != self.attempted:  # merge again only when the job has committed more
                self.attempted = committed
                made = self._snapshot_now()
                if made is not None and (last is None or made.version_id != last.version_id):
                    return self._row(len(self.rounds), step, made, bar)
            uri = self.job.store.uri
            if last is not None:
                if running:  # nothing new yet: another pass over the same shards while the job goes on
                    return self._row(len(self.rounds), step, last, bar)
                raise JobStopped(
                    f"{uri}: the job stopped with {last.missing} planned part(s) not committed; `factory resume "
                    f"{uri}`, then continue this run with --follow --resume (or, for parts that cannot be made, "
                    f"`factory merge {uri} --allow-partial` and train on that dataset)"
                )
            if not running:
                raise JobStopped(
                    f"{uri}: the job is not running and has not committed a trainable snapshot (both labels among "
                    "training objects, a validation datapoint); start or resume it first"
                )
            if not waited:
                bar.console.print(f"waiting for the job's first shards ({self.job.store.uri})", highlight=False)
                waited = True
            time.sleep(self.poll_s)

    def _row(self, index: int, step: int, made: RoundRow, bar: Progress) -> RoundRow:
        row = RoundRow(**{**dump(made), "round": index, "start_step": step, "started_at": time.time()})
        state = "complete" if row.complete else f"{row.missing} part(s) to come"
        bar.console.print(
            f"round {index}: {row.shards:,} shards, {row.train:,} training and {row.val:,} validation datapoints "
            f"(job {state})",
            highlight=False,
        )
        return row

    def _snapshot_now(self) -> RoundRow | None:
        """Merge what the job has committed into a snapshot named by its version; None while it has nothing to
        train on. The row's round and start step are the caller's to set."""
        rounds = self.path / ROUNDS
        rounds.mkdir(parents=True, exist_ok=True)
        work = rounds / _NEXT
        if work.exists():  # a snapshot a killed run left unnamed
            shutil.rmtree(work)
        try:
            result = merge_job(
                self.job.store.uri,
                work,
                allow_partial=True,
                train_pct=TRAIN_PCT,
                progress=False,
                held_out=self.job.held_out,
                report=False,
            )
        except NothingCommitted:
            return None
        try:
            data = read_data(work, self.spec)
        except EmptyPart:
            shutil.rmtree(work)
            if not result.missing:  # the complete job gives no more than this
                raise
            return None
        version = result.version_id
        target = self._snapshot(version)
        if target.exists():  # the snapshot of a round before (its shards unchanged)
            shutil.rmtree(work)
        else:
            listed = {
                "version_id": version,
                "shards": [row.shard_id for row in data.ds.record.shards],
                "train_objects": data.objects[1],  # the keys of its training part's objects
            }
            write_json(rounds / f"{version}.shards.json", listed)
            work.rename(target)
        return RoundRow(
            round=0,
            start_step=0,
            version_id=version,
            shards=result.shards,
            datapoints=result.datapoints,
            train=len(data.split.train),
            val=len(data.split.val),
            complete=not result.missing,
            missing=len(result.missing),
            started_at=0.0,
        )

    def _snapshot(self, version: str) -> Path:
        return self.path / ROUNDS / version

    def _prune(self, keep: str) -> None:
        """Remove the snapshots of rounds that are over (the current one stays)."""
        for entry in (self.path / ROUNDS).iterdir():
            if entry.is_dir() and entry.name != keep:
                shutil.rmtree(entry)

    def _round_run(
        self,
        row: RoundRow,
        data: Data,
        model: Any,
        optimizer: torch.optim.Optimizer,
        state: TrainState,
        metrics_rows: list[dict[str, Any]],
        writer: Any,
    ) -> Run:
        spec = self.spec
        loader = train_loader(data, spec, self.world, self.dev)
        # rounds.jsonl's counts decide where the run ends (_total): each is checked against the snapshot it names.
        for recorded in self.rounds:
            sizes = (recorded.train, recorded.val)
            if recorded.version_id == data.ds.version and sizes != (len(data.split.train), len(data.split.val)):
                raise rf.DamagedRun(
                    f"{self.path / ROUNDS_FILE}: round {recorded.round} records {sizes[0]:,} training and "
                    f"{sizes[1]:,} validation datapoints, but its snapshot {data.ds.uri} holds "
                    f"{len(data.split.train):,} and {len(data.split.val):,}"
                )
        per_epoch = loader.batches.batches_per_epoch
        if per_epoch != batches(len(data.split.train), spec.batch_size):  # what _total counts a pass as
            raise rf.RunError(
                f"the loader cuts {len(data.split.train):,} rows into {per_epoch} batches of {spec.batch_size}"
            )
        inside = state.epoch == row.round and 0 <= state.batch < per_epoch
        at_end = state.epoch == row.round + 1 and state.batch == 0  # a finished run, resumed
        if not (
            (inside and state.step == row.start_step + state.batch)
            or (at_end and state.step == row.start_step + per_epoch)
        ):
            raise rf.RunError(
                f"{rf.last_checkpoint(self.path)}: step {state.step} is not round {row.round}'s batch {state.batch} "
                f"(it began at step {row.start_step}, {per_epoch} batches); the checkpoint does not fit {ROUNDS_FILE}"
            )
        complete = next((r for r in self.rounds if r.complete), None)
        total = self._total()
        stop = row.start_step + per_epoch if total is None else min(total, row.start_step + per_epoch)
        return Run(
            path=self.path,
            spec=spec,
            world=self.world,
            dev=self.dev,
            precision=self.precision,
            data=data,
            model=model,
            trainable=model,
            optimizer=optimizer,
            loader=loader,
            val_set=GraspDataset(data.ds.uri, spec.split, "val", rows=data.split.val),
            per_epoch=per_epoch,
            total=total,
            stop=stop,
            eval_every=eval_every(spec, per_epoch),
            metrics_rows=metrics_rows,
            writer=writer,
            lr_origin=complete.start_step if complete is not None else 0,
            lr_hold=complete is None,
            round_index=row.round,
            round_start=row.start_step,
        )

    # -- the record ---------------------------------------------------------------------------------------------

    def _write_record(self, data: Data, norm: dict[str, Any]) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        rf.write_objects(self.path, data.objects[1])
        record = new_record(
            self.spec, data.ds, data.split, data.objects[0], norm, data.noise, self.dev.type, self.precision, 1
        )
        self.record = {**record, "follow": self.job.record()}
        rf.write_record(self.path, self.record)

    def _trained_before(self) -> list[str]:
        """The keys of the objects the recorded rounds trained on (each snapshot's shard list keeps its own)."""
        keys: set[str] = set()
        for version in {r.version_id for r in self.rounds}:
            keys.update(rf.round_shards(self.path, version)["train_objects"])
        return sorted(keys)

    def _update_record(self, data: Data) -> None:
        """train.json's dataset: the current round's snapshot, its counts and the objects trained on so far."""
        assert self.record is not None  # noqa: S101 - read or written at round 0
        fresh = dataset_section(self.spec, data.ds, data.split, data.objects[0])
        if fresh != self.record["dataset"]:
            rf.write_objects(self.path, data.objects[1])
            self.record = {**self.record, "dataset": fresh}
            rf.write_record(self.path, self.record)
