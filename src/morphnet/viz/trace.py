"""Matplotlib figures of traces: tip and Morse class along a path with the jumps marked, shapes just before
and after each jump, and hysteresis maps."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib.pyplot as plt
import numpy as np
import torch
from torch import Tensor

from morphnet.morphology import morse
from morphnet.tracing.hysteresis import HysteresisMap
from morphnet.tracing.trace import Event, Trace
from morphnet.viz.shapes import plot_class_map, save_figure, shape_axes

if TYPE_CHECKING:
    from morphnet.physics.scene import Scene
    from morphnet.tracing.output import SceneHysteresis

__all__ = ["plot_hysteresis_map", "plot_jump_shapes", "plot_trace", "trace_figures"]

_EVENT_STYLE = {
    int(Event.FOLD): ("C3", "fold"),
    int(Event.PITCHFORK): ("C2", "pitchfork"),
    int(Event.JUMP): ("C1", "jump"),
}


def _tip_series(trace: Trace, index: int) -> tuple[np.ndarray, list[str]]:
    """Tip angle (planar: the sum of the joint angles, rad) ``(T, 1)`` or tip position (mm) ``(T, 3)`` of one
    path, and the labels."""
    if trace.theta.shape[-1] == 1:
        return trace.theta[index].double().sum((-1, -2)).numpy()[:, None], ["tip angle (rad)"]
    return trace.positions[index, :, -1].double().numpy() * 1e3, ["tip x (mm)", "tip y (mm)", "tip z (mm)"]


def plot_trace(
    trace: Trace,
    counts: Tensor | np.ndarray,
    path: str | Path,
    *,
    index: int = 0,
    parameter: np.ndarray | None = None,
    xlabel: str = "path parameter (steps)",
    names: Mapping[int, str] | None = None,
    title: str = "",
) -> Path:
    """Tip (angle or position) and Morse class of path ``index`` against the path parameter.

    Stable states are drawn as lines, unstable or unconverged ones as crosses; every event is a vertical
    line at its location (folds red, pitchforks green, unresolved jumps orange).

    Args:
        trace: the trace.
        counts: Morse counts ``(B, T)`` (e.g. ``trace.labels("initial").count``).
        path: PNG file to write.
        index: which path.
        parameter: the abscissa of the samples ``(T,)`` (default: the sample index); events are placed by
            linear interpolation between samples.
        xlabel: its label.
        names: count → class name.
        title: figure title.
    """
    tip, labels = _tip_series(trace, index)
    n_t = tip.shape[0]
    x = np.arange(n_t, dtype=float) if parameter is None else np.asarray(parameter, dtype=float)
    cnt = np.asarray(counts)[index].astype(int)
    good = (trace.stable[index] & trace.converged[index]).numpy()
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    for k in range(tip.shape[1]):
        y = np.where(good, tip[:, k], np.nan)
        ax.plot(x, y, lw=1.2, color=f"C{k}", label=labels[k])
        if not good.all():
            ax.plot(x[~good], tip[~good, k], "x", color="k", ms=4)
    bx.step(x, cnt, where="post", color="C0", lw=1.2)
    ev = trace.events
    mine = (ev.path == index).nonzero()[:, 0].tolist()
    seen: set[int] = set()
    for e in mine:
        step, s = int(ev.step[e]), float(ev.parameter[e])
        at = x[step - 1] + s * (x[step] - x[step - 1])
        colour, name = _EVENT_STYLE[int(ev.kind[e])]
        label = name if int(ev.kind[e]) not in seen else None
        seen.add(int(ev.kind[e]))
        for axis in (ax, bx):
            axis.axvline(at, color=colour, ls="--", lw=0.8, label=label if axis is ax else None)
    ticks = np.unique(cnt)
    bx.set_yticks(ticks)
    bx.set_yticklabels([f"{names.get(int(c), c) if names else c}" for c in ticks])
    bx.set_ylabel("Morse class")
    bx.set_xlabel(xlabel)
    ax.set_ylabel(" / ".join(labels) if len(labels) == 1 else "tip position (mm)")
    ax.grid(alpha=0.3)
    bx.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return save_figure(fig, ax, title, path)


def plot_jump_shapes(
    before: Tensor | np.ndarray,
    after: Tensor | np.ndarray,
    path: str | Path,
    *,
    labels: list[str] | None = None,
    title: str = "",
    plane: tuple[int, int] = (0, 2),
) -> Path:
    """Centrelines just before (dashed) and just after (solid) each jump, one colour per event.

    Args:
        before, after: positions ``(E, P, 3)`` (m).
        path: PNG file to write.
        labels: one legend entry per event.
        title: figure title.
        plane: the two world axes drawn (default x–z).
    """
    pb = np.asarray(before, dtype=float) * 1e3
    pa = np.asarray(after, dtype=float) * 1e3
    a, b = plane
    fig, ax = plt.subplots(figsize=(6, 6))
    for k in range(pb.shape[0]):
        colour = f"C{k % 10}"
        ax.plot(pb[k, :, a], pb[k, :, b], ls="--", color=colour, lw=1.2)
        ax.plot(pa[k, :, a], pa[k, :, b], color=colour, lw=1.5, label=labels[k] if labels else None)
    if not pb.shape[0]:
        ax.text(0.5, 0.5, "no jumps", ha="center", va="center", transform=ax.transAxes)
    shape_axes(ax, plane)
    if labels and pb.shape[0]:
        ax.legend(loc="best", fontsize=7, title="before (dashed) → after")
    return save_figure(fig, ax, title, path)


def plot_hysteresis_map(
    hm: HysteresisMap,
    strategy: str,
    x: np.ndarray,
    y: np.ndarray,
    path: str | Path,
    *,
    xlabel: str,
    ylabel: str,
    names: Mapping[int, str] | None = None,
    title: str = "",
) -> Path:
    """The up-sweep class map with the coexistence region (two stable classes) hatched and the folds of
    both passes (▲ up, ▼ down) marked."""
    return plot_class_map(
        x,
        y,
        hm.counts_up[strategy],
        path,
        xlabel=xlabel,
        ylabel=ylabel,
        names=names,
        region=hm.coexist[strategy],
        folds=fold_points(hm, x, y),
        title=title,
    )


def fold_points(hm: HysteresisMap, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The folds of a hysteresis map in the grid's axes: ``(E, 3)`` rows of ``(x, y, direction)``."""
    f = hm.folds.double().numpy()
    if not f.size:
        return np.zeros((0, 3))
    xs = np.interp(f[:, 1], np.arange(len(x)), np.asarray(x, dtype=float))
    return np.stack([xs, np.asarray(y, dtype=float)[f[:, 0].astype(int)], f[:, 2]], -1)


