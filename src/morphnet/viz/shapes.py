"""Matplotlib figures: equilibrium shapes coloured by Morse class, with critical joints marked."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import torch
from torch import Tensor

from morphnet.morphology import morse
from morphnet.morphology.certify import label_equilibria
from morphnet.physics.feasible import random_actuations
from morphnet.util.files import publish

if TYPE_CHECKING:
    from morphnet.physics.equilibrium import Equilibrium, SolverOptions
    from morphnet.physics.scene import Scene

__all__ = [
    "class_names",
    "plot_class_map",
    "plot_shapes",
    "plot_sphere_map",
    "random_shapes",
    "save_figure",
    "shape_axes",
    "write_png",
]


def save_figure(fig: plt.Figure, ax: plt.Axes, title: str, path: str | Path) -> Path:
    """Title the axes, write the figure as PNG and release it."""
    ax.set_title(title)
    out = write_png(fig, path, bbox_inches="tight")
    plt.close(fig)
    return out


def write_png(fig: plt.Figure, path: str | Path, dpi: int = 120, **options: Any) -> Path:
    """Write ``fig`` as PNG atomically (a temporary file renamed over ``path``): a reader or a second
    writer never sees a torn image. Replaces ``path``; the commands check their outputs before drawing."""
    out = Path(path)
    with publish(out, overwrite=True, lock=False) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", **options)
    return out


def class_names(strategy: str, counts: Tensor) -> dict[int, str]:
    """Count → class name (:func:`morphnet.morphology.morse.class_name`) of every count in ``counts``."""
    return {int(c): morse.class_name(int(c), strategy) for c in torch.unique(counts)}


def shape_axes(ax: plt.Axes, plane: tuple[int, int]) -> None:
    """Axes of centrelines drawn in ``plane`` (two world axes, mm): labelled, equal scale, light grid."""
    axes = "xyz"
    ax.set_xlabel(f"{axes[plane[0]]} (mm)")
    ax.set_ylabel(f"{axes[plane[1]]} (mm)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)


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
    shape_axes(ax, plane)
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, ax, title, path)


def random_shapes(
    scene: Scene,
    n: int,
    seed: int,
    strategies: Sequence[str],
    out_dir: str | Path,
    title: Callable[[str], str],
    options: SolverOptions | None = None,
    **label_options: Any,
) -> tuple[Equilibrium, dict[str, Path]]:
    """Solve ``n`` random admissible actuations of ``scene`` (generator seed ``seed``), label them by
    every strategy (``label_options``: ``tol``, ``n_directions``, ``tau`` of
    :func:`morphnet.morphology.certify.label_equilibria`) and draw
    ``shapes_<strategy>.png`` into ``out_dir`` for each (critical joints marked, titled
    ``title(strategy)``). Returns the equilibria and each strategy's figure."""
    rng = np.random.default_rng(seed)
    eq = scene.solve(random_actuations(*scene.bounds, scene.field_max, n, rng), options=options)
    labels, _ = label_equilibria(scene, eq, strategies, options=options, **label_options)
    figures = {
        s: plot_shapes(
            eq.positions,
            labels[s].count,
            Path(out_dir) / f"shapes_{s}.png",
            critical=labels[s].critical,
            names=class_names(s, labels[s].count),
            title=title(s),
        )
        for s in strategies
    }
    return eq, figures


