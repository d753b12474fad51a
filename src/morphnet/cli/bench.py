"""``morphnet-bench``: error against run time of every part, and the numerical stability report.

Examples::

    morphnet-bench                                   # every suite, full sizes, outputs/bench/<time>/
    morphnet-bench suites=[prb,solver] quick=true    # a subset at small sizes
    morphnet-bench suites=[prb] prb.n_joints=[10,20,40] out=/tmp/report

Each suite is the module :mod:`morphnet.bench.<name>` exposing ``run(cfg, out_dir, quick, echo)`` (see
:mod:`morphnet.bench.report`); it is imported only when selected, and a suite that is missing or fails is
reported in the summary with its error without losing the others.
"""

from __future__ import annotations

import importlib
import os
import platform
import time
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from morphnet.bench.report import SuiteReport, git_revision, load_average, markdown_table, write_report
from morphnet.cli.common import hydra_entry

__all__ = ["SUITES", "run", "run_suite"]

#: Suites in report order (``morphnet.bench.<name>``).
SUITES = (
    "prb",
    "solver",
    "labeller",
    "datagen",
    "surrogate",
    "hybrid",
    "inverse",
    "stability",
    "trace",
    "sensing",
    "certify",
    "dynamics",
)


def _out_dir(cfg: DictConfig) -> Path:
    if cfg.out is not None:
        return Path(str(cfg.out))
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path("outputs/bench") / time.strftime("%Y-%m-%d_%H-%M-%S")


def run_suite(
    name: str, section: Mapping[str, Any], out_dir: Path, quick: bool, echo_base: Any = print
) -> tuple[SuiteReport, float, str]:
    """Import and run one suite; returns its report (an error report if it failed), seconds and status."""
    start = time.perf_counter()

    def echo(line: str) -> None:
        echo_base(f"[{name} {time.perf_counter() - start:6.1f} s] {line}")

    try:
        module = importlib.import_module(f"morphnet.bench.{name}")
        report = module.run(section, out_dir, quick, echo)
        if not isinstance(report, SuiteReport):
            raise TypeError(f"morphnet.bench.{name}.run returned {type(report).__name__}, not SuiteReport")
        status = "ok"
    except Exception as exc:  # a failing suite must not lose the others
        tb = traceback.format_exc(limit=6)
        status = f"failed: {type(exc).__name__}: {exc}"
        echo(status)
        report = SuiteReport(
            name=name,
            markdown=f"**The suite failed**: `{type(exc).__name__}: {exc}`\n\n```\n{tb.strip()}\n```",
            data={"error": f"{type(exc).__name__}: {exc}", "traceback": tb},
        )
    return report, time.perf_counter() - start, status


def run(cfg: DictConfig) -> Path:
    """Run the selected suites and write the report folder; returns the path of ``report.md``."""
    suites = [str(s) for s in cfg.suites]
    unknown = [s for s in suites if s not in SUITES]
    if unknown:
        raise ValueError(f"suites: unknown suite {unknown[0]!r} (known: {', '.join(SUITES)})")
    if len(set(suites)) != len(suites):
        raise ValueError(f"suites: listed twice in {suites}")
    threads = int(cfg.threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)
    quick = bool(cfg.quick)
    out_dir = _out_dir(cfg)
    out_dir.mkdir(parents=True, exist_ok=True)
    load_before = load_average()
    print(
        f"morphnet-bench: suites {suites}, quick={quick}, threads={threads}, report in {out_dir}", flush=True
    )
    reports: list[SuiteReport] = []
    rows: list[list[Any]] = []
    t0 = time.perf_counter()
    for k, name in enumerate(suites):
        print(f"[{k + 1}/{len(suites)}] {name} …", flush=True)
        node = cfg.get(name)
        section: dict[str, Any] = {}
        if node is not None:
            container = OmegaConf.to_container(node, resolve=True)
            assert isinstance(container, dict)
            section = {str(key): value for key, value in container.items()}
        report, seconds, status = run_suite(
            name, section, out_dir, quick, lambda line: print(line, flush=True)
        )
        report.data.setdefault("seconds", seconds)
        reports.append(report)
        rows.append([name, status, f"{seconds:.1f}", load_average()])
        print(
            f"[{k + 1}/{len(suites)}] {name}: {status} in {seconds:.1f} s (load {load_average()})", flush=True
        )
    total = time.perf_counter() - t0
    shown = [k for k in ("suites", "quick", "threads", "out", "title", *suites) if k in cfg]
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.masked_copy(cfg, shown)))
    preamble = "\n".join(
        [
            f"morphnet {git_revision()}, torch {torch.__version__} ({threads} thread(s)), Python "
            f"{platform.python_version()}, {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} CPU(s); quick={quick}; {time.strftime('%Y-%m-%d %H:%M:%S')}.",
            f"Load average (1, 5, 15 min) at the start: {load_before}; at the end: {load_average()} "
            "(the machine may be shared: timings are lower bounds of a quiet machine).",
            "",
            markdown_table(["suite", "status", "seconds", "load after"], rows),
            "",
            f"Total {total:.1f} s; the composed configuration is in `config.yaml`.",
        ]
    )
    md = write_report(reports, out_dir, str(cfg.title), preamble)
    failed = [r[0] for r in rows if r[1] != "ok"]
    print(
        f"morphnet-bench: {len(suites) - len(failed)}/{len(suites)} suites ok"
        + (f" (failed: {', '.join(failed)})" if failed else "")
        + f" in {total:.1f} s; report: {md}",
        flush=True,
    )
    return md


main = hydra_entry("bench", run)

if __name__ == "__main__":
    main()
