"""Certified labels against continuum references: how many labels are certified, whether any certified label
is wrong, what the certificate costs, and how the estimated tangent errors compare with the true ones.

Per shipped scene, random actuations from the dataset sampler (``field``) are solved at the scene's N by
the default rule, labelled (``initial``, ``distal``, ``max``) and certified
(:func:`morphnet.morphology.certify.certify`)
in blocks, each timed (one process, the configured threads). The reference labels come from
:func:`morphnet.bench.prb._scene_reference` (exact chains of arcs for point magnets in a plane, the
Kirchhoff rod's helices for tendons alone) or, where no closed form exists, from the same PRB with
``converged_n`` joints solved by its own default rule (``reference: scene``, independent of the sample's
branch); ``reference: warm`` warm-starts that PRB from the sample's equilibrium instead (much cheaper; it
checks the discretisation error, not the branch) and also measures the true tangent error at every link
(Richardson-corrected for the reference's own error) against the certificate's bound.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morphnet.bench.report import Echo, SuiteReport, markdown_table
from morphnet.morphology import morse
from morphnet.morphology.certify import (
    SAFETY,
    angle_between,
    certify,
    companion_scene,
    tangents_at_sigma,
    transfer,
)
from morphnet.physics.scene import Scene

__all__ = ["measure", "run"]

STRATEGIES = ("initial", "distal", "max")
#: evenly spaced points of a closed-form reference curve (plus its curvature jumps): planar, spatial (the
#: exact maximum over the sphere of a 101-point spatial curve costs 0.17 s, of a 51-point one 9 ms)
_SAMPLES = {True: 101, False: 51}


def _reference_labels(
    scene: Scene,
    u: np.ndarray,
    eq: Any,
    converged_n: int,
    mode: str,
    need: Mapping[str, torch.Tensor],
) -> tuple[str, dict[str, torch.Tensor], torch.Tensor | None]:
    """Reference counts ``{strategy: (B,)}`` where ``need[strategy]`` (narrowed here to the references that
    converged to a stable state; −1 elsewhere) and, for the warm-started PRB reference, the true tangent
    error at every link ``(B, N + 1)`` (rad; Richardson-corrected for the reference's own error)."""
    from morphnet.bench.prb import scene_reference

    true = None
    if mode == "warm":
        fine = companion_scene(scene, converged_n)
        eq_f = fine.solve(u, theta0=transfer(scene, fine, eq.theta))
        kind, t_ref, ok = f"PRB N = {converged_n} (warm-started)", eq_f.tangents, eq_f.converged & eq_f.stable
        c = (converged_n / scene.n_joints) ** 2
        true = angle_between(eq.tangents, tangents_at_sigma(scene, fine, eq_f)) * c / (c - 1)
    else:
        kind, _, t_ref, ok_np = scene_reference(scene, u, converged_n, samples=_SAMPLES[scene.planar])
        ok = torch.as_tensor(ok_np)
    labels = {}
    for s in need:
        labels[s] = torch.full((len(u),), -1, dtype=torch.long)
        need[s] &= ok
        rows = need[s].nonzero()[:, 0]
        if rows.numel():
            labels[s][rows] = morse.describe(t_ref[rows], s, chunk_size=8).count
    return kind, labels, true


def measure(
    name: str,
    n: int,
    *,
    seed: int = 0,
    converged_n: int = 80,
    reference: str = "scene",
    block: int = 4096,
    strategies: Sequence[str] = STRATEGIES,
    echo: Echo = print,
) -> dict[str, Any]:
    """Certify ``n`` random equilibria of scene ``name`` and compare them with references (module doc)."""
    from morphnet.datagen.config import FieldSampler
    from morphnet.datagen.sampling import make_sampler

    scene = Scene.from_config(name)
    sampler = make_sampler(FieldSampler(), scene, seed)
    acc: dict[str, Any] = {
        "certified": dict.fromkeys(strategies, 0),
        "certified_wrong": dict.fromkeys(strategies, 0),
        "wrong": dict.fromkeys(strategies, 0),
        "compared": dict.fromkeys(strategies, 0),
        "certified_compared": dict.fromkeys(strategies, 0),
        "seconds": {"solve": 0.0, "label": 0.0, "certify": 0.0, "reference": 0.0},
        "ratio_max": 0.0,
        "ratio_q": [],
    }
    kind = ""
    for start in range(0, n, block):
        stop = min(n, start + block)
        u = sampler.sample(start, stop)
        t0 = time.perf_counter()
        eq = scene.solve(u)
        t1 = time.perf_counter()
        labels = morse.label_all(eq.tangents, strategies)
        t2 = time.perf_counter()
        flags, error = certify(scene, eq, labels)
        t3 = time.perf_counter()
        # every label is compared where cheap; "max" only where certified (its reference is the costly one)
        need = {s: flags[s].clone() if s == "max" else torch.ones_like(flags[s]) for s in strategies}
        kind, ref, true = _reference_labels(scene, u, eq, converged_n, reference, need)
        t4 = time.perf_counter()
        for key, dt in (("solve", t1 - t0), ("label", t2 - t1), ("certify", t3 - t2), ("reference", t4 - t3)):
            acc["seconds"][key] += dt
        for s in strategies:
            wrong = (labels[s].count != ref[s]) & need[s]
            acc["certified"][s] += int(flags[s].sum())
            acc["certified_wrong"][s] += int((flags[s] & wrong).sum())
            acc["wrong"][s] += int(wrong.sum())
            acc["compared"][s] += int(need[s].sum())
            acc["certified_compared"][s] += int((flags[s] & need[s]).sum())
        if true is not None:
            ok = eq.converged & error.valid
            ratio = (true / (SAFETY * error.tangent).clamp_min(1e-300))[ok][true[ok] > 1e-9]
            ratio = ratio[torch.isfinite(ratio)]
            if ratio.numel():
                acc["ratio_max"] = max(acc["ratio_max"], float(ratio.max()))
                acc["ratio_q"].append(ratio.numpy())
        done = stop
        rates = ", ".join(f"{s} {acc['certified'][s] / done:.3%}" for s in strategies)
        bad = sum(acc["certified_wrong"].values())
        echo(f"{name}: {done}/{n} certified {rates}; certified but wrong {bad} ({kind})")
    sec = acc["seconds"]
    ratios = np.concatenate(acc["ratio_q"]) if acc["ratio_q"] else np.zeros(0)
    out: dict[str, Any] = {
        "scene": name,
        "n_joints": scene.n_joints,
        "samples": n,
        "reference": kind,
        "certified_rate": {s: acc["certified"][s] / n for s in strategies},
        "certified_wrong": acc["certified_wrong"],
        "wrong": acc["wrong"],
        "compared": acc["compared"],
        "certified_compared": acc["certified_compared"],
        "seconds": sec,
        "cost_vs_solve": (sec["solve"] + sec["certify"]) / sec["solve"],
        "cost_vs_solve_label": (sec["solve"] + sec["label"] + sec["certify"]) / (sec["solve"] + sec["label"]),
        "safety": SAFETY,
        # true error / (safety × estimate) at every link: < 1 means the bound held
        "bound_ratio_max": acc["ratio_max"] if ratios.size else None,
        "bound_ratio_q9999": float(np.quantile(ratios, 0.9999)) if ratios.size else None,
        "links_compared": int(ratios.size),
    }
    return out


def _bound(k: int, n: int) -> str:
    """One-sided 95 % upper bound on a rate with ``k`` events in ``n`` trials (``k = 0``: 3/n)."""
    if n == 0:
        return "—"
    if k == 0:
        return f"< {3 / n:.1e}"
    from scipy.stats import beta

    return f"< {beta.ppf(0.95, k + 1, n - k):.1e}"


def run(cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport:
    """The ``certify`` suite."""
    p = dict(cfg)
    if quick:
        p.update(p.get("quick_overrides") or {})
    scenes = p.get("scenes") or [
        {"name": "mag3_planar", "n": 20000},
        {"name": "tdcr_2seg", "n": 2000},
        {"name": "mag3_spatial", "n": 500},
    ]
    rows, data = [], []
    for sc in scenes:
        r = measure(
            str(sc["name"]),
            int(sc["n"]),
            seed=int(sc.get("seed", p.get("seed", 0))),
            converged_n=int(sc.get("converged_n", p.get("converged_n", 80))),
            reference=str(sc.get("reference", p.get("reference", "scene"))),
            block=int(p.get("block", 4096)),
            echo=echo,
        )
        data.append(r)
        for s in STRATEGIES:
            k, m = r["certified_wrong"][s], r["certified_compared"][s]
            rows.append(
                [
                    r["scene"],
                    s,
                    r["samples"],
                    f"{r['certified_rate'][s]:.3%}",
                    f"{k} of {m}",
                    _bound(k, m),
                    f"{r['wrong'][s]} of {r['compared'][s]}",
                    f"{r['cost_vs_solve']:.2f}×",
                    f"{r['cost_vs_solve_label']:.2f}×",
                    r["reference"],
                ]
            )
    ratio_rows = [
        [r["scene"], r["links_compared"], f"{r['bound_ratio_q9999']:.3g}", f"{r['bound_ratio_max']:.3g}"]
        for r in data
        if r["bound_ratio_max"] is not None
    ]
    md = "\n\n".join(
        [
            "Random actuations (dataset sampler `field`), default rule at the scene's N, labels certified "
            f"by `morphnet.morphology.certify.certify` (safety {SAFETY:g}) and compared with the reference's "
            "labels where the reference converged to a stable state (`max`: certified samples only). Cost: "
            "(solve + certify) / solve and (solve + label + certify) / (solve + label), one process.",
            markdown_table(
                [
                    "scene",
                    "strategy",
                    "samples",
                    "certified",
                    "certified but wrong (of compared)",
                    "95 % bound on that rate",
                    "wrong (compared)",
                    "cost / solve",
                    "cost / (solve + label)",
                    "reference",
                ],
                rows,
            ),
            "True tangent error / (safety × estimate) over every link of the certified-scale samples "
            "(PRB references; below 1: the bound held):",
            markdown_table(["scene", "links", "99.99 %", "max"], ratio_rows) if ratio_rows else "(none)",
        ]
    )
    return SuiteReport("certify", md, data={"scenes": data, "safety": SAFETY, "params": p})
