"""The Slurm path without a cluster: pending reasons and their one-line verdicts, sbatch refusals, failed
jobs' lines, the accounting check, the shard progress they quote, the pipeline's launcher group, and
``morphnet-merge`` whose reader closes the pipe early. The same paths against a real Slurm:
tests/test_slurm.py (``pytest -m slurm``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from morphnet.datagen import shard_path, work_dir
from morphnet.datagen.config import config_from_hydra
from morphnet.datagen.job import generate, shard_progress
from morphnet.pipeline.cluster import SlurmSettings, launcher_settings
from morphnet.util import slurm
from tests.conftest import compose_config as composed

SMALL = ["scene.robot.n_joints=8", "solver.method=direct", "progress=false", "seed=3"]


def test_never_clearing_reasons_name_the_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(slurm, "_run", lambda cmd: subprocess.CompletedProcess(cmd, 1, "", "no Slurm"))
    msg = slurm.stuck_message("8_0", "PartitionConfig", "hydra.launcher.")
    assert msg is not None and msg.startswith("Slurm job 8_0 cannot start: pending (PartitionConfig); ")
    assert "hydra.launcher.cpus_per_task" in msg and "hydra.launcher.partition" in msg
    node = slurm.stuck_message("9", "ReqNodeNotAvail, UnavailableNodes:n[1-4]", "launcher.")
    assert node is not None and "launcher.partition" in node and "UnavailableNodes" in node
    assert "launcher.array_parallelism" in str(slurm.stuck_message("9", "AssocMaxJobsLimit", "launcher."))
    for transient in ("Resources", "Priority", "BeginTime", "None", "Dependency"):
        assert slurm.stuck_message("9", transient, "launcher.") is None, transient


def test_request_against_the_partition(monkeypatch: pytest.MonkeyPatch) -> None:
    out = {
        "scontrol": "JobId=56 JobName=wrap Partition=debug TimeLimit=04:00:00 NumCPUs=4 MinCPUsNode=4 "
        "MinMemoryCPU=1G Command=(null)",
        "sinfo": "2|21694|infinite\n1|8000|infinite\n",
    }
    monkeypatch.setattr(slurm, "_run", lambda cmd: subprocess.CompletedProcess(cmd, 0, out[cmd[0]], ""))
    assert slurm.request_vs_partition("56") == (
        "asks 4 CPUs, 1G per CPU, time 04:00:00; partition debug: at most 2 CPUs, 21694 MB per node, "
        "time limit infinite"
    )
    msg = slurm.stuck_message("56", "PartitionConfig", "hydra.launcher.")
    assert msg is not None and msg.startswith(
        "Slurm job 56 cannot start: pending (PartitionConfig; asks 4 CPUs, 1G per CPU, time 04:00:00; "
        "partition debug: at most 2 CPUs"
    )
    out["sinfo"] = ""
    assert slurm.request_vs_partition("56") == "asks 4 CPUs, 1G per CPU, time 04:00:00"
    monkeypatch.setattr(slurm, "_run", lambda cmd: subprocess.CompletedProcess(cmd, 127, "", "missing"))
    assert slurm.request_vs_partition("56") == ""


def test_queue_states_parses_squeue(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[list[str]] = []

    def fake(cmd: list[str]) -> subprocess.CompletedProcess[str]:
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 0, "8_0|PENDING|PartitionConfig\n8_1|RUNNING|None\n\n", "")

    monkeypatch.setattr(slurm, "_run", fake)
    assert slurm.queue_states(["8", "8"]) == {
        "8_0": ("PENDING", "PartitionConfig"),
        "8_1": ("RUNNING", "None"),
    }
    assert calls[0][:2] == ["squeue", "-h"] and "-r" in calls[0] and calls[0][-1] == "8"
    assert slurm.queue_states([]) == {}


class _Watcher:
    def __init__(self, state: str) -> None:
        self.state = state

    def update(self) -> None:
        pass

    def get_state(self, job_id: str, mode: str = "standard") -> str:
        return self.state


class _Paths:
    stdout = Path("/logs/8_0_0_log.out")


class _Job:
    """What :func:`morphnet.util.slurm.wait` uses of a submitit job."""

    def __init__(
        self, job_id: str, done: bool | int, state: str = "PENDING", error: Exception | None = None
    ) -> None:
        self.job_id, self._done, self._error = job_id, done, error
        self.watcher, self.paths = _Watcher(state), _Paths()

    def done(self) -> bool:
        if isinstance(self._done, int) and not isinstance(self._done, bool):  # done after that many looks
            self._done -= 1
            return self._done < 0
        return self._done

    def results(self) -> list[Any]:
        if self._error is not None:
            raise self._error
        return [f"result of {self.job_id}"]


def test_wait_ends_a_job_that_cannot_start(monkeypatch: pytest.MonkeyPatch) -> None:
    cancelled: list[list[str]] = []

    def fake(cmd: list[str]) -> subprocess.CompletedProcess[str]:
        if cmd[0] == "scancel":
            cancelled.append(cmd)
        return subprocess.CompletedProcess(cmd, 0, queue, "")

    monkeypatch.setattr(slurm, "_run", fake)
    queue = "8_0|PENDING|PartitionConfig\n8_1|PENDING|PartitionConfig\n"
    jobs = [_Job("8_0", False), _Job("8_1", False)]
    with pytest.raises(
        slurm.SlurmError, match=r"^Slurm job 8_[01] cannot start: pending \(PartitionConfig\)"
    ):
        slurm.wait(jobs, "hydra.launcher.", str, poll_s=0.01, stuck_s=0.05)
    assert cancelled == [["scancel", "8"]]
    # while one of them runs, an account limit holding the other back is only a wait
    queue = "8_0|PENDING|AssocMaxJobsLimit\n8_1|RUNNING|None\n"
    both = [_Job("8_0", 30), _Job("8_1", 30)]
    assert slurm.wait(both, "p.", str, poll_s=0.005, stuck_s=0.01) == ["result of 8_0", "result of 8_1"]
    assert len(cancelled) == 1


def test_wait_reports_the_first_failure_in_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    from submitit.core.utils import UncompletedJobError

    monkeypatch.setattr(slurm, "_run", lambda cmd: subprocess.CompletedProcess(cmd, 0, "", ""))
    ok = _Job("8_1", True)
    assert slurm.wait([ok], "p.", str, poll_s=0.01) == ["result of 8_1"]
    bad = _Job("8_0", True, "FAILED", UncompletedJobError("Job 8_0 has not produced any output\n" * 30))

    def describe(f: slurm.Failure) -> str:
        return slurm.failure_line(f"shard {f.index}", f, (1, 3))

    with pytest.raises(slurm.SlurmError) as info:
        slurm.wait([bad, ok, _Job("8_2", True, "CANCELLED", UncompletedJobError("x"))], "p.", describe)
    assert str(info.value) == (
        "shard 0 (Slurm job 8_0) failed: FAILED; 1 of 3 parts done — re-run the same command to resume "
        "(log: /logs/8_0_0_log.out) (1 more failed)"
    )


def test_failed_function_keeps_its_exception_line() -> None:
    from submitit.core.utils import FailedJobError

    trace = "Traceback (most recent call last):\n  File x\nValueError: n_samples must be >= 1"
    exc = FailedJobError(
        f"Job (task=0) failed during processing with trace:\n----------------------\n{trace}\n"
        "----------------------\nYou can check full logs"
    )
    failure = slurm._failure(0, _Job("5", True, "FAILED"), exc)
    assert (failure.state, failure.detail) == ("FAILED", "ValueError: n_samples must be >= 1")
    line = slurm.failure_line("training", failure, rerun="the same command with out=/r")
    assert line == (
        "training (Slurm job 5) failed: FAILED (ValueError: n_samples must be >= 1) — re-run the same "
        "command with out=/r to resume (log: /logs/8_0_0_log.out)"
    )


def test_sbatch_refusal_names_the_setting() -> None:
    from submitit.core.utils import FailedJobError

    class Refused:
        def __init__(self, said: str) -> None:
            self.said = said

        def map_array(self, fn: Any, *args: Any) -> list[Any]:
            raise FailedJobError(
                f"sbatch: error: first\nsbatch: error: Batch job submission failed: {self.said}"
            )

    with pytest.raises(
        slurm.SlurmError,
        match=r"Requested node configuration is not available; .*"
        r"hydra\.launcher\.mem_gb",
    ):
        slurm.submit(
            Refused("Requested node configuration is not available"), print, [1], prefix="hydra.launcher."
        )
    with pytest.raises(slurm.SlurmError, match=r"Invalid partition name specified; set launcher\.partition"):
        slurm.submit(Refused("Invalid partition name specified"), print, [1], prefix="launcher.")


def test_accounting_and_commands_checked_up_front(monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    monkeypatch.setattr(shutil, "which", lambda cmd: None if cmd == "sacct" else f"/usr/bin/{cmd}")
    with pytest.raises(slurm.SlurmError, match=r"^sacct not found: .*Slurm accounting \(slurmdbd\)"):
        slurm.require_accounting()
    monkeypatch.setattr(shutil, "which", lambda cmd: None)
    with pytest.raises(slurm.SlurmError, match=r"^sbatch not found"):
        slurm.require_accounting()
    monkeypatch.setattr(shutil, "which", lambda cmd: f"/usr/bin/{cmd}")
    monkeypatch.setattr(
        slurm,
        "_run",
        lambda cmd: subprocess.CompletedProcess(
            cmd, 1, "", "sacct: error: Slurm accounting storage is disabled\n"
        ),
    )
    with pytest.raises(slurm.SlurmError, match=r"^sacct fails \(sacct: error: Slurm accounting storage is "):
        slurm.require_accounting()


def test_allocated_cpus(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SLURM_JOB_ID", raising=False)
    monkeypatch.setenv("SLURM_CPUS_PER_TASK", "3")
    assert slurm.allocated_cpus() is None  # not inside a job: a stale variable is ignored
    monkeypatch.setenv("SLURM_JOB_ID", "12")
    assert slurm.allocated_cpus() == 3
    monkeypatch.delenv("SLURM_CPUS_PER_TASK")
    assert slurm.allocated_cpus() is None


def test_shard_progress_counts_parts(tmp_path: Path) -> None:
    out = tmp_path / "p.h5"
    args = [*SMALL, "n_samples=800", "block_size=100", "chunk_size=200", "num_shards=2", "shard=1"]
    config = config_from_hydra(composed("generate", [*args, f"out={out}"]))
    assert shard_progress(config) == (0, 2)  # blocks 4..7 of 8 in chunks of two blocks
    wd = work_dir(shard_path(out, 1, 2))
    wd.mkdir()
    (wd / "part-00000004-00000006.npz").touch()
    assert shard_progress(config) == (1, 2)
    (wd / "part-00000004-00000006.npz").unlink()
    generate(config, echo=lambda _line: None)
    assert shard_progress(config) == (2, 2)


def test_launcher_group_of_the_pipeline() -> None:
    assert launcher_settings(None) is None and launcher_settings({"name": "local"}) is None
    cfg = composed("pipeline", ["launcher=slurm", "launcher.partition=cpu", "launcher.train_tasks=4"])
    s = launcher_settings(cfg.launcher)
    assert isinstance(s, SlurmSettings) and (s.partition, s.train_tasks, s.cpus_per_task) == ("cpu", 4, 1)
    with pytest.raises(ValueError, match=r"launcher\.shards must be >= 1"):
        launcher_settings({"name": "slurm", "shards": 0})
    with pytest.raises(ValueError, match=r"launcher\.partiton"):
        launcher_settings({"name": "slurm", "partiton": "cpu"})
    with pytest.raises(ValueError, match=r"launcher\.accelerator must be cpu or gpu"):
        launcher_settings({"name": "slurm", "accelerator": "tpu"})


def test_generate_launcher_defaults_fit_any_node() -> None:
    hc = composed("generate", ["out=x.h5", "hydra/launcher=slurm"], hydra_node=True)
    assert hc.hydra.launcher._target_ == "hydra_plugins.morphnet_slurm.launcher.SlurmLauncher"
    assert hc.hydra.launcher.cpus_per_task == 1 and hc.threads is None  # threads follow cpus_per_task


def test_merge_prints_certified_rates_and_survives_a_closed_pipe(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from morphnet.cli.generate import run as generate_run
    from morphnet.cli.merge import run as merge_run

    out = tmp_path / "m.h5"
    for k in range(2):
        shard = [f"shard={k}", "num_shards=2", f"out={out}"]
        generate_run(composed("generate", [*SMALL, "n_samples=200", "block_size=100", *shard]))
    capsys.readouterr()
    merge_run(composed("merge", [f"out={out}"]))
    assert capsys.readouterr().out.count("%, certified 100.000%") == 3  # one per strategy, as generate prints
    out.unlink()
    # the console script, its reader gone before anything is written (as `| head -1` after its line)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    cmd = [sys.executable, "-c", "from morphnet.cli.merge import main; main()", f"out={out}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=tmp_path)
    assert proc.stdout is not None
    proc.stdout.close()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err.decode()
    assert b"Broken pipe" not in err and out.is_file()
