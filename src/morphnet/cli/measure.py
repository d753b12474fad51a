"""``morphnet-measure``: Morse labels and the fitted state of measured centreline points.

Examples::

    morphnet-measure input=points.csv noise=2.5e-4                       # mag3_planar, σ = 0.25 mm
    morphnet-measure scene=tdcr_2seg input=shapes.npy noise=1e-3 fit.tip_force=true
    morphnet-measure input=scan.h5 noise=5e-4 'strategies=[initial]' plot_index=3

Input (metres, base frame: base at the origin, undeformed robot along +z; points ordered proximal to
distal): ``.npy`` of shape ``(K, 3)`` or ``(B, K, 3)``; ``.csv`` with columns ``x, y, z`` (one curve) or
``curve, x, y, z`` (several, any lengths), an optional header line; ``.h5`` with a dataset ``points``
(``(K, 3)`` or ``(B, K, 3)``) and optionally a bool ``mask`` of the valid points.

Writes into the Hydra run directory: ``measure.json`` (per curve: persistence-filtered labels of the points,
labels of the fitted shape, the fitted actuation with standard deviations, χ², tip position),
``measure.h5`` (every array) and ``measure.png`` (points, fitted shape and critical points of one curve).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig

from morphnet import sensing
from morphnet.cli.common import hydra_entry
from morphnet.morphology import morse
from morphnet.morphology import points as morse_points
from morphnet.morphology.points import FACTOR, TOL, WINDOW
from morphnet.physics.scene import Scene
from morphnet.util.hydra import plain_config
from morphnet.util.options import check_choices, from_mapping

__all__ = ["MeasureApp", "PointLabellerConfig", "main", "read_points", "run"]

MEASURE_FORMAT = "morphnet-measure"


@dataclass(frozen=True)
class PointLabellerConfig:
    """``labeller``: knobs of :func:`morphnet.morphology.points.describe_points` (persistence threshold
    ``factor`` and
    ambiguity ``tol`` in noise scales, tangent ``window`` in noise scales, ``max`` search depth)."""

    factor: float = FACTOR
    tol: float = TOL
    window: float = WINDOW
    max_level: int = 7
    max_cells: int = 1024


@dataclass(frozen=True)
class MeasureApp:
    """The resolved ``morphnet-measure`` config (``conf/measure.yaml``)."""

    scene: str | dict[str, Any]
    input: str
    noise: float
    strategies: tuple[str, ...] = ("initial", "distal", "max")
    labeller: PointLabellerConfig = field(default_factory=PointLabellerConfig)
    fit: sensing.FitOptions = field(default_factory=sensing.FitOptions)
    plot: bool = True
    plot_index: int = 0
    out: str = "measure"
    threads: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise) and self.noise > 0):
            raise ValueError(f"noise must be a positive standard deviation in metres, got {self.noise!r}")
        check_choices(self.strategies, morse_points.POINT_STRATEGIES, "strategies", "strategy")
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {self.threads}")


# ------------------------------------------------------------------------------------------- input
def _csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    text = path.read_text().splitlines()
    rows = [r for r in text if r.strip()]
    try:
        float(rows[0].split(",")[0])
        skip = 0
    except (ValueError, IndexError):
        skip = 1  # a header line
    data = np.loadtxt(path, delimiter=",", ndmin=2, skiprows=skip)
    if data.shape[1] == 3:
        return data[None], np.ones((1, len(data)), dtype=bool)
    if data.shape[1] != 4:
        raise ValueError(
            f"input: {path.name} needs 3 columns (x, y, z) or 4 (curve, x, y, z), got {data.shape[1]}"
        )
    ids, first = np.unique(data[:, 0], return_index=True)
    ids = ids[np.argsort(first)]
    curves = [data[data[:, 0] == i, 1:] for i in ids]
    k = max(len(c) for c in curves)
    points = np.full((len(curves), k, 3), np.nan)
    mask = np.zeros((len(curves), k), dtype=bool)
    for b, c in enumerate(curves):
        points[b, : len(c)] = c
        mask[b, : len(c)] = True
    return points, mask


def read_points(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(B, K, 3)`` and the mask of valid points ``(B, K)`` of an input file (see the module
    docstring); a non-finite valid point is a ``ValueError`` naming the curve and the point."""
    path = Path(name)
    if not path.is_file():
        raise ValueError(f"input: {path} does not exist")
    mask: np.ndarray | None = None
    if path.suffix == ".npy":
        points = np.load(path, allow_pickle=False)
    elif path.suffix == ".csv":
        points, mask = _csv(path)
    elif path.suffix in (".h5", ".hdf5"):
        import h5py

        with h5py.File(path, "r") as f:
            if "points" not in f:
                raise ValueError(f"input: {path.name} has no 'points' dataset")
            points = np.asarray(f["points"])
            mask = np.asarray(f["mask"]).astype(bool) if "mask" in f else None
    else:
        raise ValueError(f"input: unknown suffix {path.suffix!r} (.csv, .npy, .h5)")
    points = np.asarray(points, dtype=float)
    if points.ndim == 2:
        points = points[None]
        mask = None if mask is None else mask.reshape(1, -1)
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"input: points must have shape (K, 3) or (B, K, 3), got {points.shape}")
    if mask is None:
        mask = np.ones(points.shape[:2], dtype=bool)
    if mask.shape != points.shape[:2]:
        raise ValueError(f"input: mask shape {mask.shape} does not match the points {points.shape[:2]}")
    bad = mask & ~np.isfinite(points).all(-1)
    if bad.any():
        b, k = np.argwhere(bad)[0]
        raise ValueError(f"input: point {k} of curve {b} is not finite")
    return points, mask


