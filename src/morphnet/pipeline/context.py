"""What the pipeline's stages share: the run's config, scene, output folder, echo and hand-over state."""

from __future__ import annotations

import shlex
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from morphnet.physics.scene import Scene
from morphnet.pipeline.cluster import SlurmSettings
from morphnet.pipeline.config import PipelineConfig

__all__ = ["Context"]


@dataclass
class Context:
    """State of one pipeline run.

    Attributes:
        cfg: the sizes (``pipeline`` group).
        scene_cfg, solver_cfg: the resolved ``scene`` and ``solver`` mappings.
        scene: the scene built from ``scene_cfg``.
        out: the report folder (data, training run, figures, report.md, report.json).
        overrides: the ``scene``/``solver`` overrides every stage command starts with
            (``["scene=mag3_planar", ...]``), so that each stage's own command rebuilds the same scene.
        threads: torch intra-op threads of every stage.
        progress: progress bars of generation and training.
        echo: where progress lines go.
        slurm: the Slurm settings with ``launcher=slurm`` (the stages run as Slurm jobs), else None.
        state: hand-over between stages (``train_path``, ``test_path``, ``surrogate_path``, ...).
        commands: the equivalent stand-alone command of each stage, in run order.
    """

    cfg: PipelineConfig
    scene_cfg: dict[str, Any]
    solver_cfg: dict[str, Any]
    scene: Scene
    out: Path
    overrides: list[str]
    threads: int | None = 1
    progress: bool = True
    echo: Callable[[str], None] = print
    slurm: SlurmSettings | None = None
    state: dict[str, Any] = field(default_factory=dict)
    commands: list[tuple[str, str]] = field(default_factory=list)

    @property
    def fig_dir(self) -> Path:
        """Figures go next to report.md (``<out>/figures``)."""
        path = self.out / "figures"
        path.mkdir(parents=True, exist_ok=True)
        return path

    def command(self, stage: str, app: str, args: Sequence[str]) -> str:
        """Record and return the shell command ``app args…`` that runs ``stage`` on its own."""
        line = " ".join([app, *(shlex.quote(str(a)) for a in args)])
        self.commands.append((stage, line))
        return line

    def say(self, line: str) -> None:
        """An indented progress line."""
        self.echo("    " + line.replace("\n", "\n    "))
