"""`factory train --follow`: training on a job's shards as they are committed.

The arrivals are staged: a copy of the finished tiny job whose shards appear group by group (data first, the
manifest last, as a shard task commits), so each round's snapshot is known in advance and the tests can say
exactly what it must hold. A driver lock held by the test makes the copy a running job where that matters.
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner
from test_training import quick, weights

from factory.cli import cli
from factory.core.formats import ShardManifest, parse
from factory.core.layout import MANIFEST_DIR
from factory.core.locking import DriverLock
from factory.core.storage import OutputStore
from factory.datasets.dataset import Dataset
from factory.datasets.merge import held_out_objects
from factory.generation.job_output import read_job, read_plan
from factory.training import follow as follow_module
from factory.training import run_files as rf
from factory.training.follow import JobStopped, follow
from factory.training.loop import train
from factory.training.record import check_resume
from factory.training.run_files import ROUNDS, read_rounds, shards_at

SPEC = {"split": "object_wise", "eval_every_epochs": 1.0}


def spec(**overrides):
    return quick(**{**SPEC, **overrides})


def manifests(job: Path) -> dict[str, ShardManifest]:
    return {p.stem: parse(ShardManifest, p.read_bytes(), str(p)) for p in sorted((job / MANIFEST_DIR).glob("*.json"))}


def held_out(job: Path) -> frozenset[str]:
    store = OutputStore(str(job))
    return held_out_objects(read_plan(store), read_job(store)[1].seed)


def staged(job: Path, target: Path) -> tuple[Path, list[str]]:
    """A copy of ``job`` with no shard committed yet, and its shard ids in generation order."""
    shutil.copytree(job, target, ignore=shutil.ignore_patterns("manifests", "shards", ".lock*"))
    (target / MANIFEST_DIR).mkdir()
    (target / "shards").mkdir()
    found = manifests(job)
    order = sorted(found, key=lambda s: (found[s].object_label, found[s].stable_pose.index))
    return target, order


def commit(job: Path, target: Path, shard_ids: list[str]) -> None:
    """Commit ``shard_ids`` of ``job`` in ``target`` as a shard task does: the data, then the manifest."""
    for shard in shard_ids:
        for data in (job / "shards").glob(f"{shard}*"):
            (shutil.copytree if data.is_dir() else shutil.copy2)(data, target / "shards" / data.name)
        shutil.copy2(job / MANIFEST_DIR / f"{shard}.json", target / MANIFEST_DIR / f"{shard}.json")


def first_group(job: Path, order: list[str]) -> list[str]:
    """A trainable first arrival: the first shard of every object (both labels among the training objects and a
    validation object, as the tiny job's shards have)."""
    found = manifests(job)
    seen: set[str] = set()
    group = []
    for shard in order:
        if found[shard].object_id not in seen:
            seen.add(found[shard].object_id)
            group.append(shard)
    return group


def split_objects(dataset: Path, part: str) -> set[str]:
    """The objects of a dataset's ``part`` of its object-wise split (which keeps every shard whole)."""
    ds = Dataset(dataset)
    train, val = ds.split("object_wise")
    rows = set((train if part == "train" else val).tolist())
    return {r.object_id for r in ds.record.shards if r.count and r.start in rows}


def snapshot_objects(run: Path, version: str, part: str) -> set[str]:
    return split_objects(run / ROUNDS / version, part)


def test_the_plan_holds_out_the_objects_a_complete_merge_validates_on(tiny_job, tiny_dataset):
    assert not Dataset(tiny_dataset).record.missing
    assert held_out(tiny_job) == split_objects(tiny_dataset, "val")


def test_following_a_finished_job_is_the_ordinary_run_of_its_snapshot(tiny_job, tmp_path):
    result = follow(str(tiny_job), tmp_path / "run", spec(), progress=False)
    rounds = read_rounds(tmp_path / "run")
    assert [r.round for r in rounds] == [0, 1] and all(r.complete for r in rounds)
    assert len({r.version_id for r in rounds}) == 1
    version = rounds[0].version_id
    assert [p.name for p in (tmp_path / "run" / ROUNDS).iterdir() if p.is_dir()] == [version]
    record = rf.read_record(tmp_path / "run")
    assert record["dataset"]["version_id"] == version and record["follow"]["held_out"] == sorted(held_out(tiny_job))
    # The snapshot validates on the held-out objects and trains on all the others.
    assert snapshot_objects(tmp_path / "run", version, "val") == held_out(tiny_job)
    assert not snapshot_objects(tmp_path / "run", version, "train") & held_out(tiny_job)

    ordinary = train(tmp_path / "run" / ROUNDS / version, tmp_path / "ordinary", spec(), progress=False)
    assert result.steps == ordinary.steps == rounds[1].start_step * 2
    a, b = (
        weights(tmp_path / "run" / "checkpoints" / "last.safetensors"),
        weights(tmp_path / "ordinary" / "checkpoints" / "last.safetensors"),
    )
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert result.final["val_accuracy"] == ordinary.final["val_accuracy"]


class Arrivals:
    """A staged copy of the tiny job: the first shard of every object committed before the run, the rest as
    round 0 begins, so round 0 sees the first group and round 1 every shard."""

    def __init__(self, tiny_job: Path, root: Path, run: Path) -> None:
        self.source, self.run = tiny_job, run
        self.job, self.order = staged(tiny_job, root / "job")
        self.first = first_group(tiny_job, self.order)
        commit(tiny_job, self.job, self.first)
        self.parts: list[tuple[set[str], set[str]]] = []  # each round's snapshot: its training and validation objects

    def on_round(self, row) -> None:
        self.parts.append(tuple(snapshot_objects(self.run, row.version_id, p) for p in ("train", "val")))
        if row.round == 0:
            commit(self.source, self.job, [s for s in self.order if s not in self.first])

    def follow(self, train_spec, **kw):
        return follow(str(self.job), self.run, train_spec, progress=False, on_round=self.on_round, **kw)


def test_rounds_train_on_the_shards_committed_when_each_began(tiny_job, tmp_path):
    arrivals = Arrivals(tiny_job, tmp_path, tmp_path / "run")
    result = arrivals.follow(spec(epochs=1))
    rounds = read_rounds(tmp_path / "run")
    assert [r.complete for r in rounds] == [False, True]
    assert rounds[0].shards == len(arrivals.first) and rounds[1].shards == len(arrivals.order)
    # Which shards each step trained on: round 0's steps the first group, round 1's all of them.
    assert sorted(shards_at(tmp_path / "run", 1)[1]) == sorted(arrivals.first)
    assert shards_at(tmp_path / "run", rounds[1].start_step)[0].round == 0
    assert sorted(shards_at(tmp_path / "run", rounds[1].start_step + 1)[1]) == sorted(arrivals.order)
    # One complete pass after the job completed, then the final evaluation on every held-out datapoint.
    final = Dataset(tmp_path / "run" / ROUNDS / rounds[1].version_id)
    per_epoch = -(-len(final.split("object_wise")[0]) // 64)
    assert result.steps == rounds[1].start_step + per_epoch
    assert result.final["val_count"] == len(final.split("object_wise")[1])
    # The best checkpoint is of the complete job's validation set, not of round 0's smaller one.
    assert result.best is not None and result.best["step"] > rounds[1].start_step
    # The held-out objects: never trained on in any round, and all a round validates on.
    present = {m.object_id for m in manifests(tiny_job).values()}
    assert len(arrivals.parts) == len(rounds)
    for trained_on, validated_on in arrivals.parts:
        assert validated_on == held_out(tiny_job) & present
        assert trained_on == present - held_out(tiny_job)
    # Only the current round's snapshot is kept; every snapshot's shard list is.
    kept = sorted(p.name for p in (tmp_path / "run" / ROUNDS).iterdir())
    assert kept == sorted([rounds[1].version_id, *(f"{r.version_id}.shards.json" for r in rounds)])


def test_the_learning_rate_holds_until_the_job_is_complete(tiny_job, tmp_path):
    arrivals = Arrivals(tiny_job, tmp_path, tmp_path / "run")
    arrivals.follow(spec(epochs=1, optimizer={"decay_epochs": 0.01, "decay_rate": 0.5}, eval_every_steps=1))
    rounds = read_rounds(tmp_path / "run")
    rows = rf.read_metrics(tmp_path / "run")
    during = [r["lr"] for r in rows if r["step"] <= rounds[1].start_step]
    after = [r["lr"] for r in rows if r["step"] > rounds[1].start_step + 1]
    assert during and set(during) == {0.01}
    assert after and after[-1] < 0.01 and after == sorted(after, reverse=True)


def test_a_run_stopped_mid_round_resumes_to_the_same_weights(tiny_job, tmp_path):
    whole = Arrivals(tiny_job, tmp_path / "a", tmp_path / "whole")
    uninterrupted = whole.follow(spec(epochs=1, batch_size=32))
    rounds = read_rounds(tmp_path / "whole")
    middle = rounds[1].start_step + 1
    assert middle < uninterrupted.steps  # inside round 1
    parts = Arrivals(tiny_job, tmp_path / "b", tmp_path / "parts")
    assert parts.follow(spec(epochs=1, batch_size=32, max_steps=middle)).steps == middle
    resumed = follow(str(parts.job), tmp_path / "parts", spec(epochs=1, batch_size=32), resume=True, progress=False)
    assert resumed.steps == uninterrupted.steps
    assert [r.version_id for r in read_rounds(tmp_path / "parts")] == [r.version_id for r in rounds]
    a = weights(tmp_path / "whole" / "checkpoints" / "last.safetensors")
    b = weights(tmp_path / "parts" / "checkpoints" / "last.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    # Resumed when it is over, it opens no round and takes no step.
    again = follow(str(parts.job), tmp_path / "parts", spec(epochs=1, batch_size=32), resume=True, progress=False)
    assert again.steps == uninterrupted.steps and len(read_rounds(tmp_path / "parts")) == len(rounds)


class Killed(Exception):
    """What a test raises where a kill would stop the run."""


@pytest.mark.parametrize("where", ["before round 1 is recorded", "after it is recorded", "after its first checkpoint"])
def test_a_kill_at_a_round_boundary_resumes_to_the_same_weights(tiny_job, tmp_path, monkeypatch, where):
    small = spec(epochs=1, batch_size=32)
    Arrivals(tiny_job, tmp_path / "a", tmp_path / "whole").follow(small)
    parts = Arrivals(tiny_job, tmp_path / "b", tmp_path / "parts")
    if where == "before round 1 is recorded":
        recorded = follow_module.append_round

        def append_round(run, row):
            if row.round == 1:
                raise Killed
            recorded(run, row)

        monkeypatch.setattr(follow_module, "append_round", append_round)
    elif where == "after it is recorded":
        arrive = parts.on_round

        def on_round(row):
            arrive(row)
            if row.round == 1:
                raise Killed

        parts.on_round = on_round
    else:
        prune = follow_module._Follower._prune

        def pruned(self, keep):
            if len(self.rounds) == 2:
                raise Killed
            prune(self, keep)

        monkeypatch.setattr(follow_module._Follower, "_prune", pruned)
    with pytest.raises(Killed):
        parts.follow(small)
    monkeypatch.undo()
    follow(str(parts.job), tmp_path / "parts", small, resume=True, progress=False)
    assert [r.version_id for r in read_rounds(tmp_path / "parts")] == [
        r.version_id for r in read_rounds(tmp_path / "whole")
    ]
    a = weights(tmp_path / "whole" / "checkpoints" / "last.safetensors")
    b = weights(tmp_path / "parts" / "checkpoints" / "last.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_an_edited_round_count_is_refused_naming_both(tiny_job, tmp_path):
    run = tmp_path / "run"
    follow(str(tiny_job), run, spec(max_steps=1), progress=False)
    rows = (run / "rounds.jsonl").read_text().splitlines()
    edited = json.loads(rows[0])
    real = edited["train"]
    edited["train"] = real * 10  # would move the run's end ten epochs away
    (run / "rounds.jsonl").write_text(json.dumps(edited) + "\n" + "".join(r + "\n" for r in rows[1:]))
    with pytest.raises(rf.DamagedRun, match=rf"records {real * 10:,} training .* holds {real:,}"):
        follow(str(tiny_job), run, spec(), resume=True, progress=False)


def test_a_running_job_is_waited_for_and_followed_to_its_end(tiny_job, tmp_path):
    job, order = staged(tiny_job, tmp_path / "job")
    lock = DriverLock(OutputStore(str(job)), "factory run")
    lock.acquire()

    def generate() -> None:  # the job's shards, a few at a time, then the driver's end
        try:
            time.sleep(1.0)
            for i in range(0, len(order), 2):
                commit(tiny_job, job, order[i : i + 2])
                time.sleep(0.5)
        finally:
            lock.release()

    generator = threading.Thread(target=generate)
    generator.start()
    try:
        result = follow(str(job), tmp_path / "run", spec(epochs=1), progress=False, poll_s=0.2)
    finally:
        generator.join()
    rounds = read_rounds(tmp_path / "run")
    assert rounds[-1].complete and rounds[-1].shards == len(order)
    assert all(a.shards <= b.shards for a, b in zip(rounds, rounds[1:], strict=False))
    assert result.final["val_count"] == rounds[-1].val


def test_a_job_that_stopped_is_refused_with_what_to_do(tiny_job, tmp_path):
    job, order = staged(tiny_job, tmp_path / "job")
    with pytest.raises(JobStopped, match="not running and has not committed a trainable snapshot"):
        follow(str(job), tmp_path / "run", spec(), progress=False)
    assert not (tmp_path / "run" / rf.TRAIN_FILE).exists()
    commit(tiny_job, job, first_group(tiny_job, order))
    with pytest.raises(JobStopped, match=r"planned part\(s\) not committed; `factory resume"):
        follow(str(job), tmp_path / "run", spec(), progress=False)
    # The rounds it trained are kept: the run resumes once the job has the rest.
    assert len(read_rounds(tmp_path / "run")) >= 1
    commit(tiny_job, job, [s for s in order if s not in first_group(tiny_job, order)])
    result = follow(str(job), tmp_path / "run", spec(), resume=True, progress=False)
    assert read_rounds(tmp_path / "run")[-1].complete and result.final


def test_follow_refuses_what_it_cannot_do(tiny_job, tiny_dataset, tmp_path):
    with pytest.raises(rf.RunError, match="split must be object_wise"):
        follow(str(tiny_job), tmp_path / "a", spec(split="image_wise"), progress=False)
    with pytest.raises(rf.RunError, match="cannot exclude families toy: not in the job's plan"):
        follow(str(tiny_job), tmp_path / "a", spec(exclude_families=["toy"]), progress=False)
    with pytest.raises(Exception, match="not a job output"):
        follow(str(tiny_dataset), tmp_path / "a", spec(), progress=False)
    follow(str(tiny_job), tmp_path / "run", spec(max_steps=2), progress=False)
    # A followed run resumes only with --follow, on the same job; an ordinary run never with --follow.
    ds = Dataset(rf.read_record(tmp_path / "run")["dataset"]["path"])
    with pytest.raises(rf.RunError, match="resume it with --follow"):
        check_resume(tmp_path / "run", spec(), ds, ({}, []), False)
    other = tmp_path / "other-job"
    shutil.copytree(tiny_job, other)
    with pytest.raises(rf.RunError, match="followed another job"):
        follow(str(other), tmp_path / "run", spec(), resume=True, progress=False)
    train(tiny_dataset, tmp_path / "ordinary", spec(max_steps=1), progress=False)
    with pytest.raises(rf.RunError, match="not a --follow run"):
        follow(str(tiny_job), tmp_path / "ordinary", spec(), resume=True, progress=False)


def test_cli_follows_a_job(tiny_job, tiny_dataset, tmp_path):
    runner = CliRunner()
    both = runner.invoke(cli, ["train", str(tiny_dataset), "--follow", str(tiny_job), "--out", str(tmp_path / "x")])
    assert both.exit_code == 2 and "not both" in both.output
    split = runner.invoke(
        cli, ["train", "--follow", str(tiny_job), "--split", "image_wise", "--out", str(tmp_path / "x")]
    )
    assert split.exit_code == 2 and "object_wise" in split.output
    args = ["train", "--follow", str(tiny_job), "--out", str(tmp_path / "run"), "--max-steps", "3", "--json"]
    args += ["--no-progress", "--set", "batch_size=64", "--set", "num_workers=0", "--set", "model.variant=head"]
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["steps"] == 3
    assert rf.read_record(tmp_path / "run")["follow"]["job"] == str(tiny_job)
