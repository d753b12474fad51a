"""``morphnet-inverse``: find actuations whose default-branch equilibrium has the requested critical points.

Examples::

    morphnet-inverse 'targets=[{joint: 10, direction: initial}]'
    morphnet-inverse scene=mag3_spatial 'targets=[{joint: 12, direction: [1, 0, 1]}]' ranker=pool
    morphnet-inverse targets_file=targets.yaml formulation=full

Prints a table, writes ``result.json`` (u*, status, reason, Morse labels, verified shape; strict JSON),
``u_star.npy`` and one PNG per target into the Hydra run directory (``outputs/inverse/<scene>/<time>-<id>``,
unique per run). A run directory that holds another run's results is refused before solving unless
``overwrite=true``, and a second run writing into the same directory meanwhile is refused (``.lock``).
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from morphnet.cli.common import claim_run_dir, hydra_entry, run_dir
from morphnet.physics.config import read_yaml
from morphnet.physics.equilibrium import SolverOptions
from morphnet.physics.scene import Scene
from morphnet.util.files import publish, write_json

if TYPE_CHECKING:
    from morphnet.inverse import InverseOptions, Ranker

__all__ = ["load_targets", "main", "run"]

RESULTS = ("result.json", "u_star.npy")
"""The files a run writes into its directory (besides the figures ``target_*.png``)."""


def load_targets(cfg: DictConfig) -> list[dict[str, Any]]:
    """Targets from ``targets_file`` (YAML/JSON: a list, or a mapping with ``targets``) or ``targets``."""
    if cfg.get("targets_file"):
        path = Path(str(cfg.targets_file))
        if not path.is_file():
            raise ValueError(f"targets_file: {path} does not exist")
        data = json.loads(path.read_text()) if path.suffix == ".json" else read_yaml(path)
        if isinstance(data, dict) and "targets" in data:
            data = data["targets"]
    else:
        data = OmegaConf.to_container(cfg.targets, resolve=True) if cfg.targets is not None else []
    if isinstance(data, dict):
        data = [data]
    if not isinstance(data, list) or not data or not all(isinstance(t, dict) for t in data):
        raise ValueError("targets: give a non-empty list of mappings, e.g. 'targets=[{joint: 10}]'")
    return data


def _options(cfg: DictConfig) -> InverseOptions:
    from morphnet.inverse import InverseOptions

    data = OmegaConf.to_container(cfg.options, resolve=True) if cfg.get("options") is not None else {}
    assert isinstance(data, dict)
    return InverseOptions.from_mapping(data)


def _ranker(cfg: DictConfig, scene: Scene, solver: SolverOptions) -> Ranker | None:
    kind = str(cfg.ranker)
    if kind == "none":
        return None
    if kind == "pool":
        from morphnet.inverse import PoolRanker

        pr = cfg.pool_ranker
        return PoolRanker(scene, n=int(pr.n), kind=str(pr.kind), seed=int(pr.seed), options=solver)
    if kind == "surrogate":
        if not cfg.get("ckpt"):
            raise ValueError("ranker=surrogate needs ckpt=PATH")
        from morphnet.learning.surrogate import Surrogate

        sur = Surrogate.load(str(cfg.ckpt), scene=scene)
        sur.require_static("ranker=surrogate")  # it ranks static equilibria
        return sur
    raise ValueError(f"ranker must be none, pool or surrogate, got {kind!r}")


def run(cfg: DictConfig) -> dict[str, Any]:
    """Solve the configured targets; returns the summary (and writes files when asked)."""
    out = run_dir()
    with contextlib.ExitStack() as stack:
        if cfg.save or cfg.plot:  # refused before solving; held until the files are written
            names = [*(RESULTS if cfg.save else ()), *(["target_*.png"] if cfg.plot else [])]
            stack.enter_context(claim_run_dir(out, names, cfg.get("overwrite", False)))
        return _run(cfg, out)


def _run(cfg: DictConfig, out: Path) -> dict[str, Any]:
    from morphnet import inverse

    torch.set_num_threads(max(1, int(cfg.threads)))
    scene = Scene.from_config(cfg.scene)
    solver = SolverOptions.from_mapping(cfg.solver)
    options = _options(cfg)
    targets = [inverse.Target.from_mapping(t, f"targets[{i}]") for i, t in enumerate(load_targets(cfg))]
    ranker = _ranker(cfg, scene, solver)
    print(
        f"{scene}\n{len(targets)} target(s), formulation={cfg.formulation}, ranker={cfg.ranker}", flush=True
    )
    start = time.perf_counter()
    result = inverse.solve(
        scene, targets, ranker, formulation=str(cfg.formulation), options=options, solver_options=solver
    )
    wall = time.perf_counter() - start
    print(result.table())
    for i, reason in enumerate(result.reasons):
        if not bool(result.success[i]):
            print(f"  {targets[i].describe()}: {reason}")
    summary = result.summary()
    summary["wall_s"] = wall
    print(f"verified {int(result.success.sum())}/{len(result)} in {wall:.2f} s", flush=True)
    if cfg.save:
        rows = result.rows()
        for i, row in enumerate(rows):
            row["theta"] = result.equilibrium.theta[i].reshape(-1).tolist()
            row["positions_m"] = result.equilibrium.positions[i].tolist()
        payload = {
            "scene": scene.name,
            "actuation_names": list(scene.actuation_names),
            "formulation": str(cfg.formulation),
            "ranker": str(cfg.ranker),
            "summary": summary,
            "results": rows,
        }
        write_json(out / "result.json", payload, indent=2, overwrite=True, lock=False)  # under the lock
        with publish(out / "u_star.npy", overwrite=True, lock=False) as tmp, tmp.open("wb") as fh:
            np.save(fh, result.u.numpy())
        print(f"saved {out / 'result.json'}")
    if cfg.plot:
        from morphnet.viz.inverse import plot_result

        out.mkdir(parents=True, exist_ok=True)
        for i in range(len(result)):
            path = plot_result(result, i, out / f"target_{i:03d}.png", scene.name)
        print(f"figures: {out}/target_*.png")
        del path
    return summary


main = hydra_entry("inverse", run)

if __name__ == "__main__":
    main()
