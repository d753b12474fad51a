"""Hydra apps morphnet-generate / morphnet-merge: composition, kill -9 resume, joblib and submitit."""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hydra.errors import ConfigCompositionException

from morphnet.cli.generate import run as generate_run
from morphnet.cli.merge import run as merge_run
from morphnet.data import read_arrays, read_attrs
from morphnet.datagen import FieldSampler, SobolSampler, shard_path, work_dir
from morphnet.datagen.config import config_from_hydra
from tests.conftest import compose_config as composed

SMALL = ["scene.robot.n_joints=8", "solver.method=direct", "progress=false", "seed=3"]


LAUNCHER_PLUGINS = {
    "joblib": "hydra_plugins.hydra_joblib_launcher",
    "slurm": "hydra_plugins.hydra_submitit_launcher",
}


def needs_launcher(extra: str) -> pytest.MarkDecorator:
    """Skip unless the Hydra launcher plugin of the optional dependency group ``extra`` is installed."""
    try:
        missing = importlib.util.find_spec(LAUNCHER_PLUGINS[extra]) is None
    except ModuleNotFoundError:  # no hydra_plugins namespace at all
        missing = True
    return pytest.mark.skipif(
        missing, reason=f"needs the Hydra launcher plugin of the '{extra}' extra: pip install -e '.[{extra}]'"
    )


def env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}


def same_arrays(a: Path, b: Path) -> None:
    x, y = read_arrays(a), read_arrays(b)
    assert list(x) == list(y)
    for k in x:
        assert np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f"), k


def test_compose_defaults_groups_and_errors(tmp_path: Path) -> None:
    cfg = config_from_hydra(composed("generate", [f"out={tmp_path / 'a.h5'}"]))
    assert isinstance(cfg.sampler, FieldSampler) and cfg.sampler.magnitude == "ball"
    assert cfg.labeller.strategies == ("initial", "distal", "max") and cfg.labeller.tol == 1e-6
    assert cfg.scene["name"] == "mag3_planar" and cfg.solver["method"] == "continuation"
    assert (cfg.chunk_size, cfg.block_size, cfg.shard, cfg.num_shards, cfg.overwrite) == (
        65536,
        4096,
        0,
        1,
        False,
    )
    assert not cfg.store.positions and cfg.stored_strategies("projections") == ("initial",)
    cfg = config_from_hydra(composed("generate", ["out=x.h5", "sampler=sobol", "scene=mag3_spatial"]))
    assert isinstance(cfg.sampler, SobolSampler) and cfg.scene["name"] == "mag3_spatial"
    with pytest.raises(ValueError, match="missing value for out"):
        config_from_hydra(composed("generate", []))
    with pytest.raises(ValueError, match=r"sampler.foo: unknown key"):
        config_from_hydra(composed("generate", ["out=x.h5", "+sampler.foo=1"]))
    with pytest.raises(ValueError, match=r"labeller.strategy: unknown key"):
        config_from_hydra(composed("generate", ["out=x.h5", "+labeller.strategy=[max]"]))
    with pytest.raises(ConfigCompositionException):
        composed("generate", ["out=x.h5", "sampler.foo=1"])  # not in the group's config: Hydra refuses
    with pytest.raises(ValueError, match=r"bogus: unknown key"):
        merge_run(composed("merge", ["out=x.h5", "+bogus=1"]))


@needs_launcher("joblib")
def test_local_launcher_group_composes() -> None:
    hc = composed("generate", ["out=x.h5", "hydra/launcher=local"], hydra_node=True)
    assert hc.hydra.launcher._target_.endswith("JoblibLauncher")


@needs_launcher("slurm")
def test_slurm_launcher_group_composes() -> None:
    hc = composed("generate", ["out=x.h5", "hydra/launcher=slurm"], hydra_node=True).hydra.launcher
    assert hc._target_.endswith("SlurmLauncher")
    assert hc.timeout_min > 0 and hc.cpus_per_task >= 1 and hc.mem_gb >= 1 and "partition" in hc


@pytest.fixture(scope="module")
def single_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("single") / "one.h5"
    generate_run(composed("generate", [*SMALL, "n_samples=256", "block_size=64", f"out={out}"]))
    return out


def test_kill_9_then_resume_gives_the_uninterrupted_file(tmp_path: Path, single_run: Path) -> None:
    over = [*SMALL, "n_samples=256", "block_size=64", "chunk_size=64"]  # single_run's job in 4 chunks
    out = tmp_path / "k.h5"
    proc = subprocess.Popen(
        [sys.executable, "-m", "morphnet.cli.generate", *over, f"out={out}"],
        cwd=tmp_path,
        env=env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    parts = work_dir(out)
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if parts.is_dir() and len(list(parts.glob("part-*.npz"))) >= 2:
                break
            time.sleep(0.01)
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL and not out.exists()
    n_parts = len(list(parts.glob("part-*.npz")))
    assert 2 <= n_parts < 4
    report = generate_run(composed("generate", [*over, f"out={out}"]))  # the same command, resumed
    assert report["computed"] == 256 - 64 * n_parts and not parts.exists()
    same_arrays(out, single_run)


def _multirun(tmp_path: Path, launcher: str, out: Path, extra: list[str] = ()) -> subprocess.CompletedProcess:
    exe = shutil.which("morphnet-generate")
    cmd = [exe] if exe else [sys.executable, "-m", "morphnet.cli.generate"]
    cmd += [
        "-m",
        f"hydra/launcher={launcher}",
        *extra,
        "shard=0,1",
        "num_shards=2",
        *SMALL,
        "n_samples=256",
        "block_size=64",
        "threads=1",
        f"out={out}",
    ]
    res = subprocess.run(cmd, cwd=tmp_path, env=env(), capture_output=True, text=True, timeout=400)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return res


@needs_launcher("joblib")
def test_joblib_multirun_then_merge_cli(tmp_path: Path, single_run: Path) -> None:
    out = tmp_path / "j.h5"
    _multirun(tmp_path, "joblib", out, ["hydra.launcher.n_jobs=2"])
    for k in range(2):
        a = read_attrs(shard_path(out, k, 2))
        assert (a["shard"], a["num_shards"], a["sample_offset"]) == (k, 2, 128 * k)
    assert shutil.which("morphnet-merge"), "console script missing: pip install -e ."
    report = merge_run(composed("merge", [f"out={out}"]))  # the morphnet-merge app, in process
    assert report["num_shards"] == 2 and not report["already_merged"]
    same_arrays(out, single_run)


@pytest.mark.slow  # ≈ 15-30 s (three interpreters start); the joblib multirun above covers the same path
@needs_launcher("slurm")
def test_submitit_local_executor(tmp_path: Path, single_run: Path) -> None:
    out = tmp_path / "s.h5"
    _multirun(tmp_path, "submitit_local", out, ["hydra.launcher.timeout_min=10"])
    merge_run(composed("merge", [f"out={out}"]))
    same_arrays(out, single_run)
