"""PNG figures of a surrogate's test metrics (written next to the checkpoint)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from morphnet.viz.shapes import write_png

__all__ = ["plot_report"]

Report = Mapping[str, Any]


def _confusion(ax: Any, s: str, r: Report) -> None:
    cm = np.asarray(r["confusion"], dtype=float)
    norm = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
    ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    names = r["class_names"]
    ax.set_xticks(range(len(names)), names)
    ax.set_yticks(range(len(names)), names)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            colour = "white" if norm[i, j] > 0.5 else "black"
            ax.text(j, i, f"{int(cm[i, j])}", ha="center", va="center", fontsize=8, color=colour)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(f"{s}: accuracy {r['accuracy']:.4f}")


def _recall(ax: Any, s: str, r: Report) -> None:
    names = r["class_names"]
    values = [np.nan if r["recall"][c] is None else r["recall"][c] for c in names]
    ax.bar(range(len(names)), values, color="tab:blue")
    ax.set_xticks(range(len(names)), [f"{c}\n(n={r['support'][c]})" for c in names])
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("recall")
    ax.set_title(f"{s}: per-class recall")


def _calibration(ax: Any, s: str, r: Report) -> None:
    cal = r["calibration"]
    if cal:
        keep = np.asarray(cal["count"]) > 0
        ax.plot([0, 1], [0, 1], "k--", lw=0.8)
        ax.plot(np.asarray(cal["confidence"])[keep], np.asarray(cal["accuracy"])[keep], "o-")
    ax.set_xlabel("confidence")
    ax.set_ylabel("accuracy")
    ax.set_title(f"{s}: ECE {r['ece']:.4f}")


def _margin(ax: Any, s: str, r: Report) -> None:
    m = r.get("margin")
    if m:
        edges = np.asarray(m["edges"])
        acc = np.array([np.nan if a is None else a for a in m["accuracy"]])
        labels = [f"{edges[i]:.0e}–{edges[i + 1]:.0e}\n(n={m['count'][i]})" for i in range(len(acc))]
        ax.bar(range(len(acc)), acc, color="tab:green")
        ax.set_xticks(range(len(acc)), labels, fontsize=6, rotation=45)
        ax.set_ylim(0, 1.02)
    ax.set_xlabel("label margin (rad)")
    ax.set_ylabel("accuracy")
    ax.set_title(f"{s}: accuracy vs margin")


_FIGURES: dict[str, Callable[[Any, str, Report], None]] = {
    "confusion": _confusion,
    "recall": _recall,
    "calibration": _calibration,
    "margin": _margin,
}


def plot_report(reports: Mapping[str, Report], out_dir: str | Path, prefix: str = "test") -> list[Path]:
    """Writes ``<prefix>_confusion.png``, ``<prefix>_recall.png``, ``<prefix>_calibration.png`` and
    ``<prefix>_margin.png`` (one panel per strategy) from the outputs of
    :func:`~morphnet.learning.metrics.classification_report`; returns the paths."""

    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for kind, draw in _FIGURES.items():
        fig, axes = plt.subplots(1, len(reports), figsize=(4.2 * len(reports), 3.6), squeeze=False)
        for ax, (s, r) in zip(axes[0], reports.items(), strict=True):
            draw(ax, s, r)
        fig.tight_layout()
        paths.append(out / f"{prefix}_{kind}.png")
        write_png(fig, paths[-1], dpi=110)
        plt.close(fig)
    return paths
