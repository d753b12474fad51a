"""Progress output: a tqdm bar on a terminal, a few plain lines (rate, ETA) when output is captured."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

from morphnet.util.progress import ProgressLines, format_count, is_terminal, progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_lines_at_each_quarter_and_at_the_end() -> None:
    out = io.StringIO()
    bar = ProgressLines(200, "job", "sample", file=out)
    for _ in range(20):
        bar.update(10)
    bar.close()
    bar.close()  # idempotent
    lines = out.getvalue().splitlines()
    assert [line.split(" (")[0] for line in lines] == ["job: 25 %", "job: 50 %", "job: 75 %", "job: 100 %"]
    assert "(50/200 samples)" in lines[0] and "sample/s" in lines[0] and "ETA" in lines[0]
    assert "(200/200 samples)" in lines[-1] and "ETA" not in lines[-1] and "elapsed" in lines[-1]


def test_resumed_job_and_postfix() -> None:
    out = io.StringIO()
    bar = ProgressLines(100, "job", "sample", initial=60, file=out, postfix="epoch 1/2")
    for _ in range(40):
        bar.update(1)
    bar.close()
    lines = out.getvalue().splitlines()
    assert [line.split(" (")[0] for line in lines] == ["job: 75 %", "job: 100 %"]
    assert all(line.endswith(", epoch 1/2") for line in lines)
    empty = io.StringIO()
    ProgressLines(100, file=empty).close()  # nothing done here: no line
    assert empty.getvalue() == ""


def test_progress_bar_is_tqdm_only_on_a_terminal() -> None:
    from tqdm import tqdm

    log, tty = io.StringIO(), _Terminal()
    assert isinstance(progress_bar(10, file=log), ProgressLines)
    bar = progress_bar(10, file=tty)
    assert isinstance(bar, tqdm)
    bar.close()
    off = progress_bar(10, file=log, enabled=False)
    off.update(10)
    off.close()
    assert log.getvalue() == "" and is_terminal(tty) and not is_terminal(log) and not is_terminal(None)
    assert (format_count(950), format_count(12_345), format_count(4.5e6)) == ("950", "12.3k", "4.5M")


def test_pipeline_with_captured_output_writes_plain_lines(tmp_path: Path) -> None:
    """morphnet-pipeline as a batch job (stdout and stderr are pipes): no redraws (carriage returns), at
    most a few progress lines per bar, stage headers and the summary kept."""
    cmd = [
        sys.executable,
        "-m",
        "morphnet.cli.pipeline",
        "pipeline=tiny",
        f"out={tmp_path / 'run'}",
        "threads=1",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "\r" not in proc.stdout and "\r" not in proc.stderr
    assert "it/s" not in proc.stdout + proc.stderr  # no tqdm bar of Lightning's
    data = [line for line in proc.stderr.splitlines() if line.startswith("mag3_planar: ")]
    assert len(data) == 2 and all("100 %" in line and "sample/s" in line for line in data)  # train, test
    training = [line for line in proc.stdout.splitlines() if line.startswith("training: ")]
    assert 1 <= len(training) <= 4 and "100 % (60/60 steps)" in training[-1] and "epoch 2/2" in training[-1]
    assert "ETA" in training[0] and "val/acc" in training[-1]
    for header in ("[1/5] data", "[2/5] training", "[5/5] inverse", "══ summary ══"):
        assert header in proc.stdout
