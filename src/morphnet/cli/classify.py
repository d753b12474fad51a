"""``morphnet-classify``: draw a scene's Morse classification (shapes, class maps, a sphere map).

Example: ``morphnet-classify scene=mag3_planar grid.nx=181``. Writes PNG files into the run directory.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig

from morphnet.cli.common import claim_run_dir, hydra_entry, run_dir
from morphnet.morphology import morse
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.scene import Scene
from morphnet.tracing.paths import actuation_grid
from morphnet.util.hydra import torch_dtype
from morphnet.viz.shapes import class_names, plot_class_map, plot_sphere_map, random_shapes


def run(cfg: DictConfig) -> dict[str, str]:
    """Solve a grid and random samples of ``cfg.scene``, label them and write the figures."""
    names = ["class_map_*.png", "shapes_*.png", "sphere_map.png"]
    with claim_run_dir(run_dir(), names, cfg.overwrite) as out:  # before any solve; held until drawn
        return _run(cfg, out)


def _run(cfg: DictConfig, out: Path) -> dict[str, str]:
    scene = Scene.from_config(cfg.scene)
    options = SolverOptions.from_mapping(cfg.solver, torch_dtype(cfg.dtype), str(cfg.device))
    strategies = tuple(cfg.strategies)
    written: dict[str, str] = {}

    u, x, y, xlabel, ylabel = actuation_grid(scene, int(cfg.grid.nx), int(cfg.grid.ny))
    grid_eq = scene.solve(u, options=options)
    grid_labels = morse.label_all(grid_eq.tangents, strategies)
    flagged = (~grid_eq.converged).reshape(len(y), len(x)).numpy()
    hm = None
    if cfg.hysteresis.enabled:
        from morphnet.tracing.hysteresis import hysteresis_map

        hm = hysteresis_map(
            scene,
            u.reshape(len(y), len(x), -1),
            strategies,
            turns=int(cfg.hysteresis.turns),
            dtype=options.dtype,
            device=options.device,
            solver_options=options,
        )
    for s in strategies:
        counts = grid_labels[s].count.reshape(len(y), len(x))
        marks: dict[str, Any] = {}
        if hm is not None:
            from morphnet.viz.trace import fold_points

            marks = {"region": hm.coexist[s], "folds": fold_points(hm, x, y)}
        path = plot_class_map(
            x,
            y,
            counts,
            out / f"class_map_{s}.png",
            xlabel=xlabel,
            ylabel=ylabel,
            names=class_names(s, counts),
            flagged=flagged,
            title=f"{scene.name}: {s}" + ("  (hatched: hysteresis)" if hm is not None else ""),
            **marks,
        )
        written[f"class_map_{s}"] = str(path)

    eq, shapes = random_shapes(
        scene,
        int(cfg.n_shapes),
        int(cfg.seed),
        strategies,
        out,
        lambda s: f"{scene.name}: {s} strategy",
        options,
    )
    written.update({f"shapes_{s}": str(path) for s, path in shapes.items()})

    k = int(cfg.sphere.sample)
    if not 0 <= k < len(eq):
        raise ValueError(f"sphere.sample must lie in [0, {len(eq)}), got {k}")
    t_k = eq.tangents[k : k + 1]
    tau = morse.default_tau(t_k.dtype)
    counts, directions = morse.sphere_map(t_k, int(cfg.sphere.resolution), tau=tau)
    robust, exact = morse.describe(t_k, "max", tau=tau), int(morse.describe(t_k, "max_exact").count[0])
    bits = int(robust.reason[0]) if robust.reason is not None else 0
    why = "+".join(name for bit, name in morse.REASONS.items() if bits & bit) or "margin"
    flag = f", ambiguous ({why})" if bool(robust.ambiguous[0]) else ""
    path = plot_sphere_map(
        counts[0],
        directions,
        out / "sphere_map.png",
        best=robust.direction[0],
        title=f"{scene.name}: sample {k}, τ-count (τ = {float(tau):.0e}); max = {int(robust.count[0])}{flag} "
        f"(raw max_exact = {exact})",
        count_label="τ-count",
    )
    written["sphere_map"] = str(path)
    for name, p in written.items():
        print(f"{name}: {p}")
    hist = {s: torch.bincount(grid_labels[s].count).tolist() for s in strategies}
    print(f"grid class histogram (counts 0, 1, …): {hist}; unconverged grid points: {int(flagged.sum())}")
    return written


main = hydra_entry("classify", run)

if __name__ == "__main__":
    main()
