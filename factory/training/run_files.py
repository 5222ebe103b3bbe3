"""The files of a training run folder, and the record that ties it to its spec and dataset.

Layout of RUN/::

    train.json                 resolved spec, dataset version and split sizes, normalisation, code and packages
    objects.json               the keys of the objects training reads (``dataset.objects.train_sha256`` their digest)
    evaluations/*.json         what ``factory evaluate`` measured of the run, one file per dataset, split and part
    train.yaml                 the resolved spec again, as a file `factory train --config` takes
    metrics.jsonl              one JSON object per evaluation
    checkpoints/last.safetensors, best.safetensors
    plots/*.png                loss and accuracy curves, ROC and precision-recall curves
    tensorboard/               TensorBoard event files
    README.md                  the model card
    rounds.jsonl, rounds/      a `--follow` run's rounds: the snapshot each trained on (factory.training.follow)
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import yaml  # type: ignore[import-untyped]  # PyYAML ships no types; types-PyYAML is not a dependency

from factory.core.errors import CorruptDataError, NotFound, Refused
from factory.core.formats import DamagedRecord, dump, parse
from factory.core.hashing import canonical_json, sha256_hex
from factory.core.run_records import MetricsRow, RoundRow, TrainRecord
from factory.core.storage import write_file_atomic
from factory.datasets.dataset import write_json

TRAIN_FILE = "train.json"
SPEC_FILE = "train.yaml"
METRICS_FILE = "metrics.jsonl"
CHECKPOINTS = "checkpoints"
LAST = "last.safetensors"
BEST = "best.safetensors"
PLOTS = "plots"
TENSORBOARD = "tensorboard"
CARD = "README.md"
OBJECTS_FILE = "objects.json"
EVALUATIONS = "evaluations"
BENCHMARKS = "benchmarks"  # factory benchmark's default folders, RUN/benchmarks/<job>/
ROUNDS = "rounds"  # a followed run's snapshots (dataset folders named by version id) and their shard lists
ROUNDS_FILE = "rounds.jsonl"
FORMAT_VERSION = 1


class RunError(Refused, ValueError):
    """A run folder that cannot be used as asked (exists, differs, damaged); the message names it and why."""


class RunNotFound(NotFound, RunError):
    """No training run at that path."""


class DamagedRun(CorruptDataError, RunError):
    """A run folder whose record cannot be read as one."""


def last_checkpoint(run: Path) -> Path:
    return run / CHECKPOINTS / LAST


def best_checkpoint(run: Path) -> Path:
    return run / CHECKPOINTS / BEST


def step_checkpoint(run: Path, step: int) -> Path:
    """The weights kept at the evaluation of ``step`` (``keep_evaluation_checkpoints``): ``step-<step>``."""
    return run / CHECKPOINTS / f"step-{step}.safetensors"


STEP_NAME = re.compile(r"^step-(?P<step>[1-9][0-9]*)$")


def checkpoint_file(run: Path, name: str) -> Path:
    """The checkpoint ``name`` of ``run``: best, last, or step-N (an evaluation's, kept with
    ``keep_evaluation_checkpoints``); RunError for another name, or one the run does not have, naming those it has."""
    match = STEP_NAME.match(name)
    path = {"best": best_checkpoint(run), "last": last_checkpoint(run)}.get(name)
    if match is not None:
        path = step_checkpoint(run, int(match["step"]))
    if path is None:
        raise RunError(f"checkpoint must be best, last or step-N, not {name!r}")
    if not path.exists():
        have = sorted(p.name.removesuffix(".safetensors") for p in (run / CHECKPOINTS).glob("*.safetensors"))
        raise RunError(
            f"{run}: no {CHECKPOINTS}/{path.name} (has training written it yet? it has: {', '.join(have) or 'none'})"
        )
    return path


def write_record(run: Path, record: dict[str, Any]) -> None:
    """``train.json`` and ``train.yaml`` (the spec alone); the record checked as a
    :class:`~factory.core.run_records.TrainRecord` first (a ValidationError is a fault of the writer)."""
    TrainRecord.model_validate(record)
    write_json(run / TRAIN_FILE, record)
    text = yaml.safe_dump(record["spec"], sort_keys=False, allow_unicode=True)
    write_file_atomic(run / SPEC_FILE, text.encode("utf-8"))


def read_record(run: Path) -> dict[str, Any]:
    path = run / TRAIN_FILE
    if not path.is_file():
        raise RunNotFound(f"{path}: no such file; is {run} a training run?")
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RunError(f"{path}: cannot read ({exc.strerror or exc}); is {run} a training run?") from None
    except ValueError as exc:
        raise DamagedRun(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(record, dict) or record.get("format_version") != FORMAT_VERSION:
        raise DamagedRun(f"{path}: not a training record of format {FORMAT_VERSION}")
    try:
        parse(TrainRecord, record, str(path))
    except DamagedRecord as exc:
        raise DamagedRun(str(exc)) from None
    return record


def read_metrics(run: Path) -> list[dict[str, Any]]:
    """The rows of ``metrics.jsonl``, each checked as a :class:`~factory.core.run_records.MetricsRow` (its own fields:
    an older run's rows lack the later ones); :class:`DamagedRun` naming the line and the field otherwise."""
    path = run / METRICS_FILE
    if not path.exists():
        return []
    rows = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if line.strip():
            try:
                rows.append(dump(parse(MetricsRow, line, f"{path}: line {n}")))
            except DamagedRecord as exc:
                raise DamagedRun(str(exc)) from None
    return rows


def write_metrics(run: Path, rows: list[dict[str, Any]]) -> None:
    """Rewrite ``metrics.jsonl`` whole, atomically (it is small: one line per evaluation); every row checked as a
    :class:`~factory.core.run_records.MetricsRow` first (a ValidationError is a fault of the writer)."""
    text = "".join(json.dumps(dump(MetricsRow.model_validate(r)), sort_keys=True, allow_nan=False) + "\n" for r in rows)
    write_file_atomic(run / METRICS_FILE, text.encode("utf-8"))


def objects_digest(keys: list[str]) -> str:
    """The digest of a set of object keys (sorted, canonical JSON): what a run's record keeps of its objects file."""
    return sha256_hex(canonical_json(sorted(keys)))


def write_objects(run: Path, keys: list[str]) -> None:
    """``objects.json``: the sorted keys of the objects training reads (``factory.training.data.row_object_keys``)."""
    write_json(run / OBJECTS_FILE, {"format_version": FORMAT_VERSION, "train": keys})


def read_objects(run: Path, record: dict[str, Any]) -> list[str] | None:
    """The keys of the objects the run trained on, checked against the digest its record keeps; None for a run
    from before the record. :class:`DamagedRun` when the file is missing, damaged or not what the record says."""
    expected = (record["dataset"].get("objects") or {}).get("train_sha256")
    if expected is None:
        return None
    path = run / OBJECTS_FILE
    try:
        keys = json.loads(path.read_text(encoding="utf-8"))["train"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DamagedRun(f"{path}: cannot read the run's training objects ({exc})") from None
    if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys) or objects_digest(keys) != expected:
        raise DamagedRun(
            f"{path}: its objects hash to another digest than {TRAIN_FILE} records ({expected}): the file was changed"
        )
    return keys


def read_rounds(run: Path) -> list[RoundRow]:
    """The rounds of a followed run (rounds.jsonl), checked to follow each other; [] when it has none."""
    where = run / ROUNDS_FILE
    if not where.is_file():
        return []
    rows = []
    for n, line in enumerate(where.read_text(encoding="utf-8").splitlines(), 1):
        try:
            rows.append(parse(RoundRow, line, f"{where}: line {n}"))
        except DamagedRecord as exc:
            raise DamagedRun(str(exc)) from None
    for i, row in enumerate(rows):
        if row.round != i or (i and row.start_step < rows[i - 1].start_step):
            raise DamagedRun(f"{where}: line {i + 1} is round {row.round} from step {row.start_step}")
    return rows


def append_round(run: Path, row: RoundRow) -> None:
    """rounds.jsonl with ``row`` after the rows before it (the file rewritten whole, atomically)."""
    rows = [*read_rounds(run), row]
    text = "".join(json.dumps(dump(r), sort_keys=True) + "\n" for r in rows)
    write_file_atomic(run / ROUNDS_FILE, text.encode("utf-8"))


def round_shards(run: Path, version: str) -> dict[str, Any]:
    """``rounds/<version>.shards.json`` of a followed run: the snapshot's shard ids (``shards``) and the keys of its
    training part's objects (``train_objects``); :class:`DamagedRun` when missing or not that."""
    path = run / ROUNDS / f"{version}.shards.json"
    try:
        listed = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DamagedRun(f"{path}: cannot read the snapshot's shard list ({exc})") from None
    if (
        not isinstance(listed, dict)
        or listed.get("version_id") != version
        or not isinstance(listed.get("shards"), list)
    ):
        raise DamagedRun(f"{path}: not the shard list of snapshot {version}")
    return listed


def shards_at(run: Path, step: int) -> tuple[RoundRow, list[str]]:
    """The round step ``step`` (1-based: the step that took the run there) trained in, and the ids of the shards
    of its snapshot."""
    rows = read_rounds(run)
    if not rows:
        raise RunError(f"{run}: no {ROUNDS_FILE}: not a --follow run, or it has not begun")
    row = [r for r in rows if r.start_step < step][-1] if step > 0 else rows[0]
    return row, list(round_shards(run, row.version_id)["shards"])
