"""Stages 2 and 3: train the surrogate with ``morphnet.learning.train.train`` (composed from
``conf/train.yaml`` as ``morphnet-train`` would), then evaluate it: test accuracy per strategy against
the majority class, and prediction throughput against the exact solve + label."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from morphnet.bench.report import SuiteReport, markdown_table
from morphnet.pipeline.context import Context
from morphnet.util.hydra import compose_app, conf_dir

__all__ = ["evaluate", "train"]


def _experiment(ctx: Context) -> str | None:
    exp = ctx.cfg.experiment
    if exp == "auto":
        return ctx.scene.name if (conf_dir() / "experiment" / f"{ctx.scene.name}.yaml").is_file() else None
    return exp or None


def _file_key(path: str) -> list[Any]:
    st = Path(path).stat()
    return [str(Path(path).resolve()), st.st_size, st.st_mtime_ns]


def train(ctx: Context) -> SuiteReport:
    """Train on the stage-1 files; reuse a finished run of the same overrides and data when allowed."""
    from morphnet.learning.train import train as train_app

    c = ctx.cfg
    exp = _experiment(ctx)
    run_dir = ctx.out / "train"
    args = [
        *([f"experiment={exp}"] if exp else []),
        f"data.path={ctx.state['train_path']}",
        f"data.test_path={ctx.state['test_path']}",
        f"model.hidden={c.hidden}",
        f"model.depth={c.depth}",
        f"trainer.max_epochs={c.epochs}",
        *c.train_overrides,
        f"output_dir={run_dir}",
    ]
    s = ctx.slurm
    if s:  # one DDP process per device on one node (Lightning joins the ranks Slurm started)
        args += ["trainer=ddp", f"trainer.accelerator={s.accelerator}", f"trainer.devices={s.train_tasks}"]
    extra = [
        f"trainer.enable_progress_bar={str(ctx.progress).lower()}",
        "trainer.enable_model_summary=false",
        "plots=false",  # the evaluation stage draws them into the report folder
        "overwrite=true",  # out/train is the pipeline's own: a re-run that does not reuse it retrains there
        *([f"threads={ctx.threads}"] if ctx.threads else []),
    ]
    srun = f"srun -N1 --ntasks-per-node={s.train_tasks} -c{s.cpus_per_task} " if s else ""
    ctx.command("train", srun + "morphnet-train", args)
    key = {
        "args": args,
        "train": _file_key(ctx.state["train_path"]),
        "test": _file_key(ctx.state["test_path"]),
    }
    marker = run_dir / "pipeline_train.json"
    summary: dict[str, Any] | None = None
    if c.reuse_training and marker.is_file():
        old = json.loads(marker.read_text())
        if old.get("key") == key and Path(old["summary"]["surrogate"]).is_file():
            summary = old["summary"]
            ctx.say(f"reusing the trained surrogate {summary['surrogate']} (same overrides and data files)")
    reused = summary is not None
    if summary is None:
        cfg = compose_app("train", args + extra)
        threads = torch.get_num_threads()
        start = time.perf_counter()
        summary = _train_on_slurm(ctx, cfg) if s else train_app(cfg)
        summary["wall_seconds"] = time.perf_counter() - start
        torch.set_num_threads(threads)  # Lightning may change it
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(json.dumps({"key": key, "summary": summary}, indent=1, default=str))
    ctx.state["surrogate_path"] = summary["surrogate"]
    ctx.state["train_summary"] = summary
    n_train = _n_train(summary["surrogate"])
    rows = [
        [
            f"{c.hidden}x{c.depth}",
            summary["n_parameters"],
            n_train if n_train is not None else "—",
            summary["epochs"],
            f"{summary['fit_seconds']:.1f}" + (" (reused)" if reused else ""),
            "—" if summary.get("best_score") is None else f"{summary['best_score']:.4%}",
        ]
    ]
    md = "\n\n".join(
        [
            f"MLP surrogate (actuation → Morse class, one head per strategy), experiment `{exp}`, "
            f"{ctx.threads or torch.get_num_threads()} torch thread(s).",
            markdown_table(
                ["model", "parameters", "train samples", "epochs", "fit time (s)", "best val acc"], rows
            ),
            f"Run folder: `{run_dir}`; surrogate: `{summary['surrogate']}`.",
            f"Command:\n\n```bash\n{ctx.commands[-1][1]}\n```",
        ]
    )
    data = {k: v for k, v in summary.items() if k != "test"}
    data.update(reused=reused, n_train=n_train, experiment=exp)
    return SuiteReport("training", md, data=data)


def _train_on_slurm(ctx: Context, cfg: Any) -> dict[str, Any]:
    """``morphnet.learning.train.train(cfg)`` as one Slurm job of ``launcher.train_tasks`` tasks (rank 0's
    summary)."""
    from morphnet.learning.train import train as train_app
    from morphnet.util.slurm import Failure, failure_line

    assert ctx.slurm is not None

    def describe(f: Failure) -> str:
        return failure_line("training", f, rerun=f"the same command with out={ctx.out}")

    folder = ctx.out / "slurm" / "train"
    tasks = ctx.slurm.train_tasks
    return ctx.slurm.run(train_app, [[cfg]], folder, "morphnet-train", describe, tasks=tasks, echo=ctx.say)[0]


def _n_train(surrogate_path: str) -> int | None:
    """Training samples recorded in the surrogate's metadata (None when absent)."""
    from morphnet.learning.surrogate import Surrogate

    data = Surrogate.load(surrogate_path).metadata.get("data") or {}
    return int(data["n_train"]) if "n_train" in data else None


