"""Binary classification metrics of a grasp-quality model: what ``metrics.jsonl`` and ``factory evaluate`` report."""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.metrics import average_precision_score, precision_recall_curve, roc_auc_score, roc_curve


def classification_metrics(labels: np.ndarray, probs: np.ndarray, threshold: float = 0.5) -> dict[str, Any]:
    """Accuracy, ROC AUC, precision, recall, the majority baseline and the confusion matrix.

    Parameters
    ----------
    labels : (N,) int
        True labels, 0 or 1.
    probs : (N,) float
        Predicted p(label = 1).
    threshold : float
        Predict 1 when p >= threshold (0.5: the larger softmax output).

    Returns
    -------
    dict with ``count``, ``positives``, ``accuracy``, ``baseline_accuracy`` (always predicting the majority class),
    ``precision`` (None without predicted positives), ``recall`` (None without true positives), ``auc`` and
    ``average_precision`` (None unless both classes occur), ``confusion`` {tn, fp, fn, tp}.
    """
    labels = np.asarray(labels).astype(np.int64).reshape(-1)
    probs = np.asarray(probs, dtype=np.float64).reshape(-1)
    if labels.shape != probs.shape or not len(labels):
        raise ValueError(f"need equal, non-empty label and probability arrays, got {labels.shape}, {probs.shape}")
    if not np.isin(labels, (0, 1)).all():
        raise ValueError("labels must be 0 or 1")
    predicted = probs >= threshold
    truth = labels == 1
    tp = int(np.sum(predicted & truth))
    fp = int(np.sum(predicted & ~truth))
    fn = int(np.sum(~predicted & truth))
    tn = int(np.sum(~predicted & ~truth))
    n, pos = len(labels), int(truth.sum())
    both = 0 < pos < n
    return {
        "count": n,
        "positives": pos,
        "accuracy": (tp + tn) / n,
        "baseline_accuracy": max(pos, n - pos) / n,
        "precision": tp / (tp + fp) if tp + fp else None,
        "recall": tp / (tp + fn) if tp + fn else None,
        "auc": float(roc_auc_score(labels, probs)) if both else None,
        "average_precision": float(average_precision_score(labels, probs)) if both else None,
        "confusion": {"tn": tn, "fp": fp, "fn": fn, "tp": tp},
    }


def curves(labels: np.ndarray, probs: np.ndarray) -> dict[str, np.ndarray] | None:
    """ROC (fpr, tpr) and precision-recall (precision, recall) curves; None unless both classes occur."""
    labels = np.asarray(labels).astype(np.int64).reshape(-1)
    if not 0 < labels.sum() < len(labels):
        return None
    fpr, tpr, _ = roc_curve(labels, probs)
    precision, recall, _ = precision_recall_curve(labels, probs)
    return {"fpr": fpr, "tpr": tpr, "precision": precision, "recall": recall}
