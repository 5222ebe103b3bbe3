"""Time to a validation accuracy: training while the job generates (`factory train --follow`) against generating
first and training after.

    python bench/bench_follow.py --work DIR --finished JOB_OUTPUT --finished-seconds S [--job jobs/dexnet2.yaml]
        [--max-steps 2500] [--eval-every 250] [--gen-cpus 1] [--train-threads 1] [--targets 0.75,0.8,0.85]

* **stream**: ``factory run JOB --out DIR/stream-job`` (a local Ray of ``--gen-cpus`` CPUs) and, at the same moment,
  ``factory train --follow DIR/stream-job`` (``--train-threads`` torch threads), until the run reaches
  ``--max-steps``; then the job is interrupted (it resumes like any other). The CPU seconds each side used are
  read from /proc (each command's process tree, sampled every 2 s): the split of the cores between them.
* **then-train**: ``factory train --follow FINISHED`` on a finished output of the same job, with every core; its
  clock starts at ``--finished-seconds``, the generation wall time of that output measured alone on this machine
  (bench_job.py, or the job's own log), so that its figures are time since the job started too.
* **evaluate**: every kept checkpoint (an evaluation every ``--eval-every`` steps) of both runs is scored on one
  fixed set, ``--eval-datapoints`` of the datapoints of the objects the plan holds out (100 random ones in each of
  as many random chunks: many objects, few chunk decodes), from the complete job
  (the then-train run's snapshot): both runs hold out the same objects, so this is a like-for-like figure, unlike
  the runs' own evaluations, whose validation set grows with the job while it streams.

Emits, per run and checkpoint, the accuracy and the seconds since the job started; per target accuracy, each way's
time to reach it and their ratio. Both runs train gqcnn-2017 with no loader workers in the precision ``auto``
resolves to on this CPU (recorded). Figures hold for this machine's CPU only (named in each line).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from common import emit

from factory.core.seeding import rng_for
from factory.datasets.reader import GraspDataset
from factory.training import run_files as rf
from factory.training.evaluate import load_run_checkpoint
from factory.training.inference import evaluate_model
from factory.training.run_files import ROUNDS, read_rounds

BENCH = "follow"
FACTORY = str(Path(sys.executable).with_name("factory"))
TICK = os.sysconf("SC_CLK_TCK")


def tree_cpu_seconds(root: int) -> float:
    """CPU seconds of process ``root`` and every live descendant (with the children it has reaped)."""
    parents: dict[int, int] = {}
    times: dict[int, float] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        pid = int(entry)
        parents[pid] = int(fields[1])
        utime, stime, cutime, cstime = (int(x) for x in fields[11:15])
        times[pid] = (utime + stime + (cutime + cstime if pid == root else 0)) / TICK
    total, stack = 0.0, [root]
    children: dict[int, list[int]] = {}
    for pid, parent in parents.items():
        children.setdefault(parent, []).append(pid)
    while stack:
        pid = stack.pop()
        total += times.get(pid, 0.0)
        stack.extend(children.get(pid, []))
    return total


class CpuMeter:
    """The last sample of each process tree's CPU seconds, taken every ``every`` seconds in a thread."""

    def __init__(self, roots: dict[str, int], every: float = 2.0) -> None:
        self.roots, self.every = roots, every
        self.seconds = dict.fromkeys(roots, 0.0)
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.done.wait(self.every):
            for name, pid in self.roots.items():
                self.seconds[name] = max(self.seconds[name], tree_cpu_seconds(pid))

    def stop(self) -> dict[str, float]:
        self.done.set()
        self.thread.join()
        return self.seconds


def follow_command(job: Path, run: Path, args) -> list[str]:
    sets = {
        "num_workers": 0,
        "precision": "auto",
        "eval_every_steps": args.eval_every,
        "eval_max_datapoints": 5000,
        "keep_evaluation_checkpoints": "true",
    }
    command = [FACTORY, "train", "--follow", str(job), "--out", str(run), "--config", "gqcnn-2017"]
    command += ["--max-steps", str(args.max_steps), "--poll", "5", "--no-progress"]
    for key, value in sets.items():
        command += ["--set", f"{key}={value}"]
    return command


def stream(args, work: Path) -> dict:
    job, run = work / "stream-job", work / "stream-run"
    env = {**os.environ, "OMP_NUM_THREADS": str(args.train_threads)}
    started = time.time()
    gen = subprocess.Popen(
        [FACTORY, "run", args.job, "--out", str(job), "--set", f"scheduler.num_cpus={args.gen_cpus}", "--no-progress"],
        stdout=open(work / "stream-job.log", "w"),  # noqa: SIM115 - closed with the process
        stderr=subprocess.STDOUT,
    )
    while not (job / "job.json").exists():  # as a user would: the job first, then the run that follows it
        if gen.poll() is not None:
            raise SystemExit(f"the job failed ({gen.returncode}): see {work / 'stream-job.log'}")
        time.sleep(0.5)
    trainer = subprocess.Popen(
        follow_command(job, run, args),
        env=env,
        stdout=open(work / "stream-run.log", "w"),  # noqa: SIM115
        stderr=subprocess.STDOUT,
    )
    meter = CpuMeter({"generation": gen.pid, "training": trainer.pid})
    code = trainer.wait()
    wall = time.time() - started
    cpu = meter.stop()
    # SIGTERM: a background process ignores SIGINT. The job resumes like any other; the measurement is over.
    gen.send_signal(signal.SIGTERM)
    gen.wait(timeout=600)
    if code:
        raise SystemExit(f"the streaming run failed ({code}): see {work / 'stream-run.log'}")
    committed = len(list((job / "manifests").glob("*.json")))
    return {"started": started, "wall_s": wall, "cpu_s": cpu, "shards_committed": committed}