# ------------------------------------------------------------------------------------------ output
def _finite(x: float | torch.Tensor) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def _records(
    labels: dict[str, morse_points.PointsResult], res: sensing.FitResult, strategies: tuple[str, ...]
) -> list[dict[str, Any]]:
    """One JSON record per curve (``null``: unbounded, e.g. the std of an unidentifiable actuation)."""
    tip_std = torch.diagonal(res.tip_covariance, dim1=1, dim2=2).clamp_min(0).sqrt()
    out = []
    for b in range(len(res)):
        lab = {}
        for s in strategies:
            p, f = labels[s], res.labels[s]
            arcs = p.critical_arclengths()[b]
            lab[s] = {
                "points": {
                    "count": int(p.count[b]),
                    "class": morse.class_name(int(p.count[b]), s),
                    "ambiguous": bool(p.ambiguous[b]),
                    "margin_sigma": _finite(p.margin[b]),
                    "upper": int(p.upper[b]),
                    "exact": bool(p.exact[b]),
                    "critical_arclength_m": [float(a) for a in arcs[torch.isfinite(arcs)]],
                },
                "fitted": {
                    "count": int(f.count[b]),
                    "class": morse.class_name(int(f.count[b]), s),
                    "ambiguous": bool(f.ambiguous[b]),
                },
            }
        out.append(
            {
                "curve": b,
                "labels": lab,
                "fit": {
                    "params": {n: float(res.params[b, i]) for i, n in enumerate(res.names)},
                    "std": {n: _finite(res.std[b, i]) for i, n in enumerate(res.names)},
                    "identifiable": bool(res.identifiable[b]),
                    "at_bound": bool(res.at_bound[b]),
                    "status": sensing.FitStatus(int(res.status[b])).name.lower(),
                    "chi2": float(res.chi2[b]),
                    "dof": int(res.dof[b]),
                    "p_value": float(res.p_value[b]),
                    "rms_m": float(res.rms[b]),
                    "tip_m": res.tip[b].tolist(),
                    "tip_std_m": tip_std[b].tolist(),
                },
            }
        )
    return out


def _arrays(labels: dict[str, morse_points.PointsResult], res: sensing.FitResult) -> dict[str, np.ndarray]:
    data: dict[str, np.ndarray] = {
        "params": res.params.numpy(),
        "std": res.std.numpy(),
        "covariance": res.covariance.numpy(),
        "chi2": res.chi2.numpy(),
        "dof": res.dof.numpy(),
        "p_value": res.p_value.numpy(),
        "status": res.status.numpy().astype(np.uint8),
        "tip": res.tip.numpy(),
        "tip_covariance": res.tip_covariance.numpy(),
        "theta": res.equilibrium.theta.numpy(),
        "positions": res.equilibrium.positions.numpy(),
        "arclength": res.arclength.numpy(),
    }
    for s, p in labels.items():
        data[f"points/labels/{s}"] = p.count.numpy().astype(np.int16)
        data[f"points/margins/{s}"] = p.margin.numpy()
        data[f"points/ambiguous/{s}"] = p.ambiguous.numpy()
        data[f"points/critical/{s}"] = p.critical.numpy()
        data[f"points/upper/{s}"] = p.upper.numpy().astype(np.int16)
        data[f"fitted/labels/{s}"] = res.labels[s].count.numpy().astype(np.int16)
    return data


