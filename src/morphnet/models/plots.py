"""PNG figures of a surrogate's test metrics (written next to the checkpoint)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_report"]


def plot_report(
    reports: Mapping[str, Mapping[str, Any]], out_dir: str | Path, prefix: str = "test"
) -> list[Path]:
    """Writes ``<prefix>_confusion.png``, ``<prefix>_recall.png``, ``<prefix>_calibration.png`` and
    ``<prefix>_margin.png`` (one panel per strategy) from the outputs of
    :func:`~morphnet.models.metrics.classification_report`; returns the paths."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    strategies = list(reports)
    n = len(strategies)
    paths: list[Path] = []

    def panels(width: float = 4.2, height: float = 3.6) -> tuple[Any, Any]:
        fig, axes = plt.subplots(1, n, figsize=(width * n, height), squeeze=False)
        return fig, axes[0]

    fig, axes = panels()
    for ax, s in zip(axes, strategies, strict=True):
        r = reports[s]
        cm = np.asarray(r["confusion"], dtype=float)
        norm = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
        ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
        names = r["class_names"]
        ax.set_xticks(range(len(names)), names)
        ax.set_yticks(range(len(names)), names)
        for i in range(cm.shape[0]):
            for j in range(cm.shape[1]):
                ax.text(
                    j,
                    i,
                    f"{int(cm[i, j])}",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="white" if norm[i, j] > 0.5 else "black",
                )
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(f"{s}: accuracy {r['accuracy']:.4f}")
    fig.tight_layout()
    paths.append(out / f"{prefix}_confusion.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = panels()
    for ax, s in zip(axes, strategies, strict=True):
        r = reports[s]
        names = r["class_names"]
        values = [np.nan if r["recall"][c] is None else r["recall"][c] for c in names]
        ax.bar(range(len(names)), values, color="tab:blue")
        ax.set_xticks(range(len(names)), [f"{c}\n(n={r['support'][c]})" for c in names])
        ax.set_ylim(0, 1.02)
        ax.set_ylabel("recall")
        ax.set_title(f"{s}: per-class recall")
    fig.tight_layout()
    paths.append(out / f"{prefix}_recall.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = panels()
    for ax, s in zip(axes, strategies, strict=True):
        cal = reports[s]["calibration"]
        if cal:
            count = np.asarray(cal["count"])
            keep = count > 0
            ax.plot([0, 1], [0, 1], "k--", lw=0.8)
            ax.plot(np.asarray(cal["confidence"])[keep], np.asarray(cal["accuracy"])[keep], "o-")
        ax.set_xlabel("confidence")
        ax.set_ylabel("accuracy")
        ax.set_title(f"{s}: ECE {reports[s]['ece']:.4f}")
    fig.tight_layout()
    paths.append(out / f"{prefix}_calibration.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = panels()
    for ax, s in zip(axes, strategies, strict=True):
        m = reports[s].get("margin")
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
    fig.tight_layout()
    paths.append(out / f"{prefix}_margin.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