def evaluate(ctx: Context) -> SuiteReport:
    """Test-file metrics (from the training run), metric figures and the throughput comparison."""
    from morphnet.bench.surrogate import exact_rate, hybrid_rows, predict_rate
    from morphnet.learning.surrogate import Surrogate
    from morphnet.physics.feasible import random_actuations
    from morphnet.viz.learning import plot_report

    c = ctx.cfg
    sur_path = Path(ctx.state["surrogate_path"])
    sur = Surrogate.load(sur_path, scene=ctx.scene)
    ctx.state["surrogate"] = sur
    metrics = json.loads((sur_path.parent / "test_metrics.json").read_text())
    reports = metrics["strategies"]
    figures = plot_report(reports, ctx.fig_dir, prefix="surrogate")
    acc_rows = []
    for s, r in reports.items():
        acc_rows.append(
            [s, f"{r['accuracy']:.3%}", f"{r['majority_accuracy']:.3%}", f"{r['ece']:.4f}", r["n"]]
        )
        ctx.say(f"{s:>8}: accuracy {r['accuracy']:.3%} (majority class {r['majority_accuracy']:.3%})")

    rng = np.random.default_rng(c.target_seed)
    u = random_actuations(*ctx.scene.bounds, ctx.scene.field_max, c.n_predict, rng)
    rate_pred = predict_rate(sur, torch.from_numpy(u.astype(np.float32)))
    ue = u[: c.n_exact].astype(np.float64)
    if len(ue) < c.n_exact:
        ue = random_actuations(*ctx.scene.bounds, ctx.scene.field_max, c.n_exact, rng)
    rate_exact, (eq, labels) = exact_rate(ctx.scene, sur, ctx.solver_cfg, ue)
    pred = sur.predict(ue)
    agree = {s: float((labels[s].count.numpy() == pred.classes[s].numpy()).mean()) for s in sur.strategies}
    speedup = rate_pred / rate_exact
    hybrid = hybrid_rows(sur, ue, labels, rate_exact, c.error_rates)
    ctx.say(
        f"surrogate {rate_pred:.3g} samples/s on {c.n_predict} actuations; exact solve + label "
        f"{rate_exact:.3g} samples/s on {c.n_exact}: {speedup:.0f}× faster"
    )
    ctx.command(
        "evaluate",
        "morphnet-predict",
        [f"ckpt={sur_path}", f"input={ctx.state['test_path']}", "verify=true", f"verify_max={c.n_exact}"],
    )
    thr = torch.get_num_threads()
    md = "\n\n".join(
        [
            f"Test file: {metrics['n']} converged samples (seed {c.test_seed}), no margin filter.",
            markdown_table(["strategy", "accuracy", "majority class", "ECE", "n"], acc_rows),
            markdown_table(
                ["", "samples", "samples/s", "speed-up"],
                [
                    [
                        "surrogate `predict` (float32, batches of 65 536, best of 3)",
                        c.n_predict,
                        f"{rate_pred:.3g}",
                        f"{speedup:.0f}×",
                    ],
                    [
                        f"exact `Scene.solve` ({ctx.solver_cfg.get('method')}, float64) + `label_all`",
                        c.n_exact,
                        f"{rate_exact:.3g}",
                        "1×",
                    ],
                ],
            ),
            f"{thr} torch thread(s). Agreement of the surrogate with the exact labels of those "
            f"{c.n_exact} random actuations: "
            + ", ".join(f"{s} {a:.3%}" for s, a in agree.items())
            + f" (converged {float(eq.converged.double().mean()):.2%}).",
            "Command (accuracy on the stored labels, and exact verification):\n\n```bash\n"
            f"{ctx.commands[-1][1]}\n```",
            *_hybrid_lines(hybrid, c.n_exact, sur),
        ]
    )
    data = {
        "test": {
            s: {k: r[k] for k in ("accuracy", "majority_accuracy", "ece", "n")} for s, r in reports.items()
        },
        "predict_samples_per_s": rate_pred,
        "exact_samples_per_s": rate_exact,
        "speedup": speedup,
        "n_predict": c.n_predict,
        "n_exact": c.n_exact,
        "agreement_on_exact": agree,
        "hybrid": hybrid,
        "threads": thr,
    }
    return SuiteReport("surrogate evaluation", md, figures=list(figures), data=data)


def _hybrid_lines(rows: list[dict[str, Any]], n: int, sur: Any) -> list[str]:
    """Markdown of :func:`morphnet.bench.surrogate.hybrid_rows`."""
    if not rows:
        return []
    cal = sur.calibration
    table = markdown_table(
        ["error rate δ", "fallback (exact solves)", "all labels exact", "samples/s", "vs exact"],
        [
            [f"{r['error_rate']:g}", "—", r["unavailable"], "—", "—"]
            if "unavailable" in r
            else [
                f"{r['error_rate']:g}",
                f"{r['fallback_rate']:.2%}",
                f"{r['agreement']:.3%}",
                f"{r['samples_per_s']:.3g}",
                f"{r['speedup']:.1f}×",
            ]
            for r in rows
        ],
    )
    source = "no calibration" if cal is None else f"calibrated on {len(cal)} samples ({cal.source})"
    return [
        f'Hybrid prediction `predict(fallback="exact", error_rate=δ)` on the same {n} random actuations '
        f"({source}; low-confidence and out-of-domain samples solved and labelled exactly, their time "
        "included):",
        table,
    ]
