"""Figures of measured centrelines: the points, the fitted PRB shape and the critical points of both."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from torch import Tensor

from morphnet.viz.shapes import write_png

__all__ = ["plot_measurement"]


def plot_measurement(
    points: Tensor | np.ndarray,
    fitted: Tensor | np.ndarray,
    path: str | Path,
    *,
    point_critical: Tensor | np.ndarray | None = None,
    fitted_critical: Tensor | np.ndarray | None = None,
    sigma: float | None = None,
    planar: bool = True,
    title: str = "",
) -> Path:
    """One measured curve and its fit, in millimetres: the x–z plane (planar) or x–z and y–z (spatial).

    Args:
        points: ``(K, 3)`` measured points (m); NaN rows (masked points) are skipped.
        fitted: ``(N + 2, 3)`` fitted link end points (m), base to tip.
        path: PNG file to write.
        point_critical: ``(K,)`` bool, the points kept as critical by the persistence filter (circled).
        fitted_critical: ``(N,)`` bool, critical joints of the fitted shape (joint ``i`` at ``fitted[i]``).
        sigma: noise level (m), shown in the legend.
        planar: one panel (x–z) or two (x–z, y–z).
        title: figure title.
    """
    q = np.asarray(points, dtype=float) * 1e3
    f = np.asarray(fitted, dtype=float) * 1e3
    planes = [(0, 2)] if planar else [(0, 2), (1, 2)]
    fig, axes = plt.subplots(1, len(planes), figsize=(6 * len(planes), 6), squeeze=False)
    label = "measured points" + (f" (σ = {sigma * 1e3:.3g} mm)" if sigma is not None else "")
    for ax, (a, b) in zip(axes[0], planes, strict=True):
        ax.plot(q[:, a], q[:, b], ".", ms=4, color="0.35", label=label)
        ax.plot(f[:, a], f[:, b], "-", lw=1.6, color="C0", label="fitted PRB shape")
        if point_critical is not None:
            c = np.asarray(point_critical, dtype=bool)
            ax.plot(q[c, a], q[c, b], "o", ms=9, mfc="none", mec="C3", mew=1.5, label="critical (points)")
        if fitted_critical is not None:
            joints = np.nonzero(np.asarray(fitted_critical, dtype=bool))[0] + 1
            ax.plot(
                f[joints, a], f[joints, b], "s", ms=5, color="C1", mec="k", mew=0.4, label="critical (fit)"
            )
        names = "xyz"
        ax.set_xlabel(f"{names[a]} (mm)")
        ax.set_ylabel(f"{names[b]} (mm)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.suptitle(title)
    out = Path(path)
    write_png(fig, out, bbox_inches="tight")
    plt.close(fig)
    return out
