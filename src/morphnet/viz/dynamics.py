"""Figures of a motion (:class:`morphnet.dynamics.simulate.Motion`): shapes over time coloured by Morse class
(a frame strip and a GIF animation via Pillow), Morse counts, energies and the tip trajectory against time."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np

from morphnet.dynamics.snap import visited_counts
from morphnet.morphology import morse
from morphnet.util.files import publish
from morphnet.viz.shapes import shape_axes, write_png

if TYPE_CHECKING:
    from morphnet.dynamics.simulate import Motion

__all__ = ["motion_figures", "rotation_map_figure"]

GIF_FRAMES = 120
"""Most frames of an animation (kept samples are thinned evenly beyond)."""


def _limits(pos: np.ndarray) -> tuple[tuple[float, float], tuple[float, float]]:
    x, z = pos[..., 0], pos[..., 2]
    pad = 0.05 * max(np.ptp(x), np.ptp(z), 1e-9)
    return (x.min() - pad, x.max() + pad), (z.min() - pad, z.max() + pad)


def _draw(ax: plt.Axes, pos: np.ndarray, count: int, strategy: str, title: str, limits: tuple) -> None:
    colour = plt.get_cmap("tab10")(count % 10)
    ax.plot(pos[:, 0], pos[:, 2], color=colour, lw=2)
    ax.plot(pos[-1, 0], pos[-1, 2], "o", color=colour, ms=4)
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    shape_axes(ax, (0, 2))
    ax.set_title(f"{title}\n{morse.class_name(count, strategy)} (count {count})", fontsize=8)


def motion_figures(
    motion: Motion,
    out: Path,
    *,
    strategy: str = "initial",
    index: int = 0,
    frames: int = 8,
    gif: bool = True,
    stem: str = "motion",
) -> list[Path]:
    """Write ``{stem}_frames.png``, ``{stem}.gif`` (``gif``), ``{stem}_counts.png``, ``{stem}_energy.png`` and
    ``{stem}_tip.png`` for sample ``index`` into ``out``; returns the files written."""
    t = motion.times.numpy()
    pos = motion.positions[index].numpy() * 1e3  # (T, P, 3) mm
    counts = {s: c[index].numpy().astype(int) for s, c in motion.counts.items()}
    cnt = counts[strategy]
    limits = _limits(pos)
    written: list[Path] = []

    picks = np.unique(np.linspace(0, t.size - 1, max(1, frames)).round().astype(int))
    fig, axes = plt.subplots(1, picks.size, figsize=(2.2 * picks.size, 3.0), squeeze=False)
    for ax, k in zip(axes[0], picks, strict=True):
        _draw(ax, pos[k], int(cnt[k]), strategy, f"t = {t[k]:.3g} s", limits)
    fig.tight_layout()
    written.append(_save(fig, out / f"{stem}_frames.png"))

    if gif:
        written.append(_animation(pos, cnt, t, strategy, limits, out / f"{stem}.gif"))

    fig, ax = plt.subplots(figsize=(7, 3))
    for s, c in counts.items():
        ax.step(t, c, where="post", label=s)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("Morse count")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    written.append(_save(fig, out / f"{stem}_counts.png"))

    fig, ax = plt.subplots(figsize=(7, 3))
    parts = (("kinetic", motion.kinetic), ("elastic", motion.elastic), ("load", motion.potential))
    for name, e in parts:
        ax.plot(t, e[index].numpy(), label=name)
    ax.plot(t, motion.energy[index].numpy(), "k", lw=1.5, label="total")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("energy (J)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    written.append(_save(fig, out / f"{stem}_energy.png"))

    fig, ax = plt.subplots(figsize=(5, 5))
    tip = pos[:, -1]
    sc = ax.scatter(tip[:, 0], tip[:, 2], c=t, s=6, cmap="viridis")
    ax.plot(tip[:, 0], tip[:, 2], color="0.6", lw=0.6)
    fig.colorbar(sc, ax=ax, label="time (s)")
    shape_axes(ax, (0, 2))
    ax.set_title("tip trajectory")
    written.append(_save(fig, out / f"{stem}_tip.png"))
    return written


def _save(fig: plt.Figure, path: Path) -> Path:
    write_png(fig, path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _animation(
    pos: np.ndarray, cnt: np.ndarray, t: np.ndarray, strategy: str, limits: tuple, path: Path
) -> Path:
    """The shapes over time as a GIF (Pillow), at most :data:`GIF_FRAMES` frames."""
    from PIL import Image

    picks = np.unique(np.linspace(0, t.size - 1, min(GIF_FRAMES, t.size)).round().astype(int))
    images = []
    fig, ax = plt.subplots(figsize=(3.5, 3.5))
    for k in picks:
        ax.clear()
        _draw(ax, pos[k], int(cnt[k]), strategy, f"t = {t[k]:.3g} s", limits)
        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba())  # type: ignore[attr-defined]
        images.append(Image.fromarray(rgba[..., :3].copy()))
    plt.close(fig)
    with publish(path, overwrite=True, lock=False) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=80, loop=0)
    return path


def rotation_map_figure(data: dict[str, np.ndarray], path: Path, strategy: str = "initial") -> Path:
    """The landing class of :func:`morphnet.dynamics.snap.rotation_map` over (rate, |B|) for ``strategy``
    (colour: the count after the motion; ✕: a landing in another class than the quasi-static trace's; the
    number in a cell: the transient counts visited on the way, neither start nor landing); written to
    ``path``."""
    rate, mag = data["rate"], data["magnitude"] * 1e3
    final, changed = data[f"final/{strategy}"], data[f"changed/{strategy}"]
    transient = data[f"transient/{strategy}"]
    top = int(max(final.max(), data[f"quasi_static/{strategy}"].max(), 1))
    fig, ax = plt.subplots(figsize=(1.6 + 0.55 * rate.size, 1.4 + 0.4 * mag.size))
    cmap = plt.get_cmap("viridis", top + 1)
    image = ax.imshow(final.T, origin="lower", aspect="auto", cmap=cmap, vmin=-0.5, vmax=top + 0.5)
    for i in range(rate.size):
        for j in range(mag.size):
            if changed[i, j]:
                ax.plot(i, j, "x", color="white", ms=9, mew=2)
            extra = ",".join(map(str, visited_counts(int(transient[i, j]))))
            if extra:
                ax.text(i, j - 0.32, extra, ha="center", va="center", color="w", fontsize=6)
    ax.set_xticks(range(rate.size), [f"{r:.3g}" for r in rate], rotation=45, fontsize=7)
    ax.set_yticks(range(mag.size), [f"{m:.3g}" for m in mag], fontsize=7)
    ax.set_xlabel("rotation rate (deg/s)")
    ax.set_ylabel("|B| (mT)")
    ax.set_title(f"landing class ({strategy}); ✕ ≠ quasi-static", fontsize=9)
    bar = fig.colorbar(image, ax=ax, ticks=range(top + 1))
    bar.set_label("Morse count after the motion")
    return _save(fig, path)
