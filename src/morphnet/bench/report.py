"""The common result of a ``morphnet-bench`` suite and the report folder it is written into.

Every suite module in :mod:`morphnet.bench` exposes ``run(cfg, out_dir, quick, echo) -> SuiteReport``:
``cfg`` is the suite's section of ``conf/bench.yaml`` (a plain mapping), ``out_dir`` the report folder its
PNG figures go into, ``quick`` selects the small sizes used by the tests and ``pipeline=quick``, and
``echo`` prints progress lines.

The pieces the suites share are here too: a suite's config from its section (:func:`suite_config`), its
report from its config and result (:func:`suite_report`), Markdown tables, figure styling and saving, the
load average and measurements in fresh interpreters (:func:`python_json`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import resource
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

from morphnet.util.options import from_mapping

Echo = Callable[[str], None]
T = TypeVar("T")


@dataclass
class SuiteReport:
    """One suite's contribution to the report.

    Attributes:
        name: suite name (section title and JSON key).
        markdown: the section body (tables and text; figures are linked by the writer).
        figures: PNG files written into the report folder, in display order.
        data: every measured number, JSON-serialisable.
    """

    name: str
    markdown: str
    figures: list[Path] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)


class Suite(Protocol):
    def __call__(self, cfg: Mapping[str, Any], out_dir: Path, quick: bool, echo: Echo) -> SuiteReport: ...


def suite_config(cls: type[T], cfg: Mapping[str, Any], quick: bool, name: str) -> T:
    """Dataclass ``cls`` from suite ``name``'s section ``cfg``, its ``quick_overrides`` merged in when
    ``quick`` (key by key, into nested sections too; unknown keys and wrong types are a ``ValueError``
    naming ``name.key``)."""
    def merged(base: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
        out = dict(base)
        for key, value in changes.items():
            both = isinstance(value, Mapping) and isinstance(out.get(key), Mapping)
            out[key] = merged(out[key], value) if both else value
        return out

    params = {k: v for k, v in cfg.items() if k != "quick_overrides"}
    return from_mapping(cls, merged(params, (cfg.get("quick_overrides") or {}) if quick else {}), name)


def suite_report(
    name: str, conf: Any, result: Mapping[str, Any], markdown: str, figures: Sequence[Path], **data: Any
) -> SuiteReport:
    """The report of a suite run with the dataclass ``conf``: its data are the config, ``data`` and the
    ``result`` mapping."""
    return SuiteReport(
        name=name,
        markdown=markdown,
        figures=list(figures),
        data={"config": dataclasses.asdict(conf), **data, **result},
    )


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table; floats are written with 4 significant digits."""

    def cell(x: Any) -> str:
        return f"{x:.4g}" if isinstance(x, float) else str(x)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def write_report(reports: Sequence[SuiteReport], out_dir: Path, title: str, preamble: str = "") -> Path:
    """Write ``report.md`` (one section per suite, figures linked relative to the folder) and
    ``report.json`` (every suite's ``data``) into ``out_dir``; returns the Markdown path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = [f"# {title}", ""]
    if preamble:
        parts += [preamble, ""]
    for rep in reports:
        parts += [f"## {rep.name}", "", rep.markdown.strip(), ""]
        for fig in rep.figures:
            rel = Path(fig).resolve().relative_to(out_dir.resolve()) if Path(fig).is_absolute() else fig
            parts += [f"![{Path(fig).stem}]({rel})", ""]
    md = out_dir / "report.md"
    md.write_text("\n".join(parts))
    (out_dir / "report.json").write_text(json.dumps({r.name: r.data for r in reports}, indent=2, default=str))
    return md


def style_axes(
    ax: Any,
    xlabel: str = "",
    ylabel: str = "",
    title: str = "",
    legend: float | None = 8,
    grid: str | None = "both",
    **legend_kw: Any,
) -> None:
    """Label ``ax``, draw a light grid along ``grid`` (``"both"``, ``"x"``, ``"y"``; None: none) and a
    legend of font size ``legend`` (None: none; ``legend_kw`` go to ``ax.legend``)."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if grid is not None:
        ax.grid(True, axis=grid, which="both", alpha=0.3)
    if legend is not None:
        ax.legend(fontsize=legend, **legend_kw)


def save_figure(fig: Any, path: Path, dpi: int = 120, **layout: Any) -> Path:
    """Lay out ``fig`` tightly (``layout`` goes to ``tight_layout``), write it to ``path`` and close it."""
    import matplotlib.pyplot as plt

    from morphnet.viz.shapes import write_png

    fig.tight_layout(**layout)
    write_png(fig, path, dpi=dpi)
    plt.close(fig)
    return path


def load_average() -> str:
    """The 1, 5 and 15 minute load averages (``"n/a"`` where the platform has none)."""
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def maxrss_mib() -> float:
    """Peak resident set size of this process so far (MiB), ``getrusage(RUSAGE_SELF).ru_maxrss``.

    On Linux a freshly exec'd child starts from its parent's ``ru_maxrss`` (the parent's resident size
    when it started the child); :func:`rss_mib` (``/proc/self/status``) is per address space.
    """
    scale = 1.0 / 1024 if sys.platform != "darwin" else 1.0 / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale


def rss_mib() -> tuple[float, float]:
    """``(current, peak)`` resident set size (MiB) of this address space; ``ru_maxrss`` if no /proc."""
    try:
        fields = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines())
        return float(fields["VmRSS"].split()[0]) / 1024, float(fields["VmHWM"].split()[0]) / 1024
    except (OSError, KeyError, ValueError):
        peak = maxrss_mib()
        return peak, peak


def python_json(*calls: str, timeout: float | None = None) -> list[Any]:
    """Run every ``python -c call`` at once, each in a fresh interpreter; the JSON value each prints last.

    A fresh process measures what a parent cannot: its own memory high-water mark, true parallelism.
    Raises ``subprocess.CalledProcessError`` (or ``TimeoutExpired``) when a child fails.
    """
    procs = [subprocess.Popen([sys.executable, "-c", c], stdout=subprocess.PIPE, text=True) for c in calls]
    try:
        outs = [p.communicate(timeout=timeout)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for call, proc, out in zip(calls, procs, outs, strict=True):
        if proc.returncode:
            raise subprocess.CalledProcessError(proc.returncode, call, out)
    return [json.loads(out.strip().splitlines()[-1]) for out in outs]


def git_revision() -> str:
    """Commit of the checkout holding this module, ``+dirty`` when ``src/`` or ``conf/`` differ from it."""
    root = Path(__file__).resolve().parents[3]
    try:
        sha = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--", "src", "conf"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return sha + ("+dirty" if dirty else "")
