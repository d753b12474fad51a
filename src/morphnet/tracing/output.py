"""What ``morphnet-trace`` writes: a trace's arrays (every field, labels, margins, the event log), the scene's
hysteresis map over its actuation grid, and the file's root attributes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from morphnet.tracing.hysteresis import HysteresisMap, hysteresis_map
from morphnet.tracing.paths import actuation_grid
from morphnet.tracing.trace import Trace

if TYPE_CHECKING:
    from morphnet.physics.equilibrium import SolverOptions
    from morphnet.physics.scene import Scene
    from morphnet.tracing.trace import TraceOptions

__all__ = [
    "EVENT_KINDS",
    "TRACE_FORMAT",
    "HysteresisConfig",
    "SceneHysteresis",
    "scene_hysteresis",
    "trace_arrays",
    "trace_attrs",
]

TRACE_FORMAT = "morphnet-trace"
EVENT_KINDS = {"1": "fold", "2": "pitchfork", "3": "jump"}
"""``events/kind`` codes of a trace file."""

_FIELDS = (
    "path",
    "theta",
    "positions",
    "tangents",
    "energy",
    "min_eigenvalue",
    "stable",
    "status",
    "jumped",
    "fold_parameter",
    "symmetry_breaking",
    "bifurcation_parameter",
    "substeps",
    "iterations",
)


@dataclass(frozen=True)
class HysteresisConfig:
    """The scene's hysteresis map over a grid of ``nx`` × ``ny`` actuations (field angle × |B|, or the first
    two actuations), each row swept ``turns`` times each way."""

    enabled: bool = True
    nx: int = 73
    ny: int = 16
    turns: int = 2

    def __post_init__(self) -> None:
        if self.nx < 2 or self.ny < 1 or self.turns < 1:
            raise ValueError("hysteresis: need nx >= 2, ny >= 1 and turns >= 1")


@dataclass
class SceneHysteresis:
    """A hysteresis map and its grid axes (for the figure)."""

    map: HysteresisMap
    x: np.ndarray
    y: np.ndarray
    xlabel: str
    ylabel: str

    def arrays(self, strategies: Sequence[str]) -> dict[str, np.ndarray]:
        """The map's arrays under ``hysteresis/``."""
        hm = self.map
        data: dict[str, np.ndarray] = {
            "hysteresis/actuation": hm.actuation.numpy(),
            "hysteresis/x": self.x,
            "hysteresis/y": self.y,
            "hysteresis/multistable": hm.multistable.numpy(),
            "hysteresis/folds": hm.folds.numpy(),
        }
        for s in strategies:
            data[f"hysteresis/counts_up/{s}"] = hm.counts_up[s].numpy().astype(np.int16)
            data[f"hysteresis/counts_down/{s}"] = hm.counts_down[s].numpy().astype(np.int16)
            data[f"hysteresis/coexist/{s}"] = hm.coexist[s].numpy()
        return data

    @property
    def multistable_fraction(self) -> float:
        return float(self.map.multistable.double().mean())


def scene_hysteresis(
    scene: Scene,
    cfg: HysteresisConfig,
    strategies: Sequence[str],
    *,
    options: TraceOptions | None = None,
    solver_options: SolverOptions | None = None,
) -> SceneHysteresis:
    """The scene's hysteresis map over its actuation grid (:func:`~morphnet.tracing.paths.actuation_grid`)."""
    grid, gx, gy, gxl, gyl = actuation_grid(scene, cfg.nx, cfg.ny)
    hm = hysteresis_map(
        scene,
        grid.reshape(cfg.ny, cfg.nx, -1),
        tuple(strategies),
        turns=cfg.turns,
        options=options,
        solver_options=solver_options,
    )
    return SceneHysteresis(hm, gx, gy, gxl, gyl)


def trace_arrays(tr: Trace, strategies: Sequence[str]) -> dict[str, np.ndarray]:
    """Every field of a trace, its labels per strategy and its event log, as numpy arrays."""
    out: dict[str, np.ndarray] = {name: getattr(tr, name).cpu().numpy() for name in _FIELDS}
    for s in strategies:
        res = tr.labels(s)
        out[f"labels/{s}"] = res.count.numpy().astype(np.int16)
        out[f"margins/{s}"] = res.margin.numpy().astype(np.float32)
        out[f"ambiguous/{s}"] = res.ambiguous.numpy()
    ev = tr.events
    for name in ("path", "step", "parameter", "kind", "actuation", "theta_before", "theta_after"):
        out[f"events/{name}"] = getattr(ev, name).cpu().numpy()
    return out


def trace_attrs(scene: Scene, strategies: Sequence[str], config: str) -> dict[str, Any]:
    """Root attributes of a trace file; ``config``: the run's config as YAML text (its ``scene`` mapping is
    the scene a later run reading the file's path is checked against), with the scene's physics identity
    (``scene_hash`` and the readable ``identity``: :mod:`morphnet.morphology.identity`)."""
    from morphnet.morphology.identity import identity_attrs
    from morphnet.physics.identity import scene_identity
    from morphnet.util.version import __version__

    record = identity_attrs({"scene": scene_identity(scene)})
    return {
        "format": TRACE_FORMAT,
        "config": config,
        "scene": scene.name,
        "actuation_names": list(scene.actuation_names),
        "strategies": list(strategies),
        "package_version": __version__,
        "event_kinds": EVENT_KINDS,
        "scene_hash": record["scene_hash"],
        "identity": record["identity"],
    }
