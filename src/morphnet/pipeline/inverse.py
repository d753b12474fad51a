"""Stage 5: morphology control — random feasible targets solved with surrogate warm starts and with
cold starts (``morphnet.inverse.solve``, options composed from ``conf/inverse.yaml``)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from omegaconf import OmegaConf

from morphnet import inverse
from morphnet.bench.report import SuiteReport, markdown_table, save_figure
from morphnet.physics.equilibrium import SolverOptions
from morphnet.pipeline.context import Context
from morphnet.util.hydra import compose_app

__all__ = ["run"]


def _options(cfg: Any) -> inverse.InverseOptions:
    data = OmegaConf.to_container(cfg.options, resolve=True) if cfg.get("options") is not None else {}
    assert isinstance(data, dict)
    return inverse.InverseOptions.from_mapping(data)


def _target_mapping(t: inverse.Target) -> dict[str, Any]:
    out = {k: v for k, v in dataclasses.asdict(t).items() if v is not None}
    if not isinstance(out.get("direction"), str):
        out["direction"] = [float(x) for x in np.asarray(out["direction"]).reshape(-1)]
    if "joint" in out and not isinstance(out["joint"], int):
        out["joint"] = [int(j) for j in out["joint"]]
    return out


def _plot_iterations(cold: Any, warm: Any, path: Path) -> Path:

    import matplotlib.pyplot as plt

    n = len(cold)
    x = np.arange(n)
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 0.35 * n + 3), 3.6))
    for ax, key, label in (
        (axes[0], "iterations", "optimiser iterations"),
        (axes[1], "solves", "equilibrium solves"),
    ):
        for off, res, name, col in ((-0.2, cold, "cold", "tab:gray"), (0.2, warm, "warm", "tab:blue")):
            vals = getattr(res, key).numpy()
            ok = res.success.numpy()
            ax.bar(x + off, vals, 0.4, color=col, label=name, alpha=1.0)
            if (~ok).any():
                ax.plot(x[~ok] + off, vals[~ok], "x", color="tab:red", ms=7)
        ax.set_xlabel("target")
        ax.set_ylabel(label)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("inverse targets: cold vs surrogate warm starts (× = not verified)", fontsize=10)
    return save_figure(fig, path, dpi=110)


def run(ctx: Context) -> SuiteReport:
    """Solve ``n_targets`` random feasible targets cold and warm; figures of the warm results."""
    from morphnet.viz.inverse import plot_result

    c = ctx.cfg
    scene = ctx.scene
    solver = SolverOptions.from_mapping(ctx.solver_cfg)
    t0 = time.perf_counter()
    targets, _ = inverse.random_targets(
        scene, c.n_targets, seed=c.target_seed, direction=c.target_direction, options=solver
    )
    gen_time = time.perf_counter() - t0
    inv_dir = ctx.out / "inverse"
    inv_dir.mkdir(parents=True, exist_ok=True)
    targets_file = inv_dir / "targets.yaml"
    targets_file.write_text(
        yaml.safe_dump({"targets": [_target_mapping(t) for t in targets]}, sort_keys=False)
    )
    icfg = compose_app("inverse", [*ctx.overrides, f"targets_file={targets_file}", *c.inverse_overrides])
    options = _options(icfg)
    formulation = str(icfg.formulation)
    sur_path = ctx.state["surrogate_path"]
    results, rows = {}, []
    for method, ranker in (("cold", None), ("warm", ctx.state["surrogate"])):
        start = time.perf_counter()
        res = inverse.solve(
            scene, targets, ranker, formulation=formulation, options=options, solver_options=solver
        )
        wall = time.perf_counter() - start
        results[method] = (res, wall)
        ok = res.success
        rows.append(
            [
                method,
                f"{int(ok.sum())}/{len(res)}",
                f"{wall:.2f}",
                f"{wall / len(res):.3f}",
                int(res.iterations.sum()),
                int(res.solves.sum()),
                f"{float(np.median(res.local_margin[ok].numpy())):.4f}" if bool(ok.any()) else "—",
            ]
        )
        ctx.say(f"{method}: verified {int(ok.sum())}/{len(res)} in {wall:.2f} s")
        base = [*ctx.overrides, f"targets_file={targets_file}", *c.inverse_overrides]
        extra = ["ranker=none"] if ranker is None else ["ranker=surrogate", f"ckpt={sur_path}"]
        ctx.command(
            f"inverse ({method})", "morphnet-inverse", [*base, *extra, f"hydra.run.dir={inv_dir / method}"]
        )
    cold, warm = results["cold"][0], results["warm"][0]
    per_target: list[list[Any]] = []
    for i, t in enumerate(targets):
        cells: list[Any] = [t.describe()]
        for res in (cold, warm):
            status = inverse.InverseStatus(int(res.status[i])).name.lower()
            cells += [status, int(res.iterations[i])]
        per_target.append(cells)
    figures = [_plot_iterations(cold, warm, ctx.fig_dir / "inverse_iterations.png")]
    for i in range(min(c.n_inverse_figures, len(warm))):
        figures.append(plot_result(warm, i, ctx.fig_dir / f"inverse_target_{i:02d}.png", scene.name))
    commands = "\n".join(cmd for stage, cmd in ctx.commands if stage.startswith("inverse"))
    md = "\n\n".join(
        [
            f"{len(targets)} random feasible targets (a critical joint along a {c.target_direction} "
            f"direction, drawn from random admissible actuations in {gen_time:.1f} s; the witnesses are not "
            f"given to the solver), `{formulation}` formulation, {options.n_starts} starts per target, "
            "every success verified by an independent default-rule solve. Warm starts are ranked by the "
            "trained surrogate.",
            markdown_table(
                ["starts", "verified", "wall (s)", "s/target", "iterations", "solves", "median margin (rad)"],
                rows,
            ),
            markdown_table(["target", "cold", "iters", "warm", "iters"], per_target),
            f"Targets: `{targets_file}`. Commands:\n\n```bash\n{commands}\n```",
        ]
    )
    data: dict[str, Any] = {
        "n_targets": len(targets),
        "formulation": formulation,
        "targets_file": str(targets_file),
    }
    for method, (res, wall) in results.items():
        data[method] = {**res.summary(), "wall_s": wall, "rows": res.rows()}
    return SuiteReport("inverse", md, figures=figures, data=data)
