"""Figure of an inverse result: the verified shape with its critical joints and the target joint(s)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np

from morphnet.viz.shapes import write_png

__all__ = ["plot_result"]

if TYPE_CHECKING:
    from morphnet.inverse.result import InverseResult


def plot_result(result: InverseResult, index: int, path: str | Path, scene_name: str = "") -> Path:
    """Draw target ``index`` of ``result``: centreline (x–z, and y–z for spatial shapes), critical joints
    (dots), the target joint(s) (stars), the direction ``v`` at the base and the status in the title."""
    pos = result.equilibrium.positions[index].numpy() * 1e3  # (N + 2, 3) mm
    crit = result.morse.critical[index].numpy()
    v = result.morse.direction[index].numpy()
    target = result.targets[index]
    spatial = bool(np.abs(pos[:, 1]).max() > 1e-9)
    planes = [(0, 2), (1, 2)] if spatial else [(0, 2)]
    fig, axes = plt.subplots(1, len(planes), figsize=(5.5 * len(planes), 5.5), squeeze=False)
    length = float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum())
    names = "xyz"
    for ax, (a, b) in zip(axes[0], planes, strict=True):
        ax.plot(pos[:, a], pos[:, b], "-", color="0.2", lw=1.6, label="verified shape")
        ax.plot(pos[:, a], pos[:, b], ".", color="0.5", ms=3)
        joints = np.nonzero(crit)[0] + 1
        if joints.size:
            ax.plot(pos[joints, a], pos[joints, b], "o", color="tab:blue", ms=6, label="critical joints")
        tj = np.array(target.joints, dtype=int)
        if tj.size:
            ok = crit[tj - 1]
            ax.plot(
                pos[tj, a],
                pos[tj, b],
                "*",
                ms=16,
                mec="k",
                color="tab:green" if bool(ok.all()) else "tab:red",
                label="target joint",
            )
        scale = 0.25 * length
        ax.plot([0, v[a] * scale], [0, v[b] * scale], alpha=0)  # the arrow counts for the axis limits
        ax.annotate(
            "",
            xy=(v[a] * scale, v[b] * scale),
            xytext=(0, 0),
            arrowprops={"arrowstyle": "->", "color": "tab:orange", "lw": 2},
        )
        ax.plot([], [], color="tab:orange", label="direction v")
        ax.set_xlabel(f"{names[a]} (mm)")
        ax.set_ylabel(f"{names[b]} (mm)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    status = result.status_name(index)
    u = ", ".join(
        f"{n}={x * 1e3:+.2f} mT" if n.startswith("B") else f"{n}={x:+.4g}"
        for n, x in zip(result.actuation_names, result.u[index].tolist(), strict=False)
    )
    axes[0][0].set_title(
        f"{scene_name + ': ' if scene_name else ''}{target.describe()} — {status}\n"
        f"u* = {u}\nmargin {float(result.local_margin[index]):.4f} rad, "
        f"Morse count {int(result.morse.count[index])}",
        fontsize=9,
        loc="left",
    )
    out = Path(path)
    write_png(fig, out, bbox_inches="tight")
    plt.close(fig)
    return out
