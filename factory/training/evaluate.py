"""`factory evaluate`: a trained run's checkpoint on any dataset's split, overall and per object family."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from factory.core.formats import write_file
from factory.core.locking import folder_lock
from factory.core.run_records import EvaluationRecord
from factory.datasets.dataset import Dataset, default_cache_dir
from factory.datasets.reader import GraspDataset
from factory.generation.job_output import absolute_uri
from factory.training import run_files as rf
from factory.training.checkpoint import load_model
from factory.training.data import load_split, row_families, row_object_keys
from factory.training.inference import predict, progress_bar, resolve_device
from factory.training.report import rewrite_card
from workers.learning.gqcnn import GQCNN
from workers.learning.metrics import classification_metrics
from workers.learning.precision import resolve_precision

PARTS = ("val", "train", "all")


def load_run_checkpoint(
    run: Path, checkpoint: str, device: str
) -> tuple[dict[str, Any], Path, GQCNN, dict[str, Any], torch.device]:
    """(train.json's record, the checkpoint file, the model on the device, its training state, the device) of the
    run folder ``run``: ``checkpoint`` best, last or step-N (:func:`run_files.checkpoint_file`), ``device`` cpu,
    cuda or auto. RunError naming what is missing."""
    record = rf.read_record(run)
    path = rf.checkpoint_file(run, checkpoint)
    dev = resolve_device(device)
    model, state = load_model(path, dev)
    # The checkpoint says what it was trained on: an edited train.json would score it on its own training rows.
    # A followed run's checkpoints name the snapshot of their round (rounds.jsonl), train.json the last one.
    versions = [(record.get("dataset") or {}).get("version_id")]
    if record.get("follow"):
        versions += [r.version_id for r in rf.read_rounds(run)]
    claimed = {
        "dataset_version": versions,
        "split": [(record.get("spec") or {}).get("split")],
        "variant": [((record.get("spec") or {}).get("model") or {}).get("variant", "2017")],
    }
    wrong = [
        f"{k} {state[k]!r} ({rf.TRAIN_FILE}: {' or '.join(map(repr, v))})"
        for k, v in claimed.items()
        if k in state and state[k] not in v
    ]
    if wrong:
        raise rf.RunError(f"{path}: trained on other data than {run / rf.TRAIN_FILE} records: " + "; ".join(wrong))
    return record, path, model, state, dev


def training_objects(record: dict[str, Any], run: Path, ds: Dataset, keys: np.ndarray) -> tuple[set[str] | None, str]:
    """The keys of the objects the run trained on (None where they cannot be known) and where they came from: on
    the dataset it trained on, its own split's training rows (checked against the digest its record keeps); on
    another, its objects file. ``keys`` (N,) are ``ds``'s (:func:`row_object_keys`)."""
    spec = record["spec"]
    recorded = (record["dataset"].get("objects") or {}).get("train_sha256")
    if ds.version == record["dataset"]["version_id"]:
        trained = load_split(ds, spec["split"], exclude_families=spec.get("exclude_families") or ())
        seen = sorted(set(keys[trained.train]))
        if recorded is not None and rf.objects_digest(seen) != recorded:
            raise rf.RunError(
                f"{run}: the training rows of split {spec['split']!r} of {ds.uri} hold objects of digest "
                f"{rf.objects_digest(seen)}, but {rf.TRAIN_FILE} records {recorded}"
            )
        return set(seen), "the run's training rows of this dataset"
    stored = rf.read_objects(run, record)
    if stored is None:
        return None, f"the run predates {rf.OBJECTS_FILE}, and this is not the dataset it trained on"
    return set(stored), f"{rf.OBJECTS_FILE} (objects matched by their meshes' content hash)"


def evaluate_run(
    run_dir: str | Path,
    dataset_dir: str | Path,
    split: str | None = None,
    part: str = "val",
    checkpoint: str = "best",
    device: str = "cpu",
    batch_size: int = 256,
    precision: str | None = None,
    progress: bool = False,
    exclude_families: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Metrics of RUN's ``checkpoint`` (best, last or step-N) on ``part`` of ``split`` of a dataset.

    ``split`` defaults to the run's own; ``part`` 'all' takes both parts (a dataset of objects never seen in
    training, e.g. other families). ``precision`` 'auto', 'fp32' or 'bf16'
    (:func:`workers.learning.precision.resolve_precision`), None: the run's own where it trained on this kind of
    device, else auto. ``exclude_families`` None: on the dataset the run trained on, the families it was trained
    without (``exclude_families`` of its spec), as its own evaluations; on any other dataset none; ``()`` every
    family. ``progress`` shows a bar on stderr (on a CPU a dataset of millions takes many minutes). Returns the
    overall metrics (accuracy, ROC AUC, precision, recall, majority baseline, confusion matrix), ``unseen``: those
    of the datapoints of objects the run never trained on (:func:`training_objects`), per family where the dataset
    records families, and what was evaluated.
    """
    if part not in PARTS:
        raise rf.RunError(f"part must be one of {PARTS}, not {part!r}")
    run = Path(run_dir)
    record, path, model, state, dev = load_run_checkpoint(run, checkpoint, device)
    ds = Dataset(dataset_dir, cache_dir=default_cache_dir())
    split = split or record["spec"]["split"]
    families = row_families(ds)
    if exclude_families is None:  # as the run's own evaluations: only on the dataset it trained on
        own_dataset = ds.version == record["dataset"]["version_id"]
        held_out = (record["spec"].get("exclude_families") or ()) if own_dataset else ()
        exclude_families = sorted(set(held_out) & set(families if families is not None else ()))
    keys = row_object_keys(ds)
    seen, basis = training_objects(record, run, ds, keys)  # before the network runs: a damaged record stops it
    data_split = load_split(ds, split, require_train=part == "train", exclude_families=exclude_families)
    # The run's own arithmetic where it trained on this kind of device (runs before the record hold only the spec's
    # choice); a GPU run evaluated on a CPU, or the reverse, in what suits this device.
    if precision is None:
        same_device = record.get("device", "cpu") == dev.type
        recorded = record.get("precision") or record["spec"].get("precision", "fp32")
        precision = recorded if same_device else "auto"
    precision = resolve_precision(precision, dev)
    labels, probs, indices = [], [], []
    rows_of = {"train": data_split.train, "val": data_split.val}
    names = ("train", "val") if part == "all" else (part,)
    parts = [GraspDataset(ds.uri, split, name, rows=rows_of[name]) for name in names]
    with progress_bar(progress) as bar:
        task = bar.add_task("[bold]evaluate[/bold]", total=sum(len(d) for d in parts), info="")
        for data in parts:
            if not len(data):
                continue
            first = bar.tasks[0].completed

            def on_batch(done: int, first: float = first) -> None:
                bar.update(task, completed=first + done)

            lab, prob, _ = predict(model, data, np.arange(len(data)), batch_size, dev, precision, on_batch)
            labels.append(lab)
            probs.append(prob)
            indices.append(data.indices)
    labels_all, probs_all, rows = np.concatenate(labels), np.concatenate(probs), np.concatenate(indices)
    unseen: dict[str, Any] = {"basis": basis, "objects": None, "of_objects": len(set(keys[rows])), "metrics": None}
    if seen is not None:
        mask = ~np.isin(keys[rows], list(seen))
        unseen["objects"] = len(set(keys[rows[mask]]))
        if mask.any():
            unseen["metrics"] = classification_metrics(labels_all[mask], probs_all[mask])
    result: dict[str, Any] = {
        "run": str(run.resolve()),
        "checkpoint": path.name,
        "checkpoint_step": state.get("step"),
        "trained_on": record["dataset"]["version_id"],
        "dataset": absolute_uri(ds.uri),
        "dataset_version": ds.version,
        "same_dataset": ds.version == record["dataset"]["version_id"],
        "split": split,
        "part": part,
        "excluded_families": list(exclude_families),
        "precision": precision,
        "metrics": classification_metrics(labels_all, probs_all),
        "unseen": unseen,
        "per_family": None,
    }
    if families is not None:
        fam = families[rows]
        result["per_family"] = {
            str(f): classification_metrics(labels_all[fam == f], probs_all[fam == f]) for f in sorted(set(fam))
        }
    return result


def record_evaluation(result: dict[str, Any]) -> Path:
    """Keep :func:`evaluate_run`'s ``result`` in its run folder (``evaluations/<dataset version>-<split>-<part>-
    <checkpoint>[-without-<families>].json``, replacing an earlier one of the same) and write the card again, so
    that it shows the figure. Under the run's lock: refused (:class:`OutputLocked`, naming the owner) while a
    ``factory train`` holds it. Returns the file."""
    run = Path(result["run"])
    name = "-".join(
        [result["dataset_version"], result["split"], result["part"], Path(result["checkpoint"]).stem]
        + (["without", *result["excluded_families"]] if result["excluded_families"] else [])
    )
    with folder_lock(run, "factory evaluate"):
        path = run / rf.EVALUATIONS / f"{name}.json"
        path.parent.mkdir(exist_ok=True)
        write_file(path, EvaluationRecord.model_validate(result))
        rewrite_card(run)
    return path


def _pct(x: float | None) -> str:
    return "     –" if x is None else f"{100 * x:5.1f}%"


def format_evaluation(result: dict[str, Any]) -> str:
    """A plain-text table of :func:`evaluate_run`'s result."""
    m = result["metrics"]
    c = m["confusion"]
    auc = "–" if m["auc"] is None else f"{m['auc']:.3f}"
    u = result.get("unseen") or {}
    um = u.get("metrics")
    if um:
        headline = (
            f"unseen     {um['accuracy']:.2%} accuracy on the {um['count']:,} datapoints of {u['objects']:,} of the "
            f"{u['of_objects']:,} objects that training never saw (majority baseline {um['baseline_accuracy']:.2%}, "
            f"ROC AUC {'–' if um['auc'] is None else format(um['auc'], '.3f')})"
        )
    elif u.get("objects") == 0:
        headline = (
            f"unseen     none: the run trained on every one of the {u['of_objects']:,} objects evaluated, so the "
            "figures below are on objects it has seen (for unseen ones: split object_wise, or a dataset of "
            "another seed with --part all)"
        )
    else:
        headline = f"unseen     not known: {u.get('basis', 'the run records no training objects')}"
    lines = [
        f"run        {result['run']} ({result['checkpoint']}, step {result['checkpoint_step']}, "
        f"{result.get('precision', 'fp32')})",
        f"dataset    {result['dataset']} version {result['dataset_version']}"
        + ("" if result["same_dataset"] else f" (trained on {result['trained_on']})"),
        f"split      {result['split']}, part {result['part']}: {m['count']:,} datapoints, "
        f"{m['positives'] / m['count']:.1%} positive"
        + (f", without {', '.join(result['excluded_families'])}" if result.get("excluded_families") else ""),
        headline,
        f"accuracy   {m['accuracy']:.2%} on all of it (majority baseline {m['baseline_accuracy']:.2%})",
        f"ROC AUC    {auc}   precision {_pct(m['precision']).strip()}   recall {_pct(m['recall']).strip()}",
        f"confusion  tn {c['tn']:,}  fp {c['fp']:,}  fn {c['fn']:,}  tp {c['tp']:,}",
    ]
    if result["per_family"]:
        lines += ["", f"{'family':<14}{'count':>9}{'pos':>8}{'acc':>8}{'base':>8}{'prec':>8}{'recall':>8}{'auc':>7}"]
        for fam, f in result["per_family"].items():
            fauc = "    –" if f["auc"] is None else f"{f['auc']:7.3f}"
            lines.append(
                f"{fam:<14}{f['count']:>9,}{_pct(f['positives'] / f['count']):>8}{_pct(f['accuracy']):>8}"
                f"{_pct(f['baseline_accuracy']):>8}{_pct(f['precision']):>8}{_pct(f['recall']):>8}{fauc:>7}"
            )
    return "\n".join(lines)
