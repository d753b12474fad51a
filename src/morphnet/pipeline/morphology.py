"""Stage 4: the scene's morphology — shapes coloured by Morse class and class maps over field angle ×
|B| (exact, as ``morphnet-classify`` draws them), next to the surrogate's class map on the same grid."""

from __future__ import annotations

import torch

from morphnet.bench.report import SuiteReport, markdown_table
from morphnet.morphology import morse
from morphnet.morphology.certify import label_equilibria
from morphnet.physics.equilibrium import SolverOptions
from morphnet.pipeline.context import Context

__all__ = ["run"]


def run(ctx: Context) -> SuiteReport:
    """Solve and label a grid and random samples exactly; predict the grid with the surrogate."""
    from morphnet.tracing.paths import actuation_grid
    from morphnet.viz.shapes import class_names, plot_class_map, random_shapes

    c = ctx.cfg
    sur = ctx.state["surrogate"]
    scene = ctx.scene
    strategies = list(sur.strategies)
    lab = sur.metadata.get("labeller") or {}
    kwargs = {k: lab[k] for k in ("tol", "n_directions", "tau") if k in lab}
    options = SolverOptions.from_mapping(ctx.solver_cfg)
    fig = ctx.fig_dir
    figures = []

    u, x, y, xlabel, ylabel = actuation_grid(scene, c.grid_nx, c.grid_ny)
    eq = scene.solve(u, options=options)
    labels, _ = label_equilibria(scene, eq, strategies, options=options, **kwargs)
    pred = sur.predict(u)
    flagged = (~eq.converged).reshape(len(y), len(x)).numpy()
    ok = eq.converged.numpy()
    rows, agreement = [], {}
    for s in strategies:
        exact = labels[s].count
        guess = pred.classes[s]
        agreement[s] = float((exact.numpy() == guess.numpy())[ok].mean()) if ok.any() else float("nan")
        names = class_names(s, torch.cat([exact, guess]))
        for kind, counts in (("exact", exact), ("surrogate", guess)):
            figures.append(
                plot_class_map(
                    x,
                    y,
                    counts.reshape(len(y), len(x)),
                    fig / f"class_map_{s}_{kind}.png",
                    xlabel=xlabel,
                    ylabel=ylabel,
                    names=names,
                    flagged=flagged,
                    title=f"{scene.name}: {s} ({kind})",
                )
            )
        hist = torch.bincount(exact[torch.from_numpy(ok)], minlength=1).tolist()
        rows.append(
            [
                s,
                ", ".join(f"{morse.class_name(k, s)} {n}" for k, n in enumerate(hist) if n),
                f"{agreement[s]:.3%}",
            ]
        )
        ctx.say(f"{s:>8}: surrogate agrees with the exact class map on {agreement[s]:.3%} of the grid")

    _, shapes = random_shapes(
        scene,
        c.n_shapes,
        c.target_seed + 1,
        strategies,
        fig,
        lambda s: f"{scene.name}: {c.n_shapes} random equilibria by {s} class (dots: critical joints)",
        options,
        **kwargs,
    )
    figures.extend(shapes.values())
    args = [*ctx.overrides, f"grid.nx={c.grid_nx}", f"grid.ny={c.grid_ny}", f"n_shapes={c.n_shapes}"]
    ctx.command("morphology", "morphnet-classify", args)
    md = "\n\n".join(
        [
            f"Class maps over a {c.grid_nx} × {c.grid_ny} grid ({xlabel} × {ylabel}), solved and labelled "
            f"exactly and predicted by the surrogate (unconverged grid points hatched: "
            f"{int(flagged.sum())}); shapes of {c.n_shapes} random actuations coloured by class.",
            markdown_table(["strategy", "exact grid classes", "surrogate agreement on the grid"], rows),
            f"Command (exact maps, shapes and a sphere map):\n\n```bash\n{ctx.commands[-1][1]}\n```",
        ]
    )
    data = {
        "grid": [c.grid_nx, c.grid_ny],
        "grid_agreement": agreement,
        "grid_unconverged": int(flagged.sum()),
        "n_shapes": c.n_shapes,
    }
    return SuiteReport("morphology", md, figures=figures, data=data)
