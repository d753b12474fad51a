"""Classification metrics of a surrogate: accuracy, per-class recall, confusion matrix, expected calibration
error and accuracy as a function of the label margin, and the comparison with a baseline's labels (a step
dataset's quasi-static or static class); plain numpy in, plain JSON-able dicts out."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "DEFAULT_MARGIN_EDGES",
    "baseline_report",
    "classification_report",
    "confusion_matrix",
    "expected_calibration_error",
]

DEFAULT_MARGIN_EDGES = (0.0, 1e-3, 3e-3, 1e-2, 3e-2, 0.1, 0.3, np.pi / 2 + 1e-9)
"""Margin bins (radians) of :func:`classification_report`'s accuracy-versus-margin table."""


def confusion_matrix(labels: np.ndarray, predicted: np.ndarray, n_classes: int) -> np.ndarray:
    """``(C, C)`` int64 counts, row = true class, column = predicted class."""
    idx = labels.astype(np.int64) * n_classes + predicted.astype(np.int64)
    return np.bincount(idx, minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def expected_calibration_error(
    probabilities: np.ndarray, labels: np.ndarray, n_bins: int = 15
) -> tuple[float, dict[str, list[float]]]:
    """Expected calibration error of the top-class confidence (equal-width bins on [0, 1]).

    Returns:
        ``(ece, table)`` with per-bin ``confidence``, ``accuracy`` and ``count`` (empty bins: NaN → None
        is left to the caller; here they are reported with count 0 and value 0).
    """
    conf = probabilities.max(axis=1)
    correct = probabilities.argmax(axis=1) == labels
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    which = np.clip(np.digitize(conf, edges[1:-1], right=True), 0, n_bins - 1)
    count = np.bincount(which, minlength=n_bins).astype(float)
    conf_sum = np.bincount(which, weights=conf, minlength=n_bins)
    acc_sum = np.bincount(which, weights=correct.astype(float), minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_conf = np.where(count > 0, conf_sum / count, 0.0)
        mean_acc = np.where(count > 0, acc_sum / count, 0.0)
    n = max(len(labels), 1)
    ece = float(np.sum(count / n * np.abs(mean_acc - mean_conf)))
    table = {
        "edges": edges.tolist(),
        "confidence": mean_conf.tolist(),
        "accuracy": mean_acc.tolist(),
        "count": count.astype(int).tolist(),
    }
    return ece, table


def classification_report(
    probabilities: np.ndarray,
    labels: np.ndarray,
    *,
    class_names: Sequence[str] | Mapping[int, str] | None = None,
    margins: np.ndarray | None = None,
    margin_edges: Sequence[float] = DEFAULT_MARGIN_EDGES,
    n_bins: int = 15,
) -> dict[str, Any]:
    """All metrics of one strategy's head.

    Args:
        probabilities: ``(n, C)`` predicted class probabilities.
        labels: ``(n,)`` true classes in ``[0, C)``.
        class_names: names of the classes (index → name).
        margins: ``(n,)`` label margins (radians) for the accuracy-versus-margin table.
        margin_edges: increasing bin edges of that table.
        n_bins: bins of the calibration error.

    Returns:
        JSON-able dict: ``n``, ``accuracy``, ``majority_accuracy`` (the constant-guess baseline),
        ``recall``/``support`` per class name, ``confusion`` (rows true), ``ece``, ``calibration``,
        ``margin`` (edges, accuracy, count per bin).
    """
    probabilities = np.asarray(probabilities, dtype=np.float64)
    labels = np.asarray(labels).astype(np.int64)
    n, n_classes = probabilities.shape
    if labels.shape != (n,):
        raise ValueError(f"labels must have shape ({n},), got {labels.shape}")
    if n and (labels.min() < 0 or labels.max() >= n_classes):
        raise ValueError(f"labels must lie in [0, {n_classes}), got [{labels.min()}, {labels.max()}]")
    if class_names is None:
        names = [str(c) for c in range(n_classes)]
    elif isinstance(class_names, Mapping):
        names = [str(class_names.get(c, c)) for c in range(n_classes)]
    else:
        names = [str(x) for x in class_names][:n_classes] + [
            str(c) for c in range(len(class_names), n_classes)
        ]
    predicted = probabilities.argmax(axis=1) if n else np.zeros(0, dtype=np.int64)
    cm = confusion_matrix(labels, predicted, n_classes)
    support = cm.sum(axis=1)
    recall = {names[c]: (float(cm[c, c] / support[c]) if support[c] else None) for c in range(n_classes)}
    ece, calib = expected_calibration_error(probabilities, labels, n_bins) if n else (0.0, {})
    report: dict[str, Any] = {
        "n": int(n),
        "accuracy": float(np.trace(cm) / n) if n else float("nan"),
        "majority_accuracy": float(support.max() / n) if n else float("nan"),
        "class_names": names,
        "recall": recall,
        "support": {names[c]: int(support[c]) for c in range(n_classes)},
        "confusion": cm.tolist(),
        "ece": ece,
        "calibration": calib,
    }
    if margins is not None:
        margins = np.asarray(margins, dtype=np.float64)
        edges = np.asarray(margin_edges, dtype=np.float64)
        which = np.clip(np.digitize(margins, edges[1:-1], right=False), 0, len(edges) - 2)
        count = np.bincount(which, minlength=len(edges) - 1)
        hits = np.bincount(which, weights=(predicted == labels).astype(float), minlength=len(edges) - 1)
        report["margin"] = {
            "edges": edges.tolist(),
            "count": count.tolist(),
            "accuracy": [float(h / c) if c else None for h, c in zip(hits, count, strict=True)],
        }
    return report


def baseline_report(predicted: np.ndarray, labels: np.ndarray, baseline: np.ndarray) -> dict[str, Any]:
    """A baseline predictor's labels against the true ones, and the surrogate where they differ.

    Args:
        predicted: ``(n,)`` the surrogate's classes.
        labels: ``(n,)`` true classes.
        baseline: ``(n,)`` the baseline's classes (negative: none, counted as wrong).

    Returns:
        ``n``, ``accuracy`` (of the baseline), ``differs`` (fraction of samples whose true class is not the
        baseline's), ``n_differs`` and ``accuracy_where_differs`` (the surrogate's accuracy on those; None
        when there are none).
    """
    predicted, labels, baseline = (np.asarray(x).astype(np.int64) for x in (predicted, labels, baseline))
    n = labels.size
    differs = baseline != labels
    k = int(differs.sum())
    return {
        "n": int(n),
        "accuracy": float(np.mean(~differs)) if n else float("nan"),
        "differs": k / n if n else float("nan"),
        "n_differs": k,
        "accuracy_where_differs": float(np.mean(predicted[differs] == labels[differs])) if k else None,
    }
