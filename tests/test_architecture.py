"""The house keeps its shape: layers and no cycles (import-linter contracts in ``pyproject.toml``), no private
name imported across modules, every document the code cites is in the repository, old module paths import
the modules they name now."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

from tests.conftest import run_python

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "morphnet"


def modules() -> dict[str, Path]:
    """Every module of the package by dotted name."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def test_import_contracts_hold() -> None:
    """Layers (each package imports only from those below it; nothing imports ``cli``) and no cycles between
    sibling packages or modules, as ``lint-imports`` checks them from ``pyproject.toml``."""
    pytest.importorskip("importlinter")
    out = run_python(
        "from importlinter.cli import lint_imports_command; lint_imports_command()", cwd=ROOT, timeout=300
    )
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert re.search(r"Contracts: [1-9]\d* kept, 0 broken", out.stdout), out.stdout[-2000:]


def test_no_private_name_is_imported_from_another_module() -> None:
    """What two modules share is public in its own module."""
    offences = []
    for name, path in modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("morphnet"):
                if node.module == name:
                    continue
                offences += [
                    f"{name} imports {node.module}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_") and not a.name.startswith("__")
                ]
    assert not offences, "\n".join(offences)


def test_library_code_selects_no_matplotlib_backend() -> None:
    calls = [n for n, p in modules().items() if "matplotlib.use(" in p.read_text()]
    assert not calls, calls


def cited_documents() -> set[str]:
    """Markdown documents named in the package's code, the README and the docs."""
    texts = [p.read_text() for p in modules().values()]
    texts += [(ROOT / "README.md").read_text(), *(p.read_text() for p in (ROOT / "docs").glob("*.md"))]
    found = set()
    for text in texts:
        found |= set(re.findall(r"[A-Za-z_./-]*[A-Za-z_-]+\.md\b", text))
    return {d.removeprefix("./") for d in found} - {"report.md", "summary.md"}  # names of written outputs


def test_every_cited_document_exists() -> None:
    cited = cited_documents()
    assert "docs/physics.md" in cited
    missing = [d for d in sorted(cited) if not ((ROOT / d).is_file() or (ROOT / "docs" / d).is_file())]
    assert not missing, missing


def test_physics_sections_cited_exist() -> None:
    """``docs/physics.md §N.M`` citations point at a heading of that number."""
    physics = (ROOT / "docs" / "physics.md").read_text()
    headings = set(re.findall(r"^#{2,4} (\d+(?:\.\d+)?)[. ]", physics, flags=re.M))
    cited = set()
    for path in [*modules().values(), ROOT / "README.md", *(ROOT / "tests").glob("*.py")]:
        cited |= set(re.findall(r"docs/physics\.md §(\d+(?:\.\d+)?)", path.read_text()))
    assert cited and not cited - headings, sorted(cited - headings)


def test_old_module_paths_name_the_current_modules() -> None:
    import morphnet

    for old, new in morphnet.MOVED.items():
        before = importlib.import_module(f"morphnet.{old}")
        assert before is importlib.import_module(f"morphnet.{new}"), old
    from morphnet.models.net import MorphNet  # below an entry: follows it
    from morphnet.morse import describe, describe_points  # the labellers' names, as before

    assert MorphNet is importlib.import_module("morphnet.learning.net").MorphNet
    assert describe is morphnet.morphology.morse.describe
    assert describe_points is morphnet.morphology.points.describe_points
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("morphnet.no_such_module")
