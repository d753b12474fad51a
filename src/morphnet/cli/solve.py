"""``morphnet-solve``: solve and label random actuations of a scene, print a summary (and a figure).

Example: ``morphnet-solve scene=mag3_spatial n_samples=2000 solver.method=direct``.
"""

from __future__ import annotations

import contextlib
import logging
import time

import numpy as np
import torch
from omegaconf import DictConfig

from morphnet.cli.common import claim_run_dir, hydra_entry, run_dir
from morphnet.morphology import morse
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.feasible import random_actuations
from morphnet.physics.scene import Scene
from morphnet.util.hydra import torch_dtype

log = logging.getLogger(__name__)


def run(cfg: DictConfig) -> dict[str, float]:
    """Solve ``n_samples`` random actuations of ``cfg.scene``, label them and report rates."""
    with contextlib.ExitStack() as stack:
        if cfg.plot:  # an earlier run's figure is refused before solving; the directory held until drawn
            stack.enter_context(claim_run_dir(run_dir(), ["shapes.png"], cfg.overwrite))
        return _run(cfg)


def _run(cfg: DictConfig) -> dict[str, float]:
    scene = Scene.from_config(cfg.scene)
    options = SolverOptions.from_mapping(cfg.solver, torch_dtype(cfg.dtype), str(cfg.device))
    if int(cfg.n_samples) < 1:
        raise ValueError(f"n_samples must be >= 1, got {cfg.n_samples}")
    rng = np.random.default_rng(int(cfg.seed))
    lower, upper = scene.bounds
    u = random_actuations(lower, upper, scene.field_max, int(cfg.n_samples), rng)
    print(f"{scene}\nsolving {len(u)} random actuations ({options.method}) …", flush=True)
    start = time.perf_counter()
    eq = scene.solve(u, options=options)
    solve_time = time.perf_counter() - start
    summary = eq.summary()
    summary["equilibria_per_s"] = len(u) / solve_time
    lines = [
        f"solved {len(u)} in {solve_time:.2f} s ({summary['equilibria_per_s']:.0f} equilibria/s)",
        f"converged {summary['converged_rate']:.4%}, stable {summary['stable_rate']:.4%}, "
        f"max residual {summary['max_residual']:.1e} EI/L, "
        f"median iterations {summary['median_iterations']:.0f}",
    ]
    start = time.perf_counter()
    labels = morse.label_all(eq.tangents, tuple(cfg.strategies))
    label_time = time.perf_counter() - start
    lines.append(f"labelled with {list(cfg.strategies)} in {label_time:.2f} s")
    for strategy, result in labels.items():
        counts = torch.bincount(result.count, minlength=1)
        hist = ", ".join(
            f"{morse.class_name(c, strategy)}={int(n)}" for c, n in enumerate(counts.tolist()) if n
        )
        ambiguous = float(result.ambiguous.double().mean())
        lines.append(f"  {strategy:>8}: {hist}   (ambiguous {ambiguous:.2%})")
        summary[f"ambiguous_{strategy}"] = ambiguous
    print("\n".join(lines), flush=True)
    if cfg.plot:
        from morphnet.viz.shapes import plot_shapes

        out = run_dir()
        first = str(cfg.strategies[0])
        pick = slice(0, min(60, len(u)))
        counts = labels[first].count[pick]
        names = {int(c): morse.class_name(int(c), first) for c in torch.unique(counts)}
        path = plot_shapes(
            eq.positions[pick],
            counts,
            out / "shapes.png",
            critical=labels[first].critical[pick],
            names=names,
            title=f"{scene.name}: {first} strategy",
        )
        print(f"figure: {path}")
    return summary


main = hydra_entry("solve", run)

if __name__ == "__main__":
    main()