def _table(records: list[dict[str, Any]], strategies: tuple[str, ...], stem: str) -> str:
    """Up to ten curves: class of the points / of the fit per strategy, fitted parameters ± 1σ, χ²/dof."""
    lines = [f"{'curve':>5}  " + "  ".join(f"{s + ' pts/fit':>14}" for s in strategies) + "  fitted (±1σ)"]
    for r in records[:10]:
        classes = []
        for s in strategies:
            pts, fit = r["labels"][s]["points"], r["labels"][s]["fitted"]
            classes.append(f"{pts['class'] + ('?' if pts['ambiguous'] else ''):>7}/{fit['class']:<6}")
        std = r["fit"]["std"]
        fitted = ", ".join(
            f"{n}={v:.4g}±" + (f"{std[n]:.2g}" if std[n] is not None else "∞")
            for n, v in r["fit"]["params"].items()
        )
        chi2 = r["fit"]["chi2"] / max(r["fit"]["dof"], 1)
        lines.append(f"{r['curve']:>5}  {'  '.join(classes)}  {fitted}  χ²/dof={chi2:.2f}")
    if len(records) > 10:
        lines.append(f"… {len(records) - 10} more in {stem}.json")
    return "\n".join(lines) + "\n('?': ambiguous persistence label of the points)"


# ------------------------------------------------------------------------------------------ app
def run(cfg: DictConfig) -> dict[str, Any]:
    """Label and fit the input's curves, write the outputs; returns a summary."""
    from hydra.core.hydra_config import HydraConfig

    app = from_mapping(MeasureApp, plain_config(cfg, "input=points.csv noise=2.5e-4"), "")
    torch.set_num_threads(app.threads)
    scene = Scene.from_config(app.scene)
    points, mask = read_points(app.input)
    if not 0 <= app.plot_index < len(points):
        raise ValueError(f"plot_index must lie in [0, {len(points)}), got {app.plot_index}")
    q = torch.as_tensor(np.where(mask[..., None], points, 0.0))
    m = torch.as_tensor(mask)
    out = Path(HydraConfig.get().runtime.output_dir) if HydraConfig.initialized() else Path.cwd()
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"{scene}\n{len(points)} curve(s) of up to {points.shape[1]} points, σ = {app.noise:.3g} m",
        flush=True,
    )
    lab = app.labeller
    start = time.perf_counter()
    labels = {
        s: morse_points.describe_points(
            q, s, noise=app.noise, mask=m, factor=lab.factor, tol=lab.tol, window=lab.window,
            max_level=lab.max_level, max_cells=lab.max_cells,
        )
        for s in app.strategies
    }  # fmt: skip
    label_s = time.perf_counter() - start
    start = time.perf_counter()
    res = sensing.fit(scene, q, app.noise, mask=m, options=app.fit, strategies=app.strategies)
    fit_s = time.perf_counter() - start
    records = _records(labels, res, app.strategies)
    from morphnet.util.version import __version__

    (out / f"{app.out}.json").write_text(
        json.dumps(
            {"format": MEASURE_FORMAT, "scene": scene.name, "noise_m": app.noise, "curves": records}, indent=1
        )
    )
    from morphnet.cli.trace import save

    attrs = {
        "format": MEASURE_FORMAT,
        "scene": scene.name,
        "names": list(res.names),
        "strategies": list(app.strategies),
        "package_version": __version__,
    }
    save(out / f"{app.out}.h5", _arrays(labels, res), attrs)
    print(_table(records, app.strategies, app.out), flush=True)
    print(
        f"labelled in {label_s:.2f} s, fitted in {fit_s:.2f} s; wrote {out / (app.out + '.json')}", flush=True
    )
    summary: dict[str, Any] = {
        "curves": len(records),
        "fit_seconds": fit_s,
        "label_seconds": label_s,
        "converged_rate": float(res.converged.double().mean()),
        "median_chi2_per_dof": float((res.chi2 / res.dof.clamp_min(1)).median()),
    }
    if app.plot:
        from morphnet.viz.sensing import plot_measurement

        k, first = app.plot_index, app.strategies[0]
        rec = records[k]["labels"][first]
        path = plot_measurement(
            np.where(mask[k][:, None], points[k], np.nan),
            res.equilibrium.positions[k],
            out / f"{app.out}.png",
            point_critical=labels[first].critical[k],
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
