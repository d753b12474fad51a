"""``morphnet-pipeline``: the main job — dataset, surrogate, evaluation, morphology figures and inverse
targets on one scene, written into one report folder.

Examples::

    morphnet-pipeline                       # default scene (mag3_planar), ≤ 15 min on 2 cores
    morphnet-pipeline pipeline=quick        # small sizes, ≤ 2 min
    morphnet-pipeline out=runs/p1           # a fixed folder: re-running reuses its data (and training)
    morphnet-pipeline pipeline.n_train=400000 pipeline.epochs=30 threads=2

Writes ``report.md``, ``report.json`` and ``figures/*.png`` into ``out`` (default
``outputs/pipeline/<scene>/<time>-<id>``, ``<id>`` a random token per run), with the data in ``out/data``
and the training run in ``out/train``.
See ``conf/pipeline.yaml`` and ``conf/pipeline/*.yaml``; :mod:`morphnet.pipeline` does the work.
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig

from morphnet.cli.common import hydra_entry
from morphnet.util.hydra import plain_config

__all__ = ["main", "run", "stage_overrides"]


def stage_overrides(task_overrides: list[str], scene_name: str) -> list[str]:
    """The ``scene``/``solver`` overrides of a pipeline command line, which every stage command repeats
    (``scene=<name>`` first)."""
    keep = []
    choice = f"scene={scene_name}"
    for o in task_overrides:
        key = o.lstrip("+~").split("=", 1)[0]
        if key == "scene":
            choice = o.lstrip("+")
        elif key.startswith(("scene.", "solver")):
            keep.append(o)
    return [choice, *keep]


def run(cfg: DictConfig) -> dict[str, Any]:
    """Run the pipeline on the composed config (a ``ValueError`` names any missing or unknown key)."""
    from hydra.core.hydra_config import HydraConfig

    from morphnet.pipeline import run as run_pipeline

    plain = plain_config(cfg)
    task = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    return run_pipeline(plain, overrides=stage_overrides(task, str(plain["scene"]["name"])))


main = hydra_entry("pipeline", run)

if __name__ == "__main__":
    main()
