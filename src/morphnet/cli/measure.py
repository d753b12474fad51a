"""``morphnet-measure``: Morse labels and the fitted state of measured centreline points.

Examples::

    morphnet-measure input=points.csv noise=2.5e-4                       # mag3_planar, σ = 0.25 mm
    morphnet-measure scene=tdcr_2seg input=shapes.npy noise=1e-3 fit.tip_force=true
    morphnet-measure input=scan.h5 noise=5e-4 'strategies=[initial]' plot_index=3
    morphnet-measure input=raw.csv noise=5e-4 'columns=[curve, z, y, x]'   # a CSV without a header

Input (metres, base frame: base at the origin, undeformed robot along +z; points ordered proximal to
distal), read by meaning (:func:`morphnet.morphology.measurements.read_points`): ``.csv`` with a header
naming the columns ``x, y, z`` (any order) and optionally ``curve`` (several curves, any lengths), or
``columns=[…]`` naming the columns of a file without a header; ``.npy`` of shape ``(K, 3)`` or ``(B, K,
3)``; ``.h5`` with a dataset ``points`` (``(K, 3)`` or ``(B, K, 3)``) and optionally a bool ``mask`` of the
valid points. Points beyond the robot's reach and fits with χ²/dof ≫ 1 are reported as warnings naming the
likely cause (units, frame, column order); a curve needs one point more than the fitted parameters.

Writes into the Hydra run directory: ``measure.json`` (per curve: persistence-filtered labels of the points,
labels of the fitted shape, the fitted actuation with standard deviations, χ², tip position),
``measure.h5`` (every array) and ``measure.png`` (points, fitted shape and critical points of one curve).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig

from morphnet import sensing
from morphnet.cli.common import hydra_entry, run_dir
from morphnet.data.arrays import save_arrays
from morphnet.morphology import points as morse_points
from morphnet.morphology.measurements import read_points
from morphnet.physics.scene import Scene
from morphnet.sensing import MEASURE_FORMAT, PointLabellerConfig
from morphnet.util.files import check_output, locked_dir, publish, write_text
from morphnet.util.hydra import plain_config
from morphnet.util.options import check_choices, from_mapping

__all__ = ["MEASURE_FORMAT", "MeasureApp", "PointLabellerConfig", "main", "read_points", "run"]


@dataclass(frozen=True)
class MeasureApp:
    """The resolved ``morphnet-measure`` config (``conf/measure.yaml``)."""

    scene: str | dict[str, Any]
    input: str
    noise: float
    strategies: tuple[str, ...] = ("initial", "distal", "max")
    labeller: PointLabellerConfig = field(default_factory=PointLabellerConfig)
    fit: sensing.FitOptions = field(default_factory=sensing.FitOptions)
    columns: tuple[str, ...] | None = None
    plot: bool = True
    plot_index: int = 0
    out: str = "measure"
    overwrite: bool = False
    threads: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise) and self.noise > 0):
            raise ValueError(f"noise must be a positive standard deviation in metres, got {self.noise!r}")
        check_choices(self.strategies, morse_points.POINT_STRATEGIES, "strategies", "strategy")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")


def run(cfg: DictConfig) -> dict[str, Any]:
    """Label and fit the input's curves, write the outputs; returns a summary."""
    app = from_mapping(MeasureApp, plain_config(cfg, "input=points.csv noise=2.5e-4"), "")
    torch.set_num_threads(app.threads)
    scene = Scene.from_config(app.scene)
    points, mask = read_points(app.input, columns=app.columns)
    if not 0 <= app.plot_index < len(points):
        raise ValueError(f"plot_index must lie in [0, {len(points)}), got {app.plot_index}")
    out = run_dir()
    targets = [out / f"{app.out}{suffix}" for suffix in (".json", ".h5")]
    for target in targets:  # not the input; before any work
        check_output(target, inputs=[app.input], overwrite=app.overwrite, what="out")
    with locked_dir(out, what="run directory"):  # a second measure writing into it is refused
        return _measure(app, scene, points, mask, out, targets)


def _measure(
    app: MeasureApp, scene: Scene, points: np.ndarray, mask: np.ndarray, out: Path, targets: list[Path]
) -> dict[str, Any]:
    print(
        f"{scene}\n{len(points)} curve(s) of up to {points.shape[1]} points, σ = {app.noise:.3g} m",
        flush=True,
    )
    result = sensing.measure(
        scene, points, app.noise, mask=mask, strategies=app.strategies, labeller=app.labeller, options=app.fit
    )
    records = result.records()
    document = json.dumps(result.document(scene, records), indent=1)
    write_text(targets[0], document, overwrite=app.overwrite, inputs=[app.input], lock=False)
    with publish(targets[1], overwrite=app.overwrite, inputs=[app.input], lock=False) as tmp:
        save_arrays(tmp, result.arrays(), result.attrs(scene))
    print(result.table(records, app.out), flush=True)
    for line in result.warnings:
        print(f"warning: {line}", flush=True)
    print(
        f"labelled in {result.label_seconds:.2f} s, fitted in {result.fit_seconds:.2f} s; "
        f"wrote {out / (app.out + '.json')}",
        flush=True,
    )
    summary: dict[str, Any] = result.summary()
    if result.warnings:
        summary["warnings"] = list(result.warnings)
    if app.plot:
        from morphnet.viz.sensing import plot_measurement

        k, first = app.plot_index, app.strategies[0]
        rec = records[k]["labels"][first]
        res = result.fit
        path = plot_measurement(
            np.where(mask[k][:, None], points[k], np.nan),
            res.equilibrium.positions[k],
            out / f"{app.out}.png",
            point_critical=result.labels[first].critical[k],
            fitted_critical=res.labels[first].critical[k],
            sigma=app.noise,
            planar=scene.planar,
            title=f"{scene.name}: curve {k}, {first}: points {rec['points']['class']}, "
            f"fit {rec['fitted']['class']}",
        )
        print(f"figure: {path}")
        summary["figure"] = str(path)
    return summary


main = hydra_entry("measure", run)

if __name__ == "__main__":
    main()
