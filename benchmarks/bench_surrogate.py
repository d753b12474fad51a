#!/usr/bin/env python
"""Benchmark of the learned surrogate: accuracy against training time (model size, training samples) and
prediction throughput against the exact solve + label, on data made by the dataset generator.

Pipeline (one process):

1. Data through ``morphnet.datagen.generate`` (the Python API of ``morphnet-generate``): a training file
   (``--seed``) and a test file drawn with another seed (``--test-seed``), cached in ``--out`` (a
   complete file with the same config is reused; the generator refuses a different config in place).
2. ``morphnet.cli.train.train`` (the ``morphnet-train`` task, composed with Hydra's ``compose``) for each
   model size × training-set size: validation = 5 % of the training file, test = the other-seed file.
3. Test accuracy per strategy (all converged test samples, no margin filter) and, in the same run,
   throughput: the largest trained surrogate on ``--n-predict`` random actuations (batches of 65 536,
   float32, after a warm-up, best of 3) against ``Scene.solve`` + ``morse.label_all`` (the generator's
   solver and labeller settings, float64) on ``--n-exact`` random actuations.

Training uses ``torch.set_num_threads(--threads)`` (default 2, the 2-core target; 1 with ``--quick``);
prediction and the exact solve are timed with 1 and with ``--threads`` threads (on cores shared with other
jobs one thread can be several times faster, see bench_solver.py), and the speedup is the best surrogate
rate over the best exact rate. ``--json`` writes every number; ``--rerun-throughput JSON`` re-times the
runs of an earlier JSON without training.

Usage::

    python benchmarks/bench_surrogate.py --quick          # smoke run (< 3 min): 20k samples, direct solver
    python benchmarks/bench_surrogate.py                  # mag3_planar, 2·10⁵ training samples
    python benchmarks/bench_surrogate.py --scene mag3_spatial --n-train 200000
    python benchmarks/bench_surrogate.py --models 128x3,256x3 --fractions 0.25,1 --epochs 30
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch


def generate(scene: str, n: int, seed: int, out: Path, solver: dict[str, Any], n_joints: int | None) -> Path:
    from morphnet.config import load_scene_config
    from morphnet.datagen import GenerateConfig, generate

    scene_cfg: Any = scene
    if n_joints is not None:
        scene_cfg = load_scene_config(scene)
        scene_cfg["robot"]["n_joints"] = n_joints
    cfg = GenerateConfig.from_dict(
        {
            "scene": scene_cfg,
            "solver": solver,
            "n_samples": n,
            "seed": seed,
            "out": str(out),
            "progress": False,
        }
    )
    start = time.perf_counter()
    generate(cfg, echo=lambda line: print("  " + line, flush=True))
    print(f"  data {out.name}: {time.perf_counter() - start:.1f} s", flush=True)
    return out


def train_one(
    train_path: Path,
    test_path: Path,
    out: Path,
    hidden: int,
    depth: int,
    n_train: int | None,
    epochs: int,
    extra: list[str],
) -> dict[str, Any]:
    from hydra import compose, initialize_config_dir

    from morphnet.cli.train import train
    from morphnet.config import conf_dir

    overrides = [
        f"data.path={train_path}",
        f"data.test_path={test_path}",
        "data.split=[0.95,0.05]",
        f"model.hidden={hidden}",
        f"model.depth={depth}",
        f"trainer.max_epochs={epochs}",
        f"output_dir={out}",
        "trainer.enable_progress_bar=false",
        "trainer.enable_model_summary=false",
        "logger=csv",
        *([f"data.max_train_samples={n_train}"] if n_train else []),
        *extra,
    ]
    with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
        cfg = compose("train", overrides=overrides)
    n_threads = torch.get_num_threads()
    start = time.perf_counter()
    summary = train(cfg)
    summary["wall_seconds"] = time.perf_counter() - start
    torch.set_num_threads(n_threads)
    return summary


def predict_rate(surrogate: Any, u: torch.Tensor, threads: int, repeats: int = 3) -> float:
    """Samples/s of ``surrogate.predict`` (batches of 65 536, after a warm-up, best of ``repeats``)."""
    torch.set_num_threads(threads)
    surrogate.predict(u[:65536])
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        surrogate.predict(u)
        times.append(time.perf_counter() - start)
    return len(u) / min(times)


def exact_rate(
    scene: Any, surrogate: Any, solver: dict[str, Any], u: np.ndarray, threads: int
) -> tuple[float, Any]:
    """Samples/s of ``Scene.solve`` + ``morse.label_all`` (float64, the data's solver/labeller settings)."""
    from morphnet import morse
    from morphnet.datagen.config import solver_options

    torch.set_num_threads(threads)
    lab = surrogate.metadata.get("labeller") or {}
    options = solver_options(solver, torch.float64, "cpu")
    start = time.perf_counter()
    eq = scene.solve(u, options=options)
    labels = morse.label_all(
        eq.tangents, surrogate.strategies, **{k: lab[k] for k in ("tol", "n_directions") if k in lab}
    )
    return len(u) / (time.perf_counter() - start), (eq, labels)


def throughput(
    rows: list[dict[str, Any]],
    scene_cfg: Any,
    solver: dict[str, Any],
    n_predict: int,
    n_exact: int,
    thread_counts: list[int],
    seed: int,
) -> dict[str, Any]:
    """Prediction rate of every trained surrogate and the exact rate, side by side in this process."""
    from morphnet import Surrogate
    from morphnet.cli.common import random_actuations
    from morphnet.config import scene_from_config

    scene = scene_from_config(scene_cfg)
    rng = np.random.default_rng(seed)
    u = random_actuations(*scene.bounds, scene.field_max, n_predict, rng).astype(np.float32)
    ut = torch.from_numpy(u)
    for r in rows:
        sur = Surrogate.load(r["surrogate"], scene=scene)
        r["predict_samples_per_s"] = {str(t): predict_rate(sur, ut, t) for t in thread_counts}
    ref = Surrogate.load(rows[-1]["surrogate"], scene=scene)
    ue = u[:n_exact].astype(np.float64)
    exact: dict[str, float] = {}
    for t in thread_counts:
        exact[str(t)], (eq, labels) = exact_rate(scene, ref, solver, ue, t)
    pred = ref.predict(ue)
    agree = {s: float((labels[s].count.numpy() == pred.classes[s].numpy()).mean()) for s in ref.strategies}
    return {
        "exact_samples_per_s": exact,
        "n_predict": n_predict,
        "n_exact": n_exact,
        "agreement_on_exact": agree,
        "converged_exact": float(eq.converged.double().mean()),
        "thread_counts": thread_counts,
    }


def report(rows: list[dict[str, Any]], tp: dict[str, Any], tag: str, args: argparse.Namespace) -> None:
    strategies = [k for k in rows[0]["test"] if k != "regression"]
    threads = tp["thread_counts"]
    best_exact = max(tp["exact_samples_per_s"].values())
    n_test = rows[0]["test"][strategies[0]]["n"]
    print(
        f"\n### {tag}: test accuracy on the test file (seed {args.test_seed}, {n_test} "
        f"samples) vs model size, training samples and training time (training threads={args.threads})\n"
    )
    rate_head = " | ".join(f"predict/s ({t} thr)" for t in threads)
    print(
        f"| model | params | train samples | epochs | fit time (s) | {' | '.join(strategies)} | {rate_head} "
        "| speedup |"
    )
    print("|" + "---|" * (7 + len(strategies) + len(threads) - 1))
    for r in rows:
        accs = " | ".join(f"{r['test'][s]['accuracy']:.3%}" for s in strategies)
        rates = " | ".join(f"{r['predict_samples_per_s'][str(t)]:.3g}" for t in threads)
        speed = max(r["predict_samples_per_s"].values()) / best_exact
        print(
            f"| {r['hidden']}x{r['depth']} | {r['n_parameters']} | {r['n_train']} | {r['epochs']} | "
            f"{r['fit_seconds']:.0f} | {accs} | {rates} | {speed:.0f}× |"
        )
    maj = " | ".join(f"{rows[0]['test'][s]['majority_accuracy']:.2%}" for s in strategies)
    print(f"| majority class | | | | | {maj} |" + " |" * (len(threads) + 1))
    ex = ", ".join(f"{v:.3g} samples/s ({t} thr)" for t, v in tp["exact_samples_per_s"].items())
    print(
        f"\nexact solve + label ({args.solver} solver, float64) on {tp['n_exact']} random actuations: {ex}; "
        "speedup = best surrogate rate / best exact rate. "
        "Agreement of the last model with those exact labels: "
        + ", ".join(f"{s} {a:.3%}" for s, a in tp["agreement_on_exact"].items())
    )


def run_all(args: argparse.Namespace, tag: str, solver: dict[str, Any]) -> list[dict[str, Any]]:
    """Generate (or reuse) the data, then train every model size × training-set size."""
    out = args.out
    train_path = generate(
        args.scene,
        args.n_train,
        args.seed,
        out / f"{tag}_n{args.n_train}_s{args.seed}.h5",
        solver,
        args.n_joints,
    )
    test_path = generate(
        args.scene,
        args.n_test,
        args.test_seed,
        out / f"{tag}_n{args.n_test}_s{args.test_seed}.h5",
        solver,
        args.n_joints,
    )
    extra = args.extra.split() + ([f"experiment={args.experiment}"] if args.experiment else [])
    rows = []
    models = [tuple(int(x) for x in m.split("x")) for m in args.models.split(",")]
    fractions = [float(f) for f in args.fractions.split(",")]
    n_avail = round(args.n_train * 0.95)
    for hidden, depth in models:
        for frac in fractions:
            n = None if frac >= 1 else int(frac * n_avail)
            run_dir = out / "runs" / f"{tag}_{hidden}x{depth}_f{frac}_{time.strftime('%H%M%S')}"
            print(
                f"\n== model {hidden}x{depth}, training samples {n or n_avail}, {args.epochs} epochs",
                flush=True,
            )
            s = train_one(train_path, test_path, run_dir, hidden, depth, n, args.epochs, extra)
            rows.append(
                {
                    "hidden": hidden,
                    "depth": depth,
                    "n_train": n or n_avail,
                    "epochs": args.epochs,
                    "n_parameters": s["n_parameters"],
                    "fit_seconds": s["fit_seconds"],
                    "wall_seconds": s["wall_seconds"],
                    "test": s["test"],
                    "surrogate": s["surrogate"],
                }
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run (< 3 min)")
    ap.add_argument("--scene", default="mag3_planar")
    ap.add_argument("--n-joints", type=int, default=None, help="override the scene's robot.n_joints")
    ap.add_argument("--n-train", type=int, default=200_000, help="samples of the training file")
    ap.add_argument("--n-test", type=int, default=50_000, help="samples of the test file (other seed)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--test-seed", type=int, default=2)
    ap.add_argument("--solver", default="continuation", choices=["continuation", "direct"])
    ap.add_argument("--models", default="64x3,128x3", help="hidden x depth, comma separated")
    ap.add_argument("--fractions", default="0.1,1", help="training-set fractions (learning curve)")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--experiment", default="mag3_planar", help="experiment config applied to every run")
    ap.add_argument("--extra", default="", help="more train overrides, space separated")
    ap.add_argument("--n-predict", type=int, default=1 << 20)
    ap.add_argument("--n-exact", type=int, default=4000)
    ap.add_argument(
        "--threads",
        type=int,
        default=None,
        help="training threads (prediction and exact: 1 and this); default 2, 1 with --quick",
    )
    ap.add_argument("--out", type=Path, default=Path("/tmp/morphnet_bench_surrogate"))
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument(
        "--rerun-throughput",
        type=Path,
        default=None,
        help="skip data and training: re-measure the throughput of the runs in this --json file",
    )
    args = ap.parse_args()
    if args.quick:
        args.n_train, args.n_test, args.solver = 20_000, 5_000, "direct"
        args.models, args.fractions, args.epochs = "64x3", "1", 8
        args.n_predict, args.n_exact = 1 << 18, 1000
    if args.threads is None:
        args.threads = 1 if args.quick else 2
    old: dict[str, Any] = {}
    if args.rerun_throughput:
        old = json.loads(args.rerun_throughput.read_text())
        args.scene, args.solver = old["args"]["scene"], old["args"]["solver"]
        args.test_seed = int(old["args"]["test_seed"])
        args.n_joints = None if old["args"]["n_joints"] == "None" else int(old["args"]["n_joints"])
    torch.set_num_threads(args.threads)
    from morphnet.config import conf_dir, load_scene_config, read_yaml

    # the solver group's defaults, as morphnet-generate passes them (same config hash as the CLI's files)
    solver: dict[str, Any] = {**read_yaml(conf_dir() / "solver" / "default.yaml"), "method": args.solver}
    tag = f"{args.scene}{'' if args.n_joints is None else f'_N{args.n_joints}'}_{args.solver}"
    args.out.mkdir(parents=True, exist_ok=True)
    print(
        f"bench_surrogate: {tag}, {args.n_train} train + {args.n_test} test samples, threads={args.threads}, "
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}",
        flush=True,
    )
    t0 = time.perf_counter()
    rows = old["rows"] if old else run_all(args, tag, solver)
    scene_cfg: Any = load_scene_config(args.scene)
    if args.n_joints is not None:
        scene_cfg["robot"]["n_joints"] = args.n_joints
    threads = sorted({1, args.threads})
    tp = throughput(rows, scene_cfg, solver, args.n_predict, args.n_exact, threads, seed=12345)
    torch.set_num_threads(args.threads)
    report(rows, tp, tag, args)
    total = time.perf_counter() - t0
    print(f"total {total:.0f} s", flush=True)
    result = {
        "args": {k: str(v) for k, v in vars(args).items()},
        "rows": rows,
        "throughput": tp,
        "total_seconds": total,
        "python": sys.version.split()[0],
    }
    if args.json:
        args.json.write_text(json.dumps(result, indent=1, default=str))


if __name__ == "__main__":
    main()
