"""The end-to-end main job (``morphnet-pipeline``): generate a dataset, train the surrogate, evaluate it,
draw the scene's morphology, solve inverse targets with warm and cold starts, and write one report.

Each stage composes its own app's config (``conf/generate.yaml``, ``conf/train.yaml``,
``conf/inverse.yaml``) with Hydra's compose API, so it runs what its console script would; the report
lists those commands. Python API::

    from morphnet.pipeline import run
    summary = run(cfg)          # cfg: the composed conf/pipeline.yaml as a mapping
"""

from morphnet.pipeline.config import PipelineConfig
from morphnet.pipeline.runner import STAGES, estimates, run
from morphnet.util.hydra import compose_app

__all__ = ["STAGES", "PipelineConfig", "compose_app", "estimates", "run"]
