"""What a person looks at after training: curves and the model card."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from factory.core.formats import DamagedRecord, R, read_file
from factory.core.plotting import pyplot, save_figure
from factory.core.run_records import BenchmarkRecord, EvaluationRecord
from factory.core.storage import write_file_atomic
from factory.training import run_files as rf
from workers.learning.metrics import curves

PLOT_FILES = {
    "loss": "loss.png",
    "accuracy": "accuracy.png",
    "roc": "roc.png",
    "precision_recall": "precision_recall.png",
}


def write_plots(run: Path, rows: list[dict[str, Any]], labels: np.ndarray, probs: np.ndarray) -> None:
    """Loss and accuracy against epoch (every evaluation so far), and the ROC and precision-recall curves of the
    latest evaluation (labels (n,) 0/1, probs (n,) p(robust))."""
    plt = pyplot()
    folder = run / rf.PLOTS
    epochs = [r["epoch"] for r in rows]

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(epochs, [r["train_loss"] for r in rows], "o-", label="train (mean since last evaluation)")
    ax.plot(epochs, [r["val_loss"] for r in rows], "s-", label="validation")
    ax.set(xlabel="epoch", ylabel="cross-entropy (nats)", title="GQ-CNN loss")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, folder / PLOT_FILES["loss"])

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(epochs, [r["val_accuracy"] for r in rows], "o-", label="validation accuracy")
    ax.plot(epochs, [r["val_baseline_accuracy"] for r in rows], "--", label="majority baseline")
    ax.set(xlabel="epoch", ylabel="accuracy", title="GQ-CNN validation accuracy", ylim=(0, 1))
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, folder / PLOT_FILES["accuracy"])

    c = curves(labels, probs)
    if c is None:
        return
    step = rows[-1]["step"] if rows else 0
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(c["fpr"], c["tpr"], label=f"AUC {rows[-1]['val_auc']:.3f}" if rows and rows[-1]["val_auc"] else None)
    ax.plot([0, 1], [0, 1], "k:", lw=1)
    ax.set(xlabel="false positive rate", ylabel="true positive rate", title=f"ROC, validation (step {step})")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    save_figure(fig, folder / PLOT_FILES["roc"])

    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(c["recall"], c["precision"])
    ax.axhline(float(np.mean(labels)), color="k", ls=":", lw=1, label="positive fraction")
    ax.set(xlabel="recall", ylabel="precision", title=f"Precision-recall, validation (step {step})", ylim=(0, 1.02))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    save_figure(fig, folder / PLOT_FILES["precision_recall"])


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _num(x: float | None, fmt: str = ".3f") -> str:
    return "–" if x is None else format(x, fmt)


def _count(n: int | None) -> str:
    return "–" if n is None else f"{n:,}"  # a count older records lack


def _readable(model: type[R], paths: Iterable[Path]) -> list[R]:
    """The files of ``paths`` that read as ``model``, in order; any other is skipped (the card is a view of them,
    never their only copy)."""
    found = []
    for path in paths:
        try:
            found.append(read_file(model, path))
        except (OSError, DamagedRecord):
            continue
    return found


def read_evaluations(run: Path) -> list[EvaluationRecord]:
    """The results ``factory evaluate`` recorded in RUN/evaluations/, by file name."""
    return _readable(EvaluationRecord, sorted((run / rf.EVALUATIONS).glob("*.json")))


def read_benchmarks(run: Path) -> list[BenchmarkRecord]:
    """The benchmarks ``factory benchmark`` wrote in their default folders, RUN/benchmarks/<job>/benchmark.json, by
    folder name."""
    return _readable(BenchmarkRecord, sorted((run / rf.BENCHMARKS).glob("*/benchmark.json")))


def _benchmark_lines(run: Path) -> list[str]:
    """The card's benchmark table: each policy's success rate on rendered scenes of a job, and greedy and CEM as
    fractions of the oracle (the best candidate of the same pool by its label): what the network makes of the
    grasps it is offered."""
    table = [
        "| job | checkpoint | trials | greedy | CEM | random | oracle | greedy / oracle | CEM / oracle | scenes |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for b in read_benchmarks(run):
        p = {name: f.success_rate for name, f in b.policies.items()}
        ratio = {name: _num(r, ".2f") for name, r in b.of_oracle.items()}
        scenes = (
            "–"
            if b.noise is None or b.noise.as_trained is None
            else ("as trained" if b.noise.as_trained else "NOT as trained")
        )
        table.append(
            f"| {b.job.name} | {b.model.get('checkpoint', '–')} (step {b.model.get('checkpoint_step')}) | "
            f"{b.trials:,} | {_pct(p['gqcnn_greedy'])} | {_pct(p['gqcnn_cem'])} | {_pct(p['random'])} | "
            f"{_pct(p['oracle'])} | {ratio['gqcnn_greedy']} | {ratio['gqcnn_cem']} | {scenes} |"
        )
    if len(table) == 2:
        return []
    return ["## Planning benchmarks (`factory benchmark`)", "", *table, ""]


def _unseen_lines(
    run: Path, record: dict[str, Any], rows: list[dict[str, Any]], best: dict[str, Any] | None
) -> list[str]:
    """The card's headline: accuracy on objects the run never trained on, from its own validation part (an
    object-wise split) and from what ``factory evaluate`` recorded, or why there is none yet."""
    spec, objects = record["spec"], record["dataset"].get("objects") or {}
    lines = ["## On objects never seen in training", ""]
    own = [(label, r) for label, r in (("final", rows[-1] if rows else None), ("best", best)) if r is not None]
    own = [(label, r) for label, r in own if r.get("val_unseen_count")]
    table = [
        "| measured on | checkpoint | accuracy | majority baseline | ROC AUC | datapoints | objects |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, r in own:
        table.append(
            f"| validation part, split `{spec['split']}` | {label} (step {r['step']:,}) | "
            f"{_pct(r['val_unseen_accuracy'])} | {_pct(r['val_unseen_baseline_accuracy'])} | "
            f"{_num(r['val_unseen_auc'])} | {r['val_unseen_count']:,} | {objects.get('val_unseen', '–')} |"
        )
    for e in read_evaluations(run):
        u = e.unseen
        if u is not None and u.metrics is not None:
            m = u.metrics
            table.append(
                f"| `factory evaluate`: {e.dataset} version `{e.dataset_version}`, split `{e.split}`, part "
                f"{e.part} | {e.checkpoint.split('.')[0]} (step {_count(e.checkpoint_step)}) | "
                f"{_pct(m.accuracy)} | {_pct(m.baseline_accuracy)} | {_num(m.auc)} | {m.count:,} | "
                f"{_count(u.objects)} |"
            )
    if len(table) > 2:
        return lines + table + [""]
    trained = objects.get("train")
    of = f"the {trained:,} objects" if trained else "the objects"
    return lines + [
        f"None measured yet. Split `{spec['split']}` validates on images of {of} the run trains on, so the "
        "figures below are on objects it has seen. To measure unseen objects: `factory evaluate RUN DATASET --part "
        "all` on a dataset made with another seed (recorded here), or train on split `object_wise`.",
        "",
    ]


def write_card(run: Path, record: dict[str, Any], rows: list[dict[str, Any]], best: dict[str, Any] | None) -> None:
    """RUN/README.md: what was trained on what, how well (first on objects it never saw), how to reproduce it."""
    spec, data, norm = record["spec"], record["dataset"], record["normalization"]
    final = rows[-1] if rows else None
    lines = [
        f"# GQ-CNN `{spec['name']}`",
        "",
        f"A Dex-Net 2.0 GQ-CNN (variant {spec['model']['variant']}) trained on dataset version "
        f"`{data['version_id']}` ({data['path']}), split `{data['split']}`: {data['train']:,} training and "
        f"{data['val']:,} validation datapoints, {_pct(data.get('train_positive_fraction'))} / "
        f"{_pct(data.get('val_positive_fraction'))} positive (robust ε > δ = {data['threshold']}).",
        "",
        *_unseen_lines(run, record, rows, best),
        *_benchmark_lines(run),
        f"## On the validation part of split `{spec['split']}`"
        + (" (images of the objects training saw)" if spec["split"] == "image_wise" else ""),
        "",
        "| | step | epoch | accuracy | majority baseline | ROC AUC | precision | recall | loss |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, r in (("final", final), ("best", best)):
        if r is not None:
            lines.append(
                f"| {label} | {r['step']:,} | {r['epoch']:g} | {_pct(r['val_accuracy'])} | "
                f"{_pct(r['val_baseline_accuracy'])} | {_num(r['val_auc'])} | {_pct(r['val_precision'])} | "
                f"{_pct(r['val_recall'])} | {_num(r['val_loss'], '.4f')} |"
            )
    o, a = spec["optimizer"], spec["augment"]
    noise = record.get("noise")
    lines += [
        "",
        "For scale: gqcnn reports 85.7 % (RSS) and about 92 % image-wise validation accuracy on Dex-Net 2.0.",
        "",
        "## Training",
        "",
        f"- SGD, momentum {o['momentum']}, base learning rate {o['base_lr']}, ×{o['decay_rate']} every "
        f"{o['decay_epochs']} epochs (staircase), L2 {o['l2_regularizer']}; batch {spec['batch_size']}, "
        f"{spec['epochs']} epoch(s)"
        + (f", at most {spec['max_steps']:,} steps" if spec.get("max_steps") else "")
        + ".",
        "- Noise: "
        + (
            "none"
            if noise is None
            else f"Gamma({noise['gamma_shape']:g}, {noise['gamma_scale']:g}) multiplicative, then correlated "
            f"{noise['gp_kind']} noise σ {noise['gp_sigma_m']} m with p {noise['gp_rate']}"
        )
        + f"; symmetries: {a['symmetry']}.",
        f"- Normalisation (training split, {_count(norm.get('count'))} datapoints): image mean "
        f"{norm['im_mean']:.5f} m, std {norm['im_std']:.5f} m; gripper depth mean {norm['pose_mean'][0]:.5f} m, "
        f"std {norm['pose_std'][0]:.5f} m.",
        f"- Device {record.get('device')}, {record.get('world_size', 1)} worker(s); code "
        f"{(record.get('code') or {}).get('git_commit') or 'not a git checkout'}; torch "
        f"{(record.get('packages') or {}).get('torch')}.",
        "",
        "## Files",
        "",
        "`checkpoints/best.safetensors` (highest validation accuracy) and `last.safetensors` (weights, normalisation, "
        "optimiser state); `metrics.jsonl`, one line per evaluation; `plots/` (loss, accuracy, ROC, "
        "precision-recall); `tensorboard/` (`tensorboard --logdir tensorboard`); `train.json` and `train.yaml`.",
        "",
        "## Reproduce",
        "",
        "```bash",
        f"factory train {data['path']} --out NEW_RUN --config {run.resolve() / rf.SPEC_FILE}",
        f"factory evaluate {run.resolve()} {data['path']} --split {data['split']}",
        "```",
        "",
        "On a CPU the same spec and dataset give the same weights (seeded initialisation, order and noise).",
        "",
    ]
    write_file_atomic(run / rf.CARD, "\n".join(lines).encode("utf-8"))


def rewrite_card(run: Path) -> None:
    """Write RUN's card again from its records (after an evaluation or a benchmark was kept); the caller holds the
    run's lock."""
    rows = rf.read_metrics(run)
    best = max(rows, key=lambda r: r["val_accuracy"]) if rows else None  # the first best, as training keeps it
    write_card(run, rf.read_record(run), rows, best)
