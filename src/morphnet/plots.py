"""Matplotlib figures: equilibrium shapes coloured by Morse class, with critical joints marked."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from torch import Tensor  # noqa: E402

__all__ = ["plot_shapes"]


def plot_shapes(
    positions: Tensor | np.ndarray,
    counts: Tensor | np.ndarray,
    path: str | Path,
    *,
    critical: Tensor | np.ndarray | None = None,
    names: Mapping[int, str] | None = None,
    title: str = "",
    plane: tuple[int, int] = (0, 2),
) -> Path:
    """Draw centrelines ``positions (B, P, 3)`` (m) coloured by class ``counts (B,)``.

    Args:
        positions: link end points base to tip.
        counts: Morse counts used for the colour and legend.
        path: PNG file to write.
        critical: ``(B, N)`` mask of critical joints (joint ``i`` sits at ``positions[:, i]``), marked.
        names: count → class name for the legend.
        title: figure title.
        plane: the two world axes drawn (default x–z).
    """
    pos = np.asarray(positions, dtype=float) * 1e3
    cnt = np.asarray(counts).astype(int)
    fig, ax = plt.subplots(figsize=(6, 6))
    cmap = plt.get_cmap("tab10")
    a, b = plane
    seen: set[int] = set()
    for k in range(pos.shape[0]):
        c = int(cnt[k])
        label = None
        if c not in seen:
            seen.add(c)
            label = f"{names.get(c, c) if names else c} (count {c})"
        ax.plot(pos[k, :, a], pos[k, :, b], color=cmap(c % 10), lw=1.0, alpha=0.8, label=label)
        if critical is not None:
            joints = np.nonzero(np.asarray(critical[k]))[0] + 1
            ax.plot(pos[k, joints, a], pos[k, joints, b], "o", ms=3, color=cmap(c % 10), mec="k", mew=0.4)
    axes = "xyz"
    ax.set_xlabel(f"{axes[a]} (mm)")
    ax.set_ylabel(f"{axes[b]} (mm)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    out = Path(path)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out
