"""The documentation runs as written: the tutorial's and the README's Python blocks, in order, in a fresh
interpreter; the README's quick-start install line is the one CI executes."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

from tests.conftest import small_scene

ROOT = Path(__file__).resolve().parents[1]


def python_blocks(markdown: str) -> list[str]:
    """The ```python fenced blocks of a Markdown text, in order."""
    return re.findall(r"^```python\n(.*?)^```$", markdown, flags=re.S | re.M)


def test_python_blocks_are_extracted_in_order() -> None:
    text = "intro\n```python\na = 1\n```\n```bash\nls\n```\n```python\nb = a + 1\n```\n"
    assert python_blocks(text) == ["a = 1\n", "b = a + 1\n"]


def test_tutorial_runs(tmp_path: Path) -> None:
    """docs/tutorial.md from a described robot to a class map, a dataset, a surrogate and an inverse solve
    (small sizes; the blocks share one interpreter, as in a session)."""
    blocks = python_blocks((ROOT / "docs" / "tutorial.md").read_text())
    assert len(blocks) >= 5
    script = tmp_path / "tutorial.py"
    script.write_text("\n\n".join(blocks))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    out = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=400
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    work = tmp_path / "tutorial"
    for name in ("class_map.png", "train.h5", "test.h5", "run/checkpoints/surrogate.pt"):
        assert (work / name).is_file(), name
    assert "Robot.youngs_modulus must be a positive" in out.stdout
    assert "tensor([ True,  True, False])" in out.stdout  # in_domain: 300 mT is outside the data
    assert "an S shape: verified at " in out.stdout and "joint 8 critical: verified at " in out.stdout
    assert "Morse counts of the returned fields: [2, " in out.stdout
    critical = out.stdout.split("critical joints of the second: ", 1)[1].splitlines()[0]
    assert 8 in ast.literal_eval(critical), critical


def test_readme_python_blocks_run(tmp_path: Path, trained_run: dict) -> None:
    """Every Python block of the README, in order, in one fresh interpreter, as a reader would paste them:
    the blocks that load ``checkpoints/surrogate.pt`` get the test session's small trained surrogate (and
    its scene, mag3_planar with 8 joints, where they name mag3_planar for it: another discretisation is
    other physics, refused), and ``u`` (which the README leaves to the reader) is a batch of fields."""
    load = 'Surrogate.load("checkpoints/surrogate.pt", scene="mag3_planar")'
    text = (ROOT / "README.md").read_text()
    assert load in text
    blocks = python_blocks(text.replace(load, load.replace('"mag3_planar"', "SMALL_SCENE")))
    assert len(blocks) >= 5
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "surrogate.pt").symlink_to(trained_run["surrogate"])
    prelude = (
        "import numpy as np\nu = np.random.default_rng(0).uniform(-0.02, 0.02, (64, 2))\n"
        f"SMALL_SCENE = {small_scene()!r}\n"
    )
    script = tmp_path / "readme.py"
    script.write_text(prelude + "\n\n".join(blocks) + "\nprint('readme blocks ran')\n")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    out = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=400
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "readme blocks ran" in out.stdout


def test_readme_install_line_is_what_ci_runs() -> None:
    """.ci/run executes the first line of the README's quick start and requires it to install the test
    extras; the README's line must pass that check."""
    readme = (ROOT / "README.md").read_text()
    quick = readme.split("## Quick start", 1)[1]
    install = quick.split("```", 2)[1].splitlines()[1]
    ci = (ROOT / ".ci" / "run").read_text()
    required = re.search(r"<<'LINE'\n(.*?)\nLINE", ci, flags=re.S)
    assert required is not None and 'eval "$install"' in ci
    assert install.endswith(required.group(1)), (install, required.group(1))
    assert install.startswith("python3 -m venv .venv && . .venv/bin/activate && pip install torch==")
