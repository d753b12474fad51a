"""The common result of a ``morphnet-bench`` suite and the report folder it is written into.

Every suite module in :mod:`morphnet.bench` exposes ``run(cfg, out_dir, quick, echo) -> SuiteReport``:
``cfg`` is the suite's section of ``conf/bench.yaml`` (a plain mapping), ``out_dir`` the report folder its
PNG figures go into, ``quick`` selects the small sizes used by the tests and ``pipeline=quick``, and
``echo`` prints progress lines.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

Echo = Callable[[str], None]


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
