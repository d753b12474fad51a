"""Morphology in motion: where a robot lands after a snap-through and which Morse classes it passes through.

* :func:`landing`: per sample of a :class:`~morphnet.dynamics.simulate.Motion`, the class at the start and at
  the end, every class visited (a bit mask over counts), the *transient* classes (visited, but neither the
  start nor the landing class) and the settling time (the first kept time after which every point of the
  centreline stays within ``band`` of its final position, relative to the robot length).
* :func:`step_landings`: field (or any actuation) steps from a start state, against the quasi-static
  counterpart, the trace of the straight ramp between the same actuations (:meth:`Scene.trace`): where the
  landing class differs, the dynamics changed the outcome.
* :func:`rotation_map`: a uniform field of each magnitude turned from one angle to another at each rate,
  against the trace of the same rotation: landing classes and transient classes over rate × |B|.
* :func:`step_dataset`: the per-sample arrays of a step study (the start actuation, the actuation after the
  step, the class after the motion, the transient classes and the settling time per strategy), for a
  dataset of "actuation step → class after the motion".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from morphnet.dynamics.actuation import RotatingField, step
from morphnet.dynamics.simulate import Damping, Motion, MotionStatus, SimulationOptions, simulate
from morphnet.morphology.morse import describe
from morphnet.physics.scene import Scene
from morphnet.tracing.paths import field, line, rotated

__all__ = ["Landing", "landing", "rotation_map", "step_dataset", "step_landings", "visited_counts"]

MAX_COUNT = 62
"""Counts above this share the top bit of the visited mask."""


@dataclass
class Landing:
    """Outcome of a batch of motions, per strategy ``{strategy: (B,)}``.

    Attributes:
        start, final: the count at the first and at the last kept time.
        visited: bit ``c`` set where count ``c`` occurred at some kept time (int64).
        transient: ``visited`` without the start and the final class.
        settling_time: first kept time (s) after which the centreline stays within the band of its final
            shape ``(B,)``; NaN where it has not stayed there for the ``hold`` time of :func:`landing` by
            the end of the run (it may still move: its last class need not be its landing class).
        status: the motion's final :class:`~morphnet.dynamics.simulate.MotionStatus` ``(B,)``.
    """

    start: dict[str, Tensor]
    final: dict[str, Tensor]
    visited: dict[str, Tensor]
    transient: dict[str, Tensor]
    settling_time: Tensor
    status: Tensor


def _bits(counts: Tensor) -> Tensor:
    return torch.ones_like(counts, dtype=torch.int64) << counts.long().clamp(0, MAX_COUNT)


def visited_counts(mask: Tensor | int) -> list[int]:
    """The counts set in a visited mask."""
    m = int(mask)
    return [c for c in range(MAX_COUNT + 1) if m >> c & 1]


def landing(motion: Motion, band: float = 0.02, length: float | None = None, hold: float = 0.0) -> Landing:
    """The :class:`Landing` of ``motion``; ``band`` relative to ``length`` (default the robot's extent,
    the base-to-tip arc length of the chain); a motion counts as settled once it has stayed in the band for
    ``hold`` seconds before the end of the run (the last kept sample is always in it: with ``hold = 0`` every
    motion settles)."""
    pos = motion.positions
    if length is None:
        length = float((pos[0, 0, 1:] - pos[0, 0, :-1]).norm(dim=-1).sum())
    dev = (pos - pos[:, -1:]).norm(dim=-1).amax(-1) / length  # (B, T)
    outside = dev > band
    t = motion.times
    # last kept index outside the band; settled from the next one on
    idx = torch.arange(t.numel()).expand_as(outside)
    last = torch.where(outside, idx, torch.full_like(idx, -1)).amax(-1)
    settled_at = (last + 1).clamp(max=t.numel() - 1)
    held = (last + 1 < t.numel()) & (t[-1] - t[settled_at] >= hold)
    settling = torch.where(held, t[settled_at], torch.full_like(t[settled_at], math.nan))
    start, final, visited, transient = {}, {}, {}, {}
    for s, c in motion.counts.items():
        start[s], final[s] = c[:, 0], c[:, -1]
        bits = _bits(c)
        v = torch.zeros_like(bits[:, 0])
        for k in range(bits.shape[1]):
            v = v | bits[:, k]
        visited[s] = v
        transient[s] = v & ~(_bits(c[:, 0]) | _bits(c[:, -1]))
    return Landing(start, final, visited, transient, settling, motion.status[:, -1])


def _quasi_static(scene: Scene, path: Tensor, theta0: Tensor, strategies: Sequence[str]) -> dict[str, Tensor]:
    """Counts at the end of the quasi-static trace of ``path (B, T, n_u)`` from ``theta0``."""
    tr = scene.trace(path, theta0=theta0)
    tangents = tr.tangents[:, -1]
    return {s: describe(tangents, s).count for s in strategies}


def step_landings(
    scene: Scene,
    before: Tensor | np.ndarray | Sequence[float],
    after: Tensor | np.ndarray,
    options: SimulationOptions,
    damping: Damping | None = None,
    theta0: Tensor | None = None,
    band: float = 0.02,
    hold: float = 0.0,
) -> tuple[Landing, dict[str, Tensor], Motion]:
    """Steps from ``before`` (``(n_u,)`` shared, or ``(B, n_u)`` one per sample; the robot at ``theta0``,
    default its equilibrium there by the default rule) to each of ``after (B, n_u)``: the :class:`Landing`
    (``band``, ``hold``: :func:`landing`),
    the quasi-static counts (the trace of the ramp ``before → after`` from the same state) per strategy
    ``(B,)`` and the motion."""
    a = torch.as_tensor(np.asarray(after, dtype=float) if not isinstance(after, Tensor) else after)
    a = a.to(options.dtype).reshape(-1, scene.actuation_dim)
    b0 = torch.as_tensor(np.asarray(before, dtype=float)).to(options.dtype)
    shared = b0.ndim == 1
    b0 = b0.reshape(-1, scene.actuation_dim).expand_as(a) if shared else b0.reshape_as(a)
    if theta0 is None:
        theta0 = scene.solve(b0[:1] if shared else b0, dtype=options.dtype).theta
    th = theta0.to(options.dtype).expand(a.shape[0], *theta0.shape[1:]).contiguous()
    motion = simulate(scene, step(b0, a, 0.0), options, damping, theta0=th)
    quasi = _quasi_static(scene, line(b0, a, 50), th, options.strategies)
    return landing(motion, band, hold=hold), quasi, motion


def rotation_map(
    scene: Scene,
    magnitudes: Sequence[float],
    rates: Sequence[float],
    start: float,
    stop: float,
    options: SimulationOptions,
    damping: Damping | None = None,
    settle: float = 0.0,
    band: float = 0.02,
) -> dict[str, np.ndarray]:
    """A uniform field of each of ``magnitudes`` (T) turned from ``start`` to ``stop`` (deg) at each of
    ``rates`` (deg/s), then held for ``settle`` s, from the trace's equilibrium at ``start`` (the branch of
    a rotation from 0°): landing and transient classes per strategy over ``(rate, |B|)`` against the trace of
    the same rotation. ``options.duration`` is replaced by the slowest rotation plus ``settle`` (rounded up to
    whole steps).

    Returns:
        ``rate (R,)``, ``magnitude (M,)`` and per strategy ``final/<s>``, ``quasi_static/<s>``,
        ``transient/<s>`` (visited mask without start and end), ``changed/<s>`` (final ≠ quasi-static), each
        ``(R, M)``, with ``settling_time`` and ``status`` ``(R, M)``.
    """
    mags = np.asarray(magnitudes, dtype=float)
    rate = np.asarray(rates, dtype=float)
    if mags.ndim != 1 or rate.ndim != 1 or not (np.all(rate > 0) and np.all(np.isfinite(rate))):
        raise ValueError("rates must be positive and finite, magnitudes a list")
    base = np.stack([field(scene, m, 0.0) for m in mags])
    angles = np.radians(np.linspace(0.0, start, max(2, math.ceil(abs(start)) + 1)))
    tr0 = scene.trace(rotated(scene, base, angles))
    theta0 = tr0.theta[:, -1]  # (M, N, d)
    span = math.radians(stop - start)
    quasi = _quasi_static(scene, rotated(scene, base, np.radians(np.linspace(start, stop, 181))), theta0,
                          options.strategies)  # fmt: skip
    r, m = rate.size, mags.size
    duration = abs(span) / math.radians(rate.min()) + settle
    steps = math.ceil(duration / options.dt)
    opts = SimulationOptions(**{**options.__dict__, "duration": steps * options.dt})
    freq = torch.as_tensor(np.repeat(rate, m) / 360.0 * np.sign(span or 1.0), dtype=options.dtype)
    # each sample turns at its rate until its own stop: a profile per rate (samples of one rate share it)
    finals: dict[str, list[Tensor]] = {s: [] for s in options.strategies}
    trans: dict[str, list[Tensor]] = {s: [] for s in options.strategies}
    settling, status = [], []
    for k in range(r):
        f = freq[k * m : (k + 1) * m]
        stop_time = abs(span) / math.radians(rate[k])
        prof = RotatingField(scene, base, f, phase=math.radians(start), stop=stop_time)
        motion = simulate(scene, prof, opts, damping, theta0=theta0)
        land = landing(motion, band)
        for s in options.strategies:
            finals[s].append(land.final[s])
            trans[s].append(land.transient[s])
        settling.append(land.settling_time - stop_time)
        status.append(land.status)
    out: dict[str, np.ndarray] = {"rate": rate, "magnitude": mags}
    for s in options.strategies:
        fin = torch.stack(finals[s]).numpy()
        out[f"final/{s}"] = fin
        out[f"quasi_static/{s}"] = np.broadcast_to(quasi[s].numpy(), fin.shape).copy()
        out[f"transient/{s}"] = torch.stack(trans[s]).numpy()
        out[f"changed/{s}"] = fin != out[f"quasi_static/{s}"]
    out["settling_time"] = torch.stack(settling).numpy()
    out["status"] = torch.stack(status).numpy()
    return out


def step_dataset(
    scene: Scene,
    before: Tensor | np.ndarray | Sequence[float],
    after: Tensor | np.ndarray,
    options: SimulationOptions,
    damping: Damping | None = None,
    theta0: Tensor | None = None,
    band: float = 0.02,
    hold: float = 0.0,
) -> dict[str, np.ndarray]:
    """The arrays of a step dataset (``before``: ``(n_u,)`` shared or ``(B, n_u)``), per sample:

    * ``actuation_before``, ``actuation`` (after the step) ``(B, n_u)``;
    * per strategy ``labels/<s>`` (class after the motion), ``margins/<s>`` and ``ambiguous/<s>`` (of the
      final state), ``quasi_static/<s>`` (end of the quasi-static ramp), ``static/<s>`` (the static
      equilibrium at the final actuation by the default branch rule, which a static dataset holds; −1 where
      it did not converge),
      ``start/<s>``, ``transient/<s>`` (visited mask without start and landing);
    * ``theta`` ``(B, N, d)`` (final state), ``settling_time`` (s, NaN if not settled), ``motion_status``
      (:class:`~morphnet.dynamics.simulate.MotionStatus`; a failed motion's labels are those of its last
      good state), ``failed``;
    * ``converged``: the motion did not fail and settled, staying in the ``band`` for ``hold`` seconds before
      the end of the run (:func:`landing`; its label is the class after the motion), ``stable``: and the
      static solve from its final state at the final actuation converges to a stable equilibrium.
    """
    land, quasi, motion = step_landings(scene, before, after, options, damping, theta0, band, hold)
    final = motion.actuation[:, -1]
    theta = motion.theta[:, -1]
    failed = land.status == MotionStatus.FAILED
    settled = torch.isfinite(land.settling_time) & ~failed
    rest = scene.solve(final, theta0=torch.nan_to_num(theta), dtype=options.dtype)
    static = scene.solve(final, dtype=options.dtype)
    tangents = motion.tangents[:, -1]
    out: dict[str, np.ndarray] = {
        "actuation_before": np.broadcast_to(  # the motion's first kept actuation is already the step's
            np.asarray(before, dtype=float).reshape(-1, scene.actuation_dim), final.shape
        ).copy(),
        "actuation": final.numpy(),
        "theta": theta.numpy().astype(np.float32),
        "settling_time": land.settling_time.numpy(),
        "motion_status": land.status.numpy().astype(np.int8),
        "failed": failed.numpy(),
        "converged": settled.numpy(),
        "stable": (settled & rest.converged & rest.stable).numpy(),
    }
    for s in options.strategies:
        d = describe(tangents, s)
        out[f"labels/{s}"] = land.final[s].numpy().astype(np.int16)
        out[f"margins/{s}"] = d.margin.numpy().astype(np.float32)
        out[f"ambiguous/{s}"] = d.ambiguous.numpy()
        out[f"start/{s}"] = land.start[s].numpy().astype(np.int16)
        out[f"quasi_static/{s}"] = quasi[s].numpy().astype(np.int16)
        count = describe(static.tangents, s).count
        out[f"static/{s}"] = torch.where(static.converged, count, -1).numpy().astype(np.int16)
        out[f"transient/{s}"] = land.transient[s].numpy()
    return out
