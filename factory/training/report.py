"""What a person looks at after training: curves and the model card."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from factory.plotting import pyplot, save_figure
from factory.storage import write_file_atomic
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


def write_card(run: Path, record: dict[str, Any], rows: list[dict[str, Any]], best: dict[str, Any] | None) -> None:
    """RUN/README.md: what was trained on what, how well, and how to reproduce it."""
    spec, data, norm = record["spec"], record["dataset"], record["normalization"]
    final = rows[-1] if rows else None
    lines = [
        f"# GQ-CNN `{spec['name']}`",
        "",
        f"A Dex-Net 2.0 GQ-CNN (variant {spec['model']['variant']}) trained on dataset version "
        f"`{data['version_id']}` ({data['path']}), split `{data['split']}`: {data['train']:,} training and "
        f"{data['val']:,} validation datapoints, {_pct(data['train_positive_fraction'])} / "
        f"{_pct(data['val_positive_fraction'])} positive (robust ε > δ = {data['threshold']}).",
        "",
        "## Results on the validation part",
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
        f"- Normalisation (training split, {norm['count']:,} datapoints): image mean {norm['im_mean']:.5f} m, std "
        f"{norm['im_std']:.5f} m; gripper depth mean {norm['pose_mean'][0]:.5f} m, std {norm['pose_std'][0]:.5f} m.",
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