def then_train(args, work: Path) -> dict:
    """The run on the finished job, one step past ``--max-steps`` so that step ``--max-steps`` is an ordinary
    evaluation (its checkpoint written at once), stopped there: its final evaluation of every held-out datapoint
    is not part of the measurement."""
    run = work / "base-run"
    args_past = argparse.Namespace(**{**vars(args), "max_steps": args.max_steps + 1})
    last = run / rf.CHECKPOINTS / f"step-{args.max_steps}.safetensors"
    started = time.time()
    with open(work / "base-run.log", "w") as log:
        trainer = subprocess.Popen(follow_command(Path(args.finished), run, args_past), stdout=log, stderr=log)
        while not last.exists() and trainer.poll() is None:
            time.sleep(2)
        wall = time.time() - started
        trainer.send_signal(signal.SIGTERM)
        trainer.wait(timeout=600)
    if not last.exists():
        raise SystemExit(f"the then-train run failed ({trainer.returncode}): see {work / 'base-run.log'}")
    return {"started": started - args.finished_seconds, "wall_s": wall}


def spread_sample(chunks: np.ndarray, n: int, rng: np.random.Generator, per_chunk: int = 100) -> np.ndarray:
    """Sorted positions (≈ n) of items whose chunk numbers are ``chunks`` (non-decreasing): ``per_chunk`` random
    items of each of n / per_chunk random chunks, so that the sample spans many objects yet decodes few chunks."""
    ids, starts, counts = np.unique(chunks, return_index=True, return_counts=True)
    picked = rng.choice(len(ids), size=min(len(ids), max(1, n // per_chunk)), replace=False)
    rows = [starts[c] + rng.choice(counts[c], size=min(per_chunk, counts[c]), replace=False) for c in picked]
    return np.sort(np.concatenate(rows))


def evaluate(args, work: Path, origins: dict[str, float]) -> dict[str, list[tuple[int, float, float]]]:
    """(step, seconds since the job started, accuracy on the fixed set) of every kept checkpoint of each run."""
    base = work / "base-run"
    snapshot = base / ROUNDS / read_rounds(base)[-1].version_id
    val = GraspDataset(snapshot, "object_wise", "val")
    positions = spread_sample(val.indices // val.chunk, args.eval_datapoints, rng_for(0, BENCH))
    curves: dict[str, list[tuple[int, float, float]]] = {}
    for name, origin in origins.items():
        run = work / f"{name}-run"
        precision = rf.read_record(run)["precision"]
        points = []
        for path in sorted((run / rf.CHECKPOINTS).glob("step-*.safetensors"), key=lambda p: int(p.stem[5:])):
            _, _, model, _, dev = load_run_checkpoint(run, path.stem, "cpu")
            metrics, _, _ = evaluate_model(model, val, positions, 512, dev, precision)
            step = int(path.stem[5:])
            points.append((step, path.stat().st_mtime - origin, metrics["accuracy"]))
            emit(
                BENCH,
                "accuracy",
                metrics["accuracy"],
                "fraction",
                run=name,
                step=step,
                seconds=points[-1][1],
                images=step * 128,
                precision=precision,
                eval_datapoints=len(positions),
            )
        curves[name] = points
    return curves


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", required=True, type=Path)
    parser.add_argument("--finished", required=True, help="A finished output of --job, generated alone here.")
    parser.add_argument("--finished-seconds", required=True, type=float, help="Its generation wall time (s).")
    parser.add_argument("--job", default="jobs/dexnet2.yaml")
    parser.add_argument("--max-steps", type=int, default=2500)
    parser.add_argument("--eval-every", type=int, default=250)
    parser.add_argument("--gen-cpus", type=int, default=1)
    parser.add_argument("--train-threads", type=int, default=1)
    parser.add_argument("--eval-datapoints", type=int, default=20_000)
    parser.add_argument("--targets", default="0.75,0.8,0.85")
    parser.add_argument("--phase", choices=["all", "stream", "then-train", "evaluate"], default="all")
    args = parser.parse_args()
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    origins_file = work / "origins.json"
    origins = json.loads(origins_file.read_text()) if origins_file.exists() else {}
    if args.phase in ("all", "stream"):
        result = stream(args, work)
        origins["stream"] = result["started"]
        emit(
            BENCH,
            "stream_wall",
            result["wall_s"],
            "s",
            cpu_s=result["cpu_s"],
            gen_cpus=args.gen_cpus,
            train_threads=args.train_threads,
            shards_committed=result["shards_committed"],
        )
        origins_file.write_text(json.dumps(origins))
    if args.phase in ("all", "then-train"):
        result = then_train(args, work)
        origins["base"] = result["started"]
        emit(BENCH, "then_train_wall", result["wall_s"], "s", generation_s=args.finished_seconds)
        origins_file.write_text(json.dumps(origins))
    if args.phase in ("all", "evaluate"):
        curves = evaluate(args, work, origins)
        for target in (float(t) for t in args.targets.split(",")):
            reached = {
                name: next((s for _, s, acc in points if acc >= target), None) for name, points in curves.items()
            }
            stream_s, base_s = reached.get("stream"), reached.get("base")
            ratio = base_s / stream_s if stream_s is not None and base_s is not None else None
            emit(
                BENCH,
                "seconds_to_accuracy",
                -1 if stream_s is None else stream_s,
                "s",
                target=target,
                then_train_s=reached.get("base"),
                then_train_over_stream=ratio,
            )


if __name__ == "__main__":
    main()