def plot_sphere_map(
    counts: Tensor | np.ndarray,
    directions: Tensor | np.ndarray,
    path: str | Path,
    *,
    best: Tensor | np.ndarray | None = None,
    title: str = "",
    count_label: str = "Morse count",
) -> Path:
    """Morse count over the sphere of directions (equirectangular), with the argmax and the world axes.

    Args:
        counts: ``(n_theta, n_phi)`` counts on the grid of :func:`morphnet.morphology.morse.sphere_map`.
        directions: ``(n_theta, n_phi, 3)`` grid directions.
        path: PNG file to write.
        best: a maximising direction ``(3,)`` to mark (e.g. the exact ``"max"`` direction).
        title: figure title.
        count_label: colour-bar label (e.g. ``"τ-count"``).
    """
    cnt = np.asarray(counts)
    d = np.asarray(directions)
    polar = np.degrees(np.arccos(np.clip(d[..., 2], -1, 1)))
    azimuth = np.degrees(np.mod(np.arctan2(d[..., 1], d[..., 0]), 2 * np.pi))
    fig, ax = plt.subplots(figsize=(8, 4))
    levels = np.arange(cnt.min(), cnt.max() + 2) - 0.5
    mesh = ax.contourf(azimuth, polar, cnt, levels=levels, cmap="viridis")
    fig.colorbar(mesh, ax=ax, ticks=np.arange(cnt.min(), cnt.max() + 1), label=count_label)

    def mark(v: np.ndarray, label: str, style: str) -> None:
        v = v / np.linalg.norm(v)
        ax.plot(
            np.degrees(np.mod(np.arctan2(v[1], v[0]), 2 * np.pi)),
            np.degrees(np.arccos(np.clip(v[2], -1, 1))),
            style,
            ms=9,
            mec="w",
            label=label,
        )

    for k, name in enumerate("xyz"):
        for sign in (1, -1):
            axis = np.zeros(3)
            axis[k] = sign
            mark(axis, f"{'+' if sign > 0 else '−'}{name}" if k == 0 and sign > 0 else "", "k+")
    if best is not None:
        mark(np.asarray(best, dtype=float), "argmax", "r*")
    ax.set_xlabel("azimuth from +x (deg)")
    ax.set_ylabel("polar angle from +z (deg)")
    ax.invert_yaxis()
    ax.legend(loc="lower right", fontsize=8)
    return save_figure(fig, ax, title, path)


def plot_class_map(
    x: np.ndarray,
    y: np.ndarray,
    counts: Tensor | np.ndarray,
    path: str | Path,
    *,
    xlabel: str,
    ylabel: str,
    names: Mapping[int, str] | None = None,
    flagged: Tensor | np.ndarray | None = None,
    region: Tensor | np.ndarray | None = None,
    folds: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """Class map over a 2-D actuation grid.

    Args:
        x, y: grid axes ``(n_x,)``, ``(n_y,)``.
        counts: ``(n_y, n_x)`` Morse counts.
        path: PNG file to write.
        xlabel, ylabel: axis labels.
        names: count → class name for the colour bar.
        flagged: ``(n_y, n_x)`` mask of samples not converged/stable, hatched in grey.
        region: ``(n_y, n_x)`` mask of a hysteresis region (two stable classes), hatched in black.
        folds: ``(E, 3)`` fold points ``(x, y, direction)``, marked ▲ (direction > 0) or ▼.
        title: figure title.
        count_label: colour-bar label (e.g. ``"τ-count"``).
    """
    cnt = np.asarray(counts)
    values = np.unique(cnt)
    cmap = plt.get_cmap("tab10")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    index = np.searchsorted(values, cnt)
    colours = matplotlib.colors.ListedColormap([cmap(int(v) % 10) for v in values])
    mesh = ax.pcolormesh(x, y, index, cmap=colours, vmin=-0.5, vmax=len(values) - 0.5, shading="nearest")
    bar = fig.colorbar(mesh, ax=ax, ticks=np.arange(len(values)))
    bar.ax.set_yticklabels([f"{names.get(int(v), v) if names else v} ({int(v)})" for v in values])
    if flagged is not None and np.asarray(flagged).any():
        mask = np.ma.masked_where(~np.asarray(flagged), np.ones_like(cnt, dtype=float))
        ax.pcolormesh(
            x, y, mask, cmap=matplotlib.colors.ListedColormap(["0.5"]), shading="nearest", alpha=0.8
        )
    if region is not None and np.asarray(region).any():
        ax.contourf(x, y, np.asarray(region, dtype=float), levels=[0.5, 1.5], colors="none", hatches=["///"])
        ax.contour(x, y, np.asarray(region, dtype=float), levels=[0.5], colors="k", linewidths=0.8)
    if folds is not None and len(folds):
        f = np.asarray(folds, dtype=float)
        for sign, marker, name in ((1, "^", "fold (sweep up)"), (-1, "v", "fold (sweep down)")):
            k = np.sign(f[:, 2]) == sign
            if k.any():
                ax.plot(f[k, 0], f[k, 1], marker, color="k", ms=4, ls="none", label=name)
        ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.08), ncol=2, fontsize=7, frameon=False)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return save_figure(fig, ax, title, path)