def trace_figures(
    scene: Scene,
    tr: Trace,
    out: Path,
    *,
    strategy: str,
    index: int = 0,
    parameter: np.ndarray,
    xlabel: str,
    kind: str,
    hysteresis: SceneHysteresis | None = None,
) -> list[Path]:
    """``trace.png`` (tip and ``strategy`` class along path ``index`` against ``parameter``), ``jumps.png``
    (the shapes around its first eight jumps) and, with a map, ``hysteresis.png``, in ``out``.

    Raises:
        ValueError: ``index`` is not a path of the trace.
    """
    k = index
    if not 0 <= k < len(tr):
        raise ValueError(f"plot_path must lie in [0, {len(tr)}), got {k}")
    x = parameter
    counts = tr.labels(strategy).count
    names = {int(c): morse.class_name(int(c), strategy) for c in torch.unique(counts) if int(c) >= 0}
    written = [
        plot_trace(
            tr,
            counts,
            out / "trace.png",
            index=k,
            parameter=x,
            xlabel=xlabel,
            names=names,
            title=f"{scene.name}: {kind}, {strategy} class",
        ),
    ]
    ev = tr.events[tr.events.path == k]
    jumps = ev[ev.kind != int(Event.PITCHFORK)][:8]
    before = scene.pose(jumps.theta_before).points * scene.length
    after = scene.pose(jumps.theta_after).points * scene.length
    steps, params = jumps.step.tolist(), jumps.parameter.tolist()
    at = [f"{xlabel}: {x[t - 1] + s * (x[t] - x[t - 1]):.3f}" for t, s in zip(steps, params, strict=True)]
    written.append(
        plot_jump_shapes(before, after, out / "jumps.png", labels=at, title=f"{scene.name}: jumps")
    )
    if hysteresis is not None:
        hm = hysteresis.map
        hnames = {int(c): morse.class_name(int(c), strategy) for c in torch.unique(hm.counts_up[strategy])}
        written.append(
            plot_hysteresis_map(
                hm,
                strategy,
                hysteresis.x,
                hysteresis.y,
                out / "hysteresis.png",
                xlabel=hysteresis.xlabel,
                ylabel=hysteresis.ylabel,
                names=hnames,
                title=f"{scene.name}: hysteresis ({strategy}; hatched: two stable classes)",
            )
        )
    return written
