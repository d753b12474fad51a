"""The cluster path against a real Slurm (marked ``slurm``: ``bash .ci/slurm/up.sh`` brings up a single-node
Slurm with accounting, then ``python -m pytest -m slurm``; skipped when no Slurm answers).

Shards through ``hydra/launcher=slurm`` and through ``data_gen/slurm_array.sbatch`` are bit-identical to one
process; a shard killed with ``kill -9`` ends the launcher with its one line and resumes on re-running the
same command; a preempted shard (``scancel --signal=USR2``) is requeued and resumes; an impossible request
ends with the reason and the setting to change; the surrogate trains as DDP on two Slurm tasks; the
pipeline runs as Slurm jobs and resumes. The work directory (``tmp_path``) is on the node's file system,
which is the shared one of a single-node cluster.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from morphnet.cli.generate import run as generate_run
from morphnet.cli.merge import run as merge_run
from morphnet.data import read_arrays
from morphnet.datagen import shard_path, work_dir
from tests.conftest import compose_config as composed

ROOT = Path(__file__).resolve().parents[1]


def _slurm_answers() -> bool:
    if shutil.which("sinfo") is None or shutil.which("sacct") is None:
        return False
    try:
        return subprocess.run(["sinfo", "-h"], capture_output=True, timeout=20, check=False).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


pytestmark = [
    pytest.mark.slurm,
    pytest.mark.skipif(
        not _slurm_answers(), reason="no Slurm answers (sinfo); bash .ci/slurm/up.sh starts one"
    ),
]

# 24 solve blocks of 500 samples; each of the two shards writes 12 parts of 1000 samples
GEN = [
    "scene=mag3_planar",
    "n_samples=24000",
    "block_size=500",
    "chunk_size=1000",
    "seed=4",
    "progress=false",
]
WATCH = ["hydra.launcher.poll_s=1", "hydra.launcher.timeout_min=20"]


def env() -> dict[str, str]:
    """This interpreter's code and console scripts inside the Slurm jobs (which inherit the environment)."""
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(p for p in sys.path if p),
        "PATH": path,
        "OMP_NUM_THREADS": "1",
    }


def app(name: str) -> list[str]:
    return [sys.executable, "-c", f"from morphnet.cli.{name} import main; main()"]


def generate_cmd(out: Path, extra: Sequence[str] = ()) -> list[str]:
    return [
        *app("generate"),
        "-m",
        "hydra/launcher=slurm",
        "shard=0,1",
        "num_shards=2",
        f"out={out}",
        *GEN,
        *WATCH,
        *extra,
    ]


def run(cmd: Sequence[str], cwd: Path, timeout: float = 400) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(cmd), cwd=cwd, env=env(), capture_output=True, text=True, timeout=timeout)


def same_arrays(a: Path, b: Path) -> None:
    x, y = read_arrays(a), read_arrays(b)
    assert list(x) == list(y)
    for k in x:
        assert np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f"), k


def last_line(text: str) -> str:
    return [x for x in text.splitlines() if x.strip()][-1]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same job in one process, here (no Slurm)."""
    out = tmp_path_factory.mktemp("one") / "one.h5"
    generate_run(composed("generate", [*GEN, f"out={out}"]))
    return out


def _first_part(out: Path, proc: subprocess.Popen[str], timeout: float = 300) -> str:
    """Wait until shard 0 has written a part; return its Slurm array task id (``<array>_0``)."""
    parts = work_dir(shard_path(out, 0, 2))
    start = time.monotonic()
    while not list(parts.glob("part-*.npz")):
        assert proc.poll() is None, "the launcher ended before shard 0 wrote a part"
        assert time.monotonic() - start < timeout, "shard 0 wrote no part"
        time.sleep(0.1)
    task = next(out.parent.glob("multirun/**/.submitit/*_0"))
    return task.name


def test_shards_are_bit_identical_to_one_process(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "s.h5"
    res = run(generate_cmd(out), tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert re.search(r"morphnet-generate: submitted 2 job\(s\) as Slurm job \d+", res.stderr)
    merge_run(composed("merge", [f"out={out}"]))
    same_arrays(out, reference)


def test_killed_shard_ends_in_one_line_and_resumes(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "k.h5"
    cmd = generate_cmd(out)
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    task = _first_part(out, proc)
    raw = subprocess.run(
        ["squeue", "-h", "-j", task, "-o", "%A"], capture_output=True, text=True
    ).stdout.strip()
    pids = subprocess.run(["scontrol", "listpids", raw], capture_output=True, text=True, check=True).stdout
    step = [int(x.split()[0]) for x in pids.splitlines()[1:] if x.split()[2] == "0"]  # the srun step: python
    assert step, pids
    for pid in step:
        os.kill(pid, 9)
    _, err = proc.communicate(timeout=400)
    assert proc.returncode == 1, err[-3000:]
    line = last_line(err)
    m = re.fullmatch(
        rf"morphnet-generate: error: shard 0 \(Slurm job {task}\) failed: FAILED; (\d+) of 12 parts done — "
        r"re-run the same command to resume \(log: (.+)\)",
        line,
    )
    assert m, line
    assert 1 <= int(m.group(1)) < 12 and Path(m.group(2)).is_file()
    assert "Traceback" not in err
    again = run(cmd, tmp_path)  # the same command
    assert again.returncode == 0, again.stderr[-3000:]
    merge_run(composed("merge", [f"out={out}"]))
    same_arrays(out, reference)


def test_preempted_shard_is_requeued_and_resumes(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "p.h5"
    proc = subprocess.Popen(
        generate_cmd(out), cwd=tmp_path, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    task = _first_part(out, proc)
    subprocess.run(["scancel", "--signal=USR2", task], check=True)
    _, err = proc.communicate(timeout=400)
    assert proc.returncode == 0, err[-3000:]
    history = subprocess.run(
        ["sacct", "-n", "-X", "-D", "-P", "-j", task, "-o", "State"], capture_output=True, text=True
    ).stdout.split()
    assert "REQUEUED" in history and history[-1] == "COMPLETED", history
    merge_run(composed("merge", [f"out={out}"]))
    same_arrays(out, reference)


def test_impossible_request_ends_with_the_setting_to_change(tmp_path: Path) -> None:
    out = tmp_path / "i.h5"
    quick = ["hydra.launcher.stuck_s=3", "n_samples=1000"]
    res = run([*generate_cmd(out, quick), "hydra.launcher.cpus_per_task=64"], tmp_path, timeout=120)
    assert res.returncode == 1
    assert re.fullmatch(
        r"morphnet-generate: error: Slurm job \d+_[01] cannot start: pending \(PartitionConfig; "
        r"asks 64 CPUs, .*; partition \S+: at most \d+ CPUs, \d+ MB per node, .*\); "
        r".*lower hydra\.launcher\.cpus_per_task .*\(cancelled 2 job\(s\)\)",
        last_line(res.stderr),
    ), res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    res = run([*generate_cmd(out, quick), "hydra.launcher.mem_gb=100000"], tmp_path, timeout=120)
    assert res.returncode == 1
    assert re.fullmatch(
        r"morphnet-generate: error: sbatch refused the job: .*Requested node configuration is not available; "
        r".*hydra\.launcher\.mem_gb.*",
        last_line(res.stderr),
    ), res.stderr[-2000:]


def test_shard_refusing_its_input_ends_in_one_line(tmp_path: Path) -> None:
    out = tmp_path / "e.h5"
    shard_path(out, 0, 2).write_text("not a dataset")
    res = run(generate_cmd(out, ["n_samples=1000"]), tmp_path, timeout=200)
    assert res.returncode == 1
    assert re.fullmatch(
        r"morphnet-generate: error: shard 0 \(Slurm job \d+_0\) failed: DatasetExistsError: "
        r".*e-shard-00000-of-00002\.h5 exists and is not a readable morphnet dataset.*\(log: .+_0_log\.out\)",
        last_line(res.stderr),
    ), res.stderr[-2000:]
    assert "Traceback" not in res.stderr and "Error executing job" not in res.stderr


def test_sbatch_array_script_creates_its_logs_and_matches_one_process(
    tmp_path: Path, reference: Path
) -> None:
    out = tmp_path / "a.h5"
    e = {
        **env(),
        "OUT": str(out),
        "NUM_SHARDS": "2",
        "SCENE": "mag3_planar",
        "N_SAMPLES": "24000",
        "GENERATE_ARGS": "block_size=500 chunk_size=1000 seed=4",
    }
    res = subprocess.run(
        ["bash", str(ROOT / "data_gen" / "slurm_array.sbatch")],
        cwd=tmp_path,
        env=e,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    merge_job = res.stdout.split()[-1]
    start = time.monotonic()
    while subprocess.run(["squeue", "-h", "-j", merge_job], capture_output=True, text=True).stdout.strip():
        assert time.monotonic() - start < 400, "the merge job did not end"
        time.sleep(1)
    state = subprocess.run(
        ["sacct", "-n", "-X", "-P", "-j", merge_job, "-o", "State"], capture_output=True, text=True
    ).stdout.split()
    assert state == ["COMPLETED"], (state, sorted(p.name for p in (tmp_path / "logs").iterdir()))
    assert len(list((tmp_path / "logs").glob("morphnet-generate-*_[01].out"))) == 2
    same_arrays(out, reference)


def test_ddp_training_on_two_slurm_tasks(tmp_path: Path) -> None:
    data, test = tmp_path / "d.h5", tmp_path / "t.h5"
    for path, seed in ((data, 5), (test, 6)):
        generate_run(
            composed(
                "generate",
                [
                    "scene.robot.n_joints=8",
                    "solver.method=direct",
                    "progress=false",
                    "n_samples=800",
                    "block_size=200",
                    f"seed={seed}",
                    f"out={path}",
                ],
            )
        )
    e = {
        **env(),
        "DATA": str(data),
        "TEST": str(test),
        "OUTPUT_DIR": str(tmp_path / "run"),
        "TRAIN_ARGS": "trainer.max_epochs=1 data.batch_size=64 plots=false",
    }
    res = subprocess.run(
        [
            "sbatch",
            "--wait",
            "--ntasks-per-node=2",
            f"--output={tmp_path / 'train.out'}",
            str(ROOT / "data_gen" / "slurm_train.sbatch"),
        ],
        cwd=tmp_path,
        env=e,
        capture_output=True,
        text=True,
        timeout=400,
    )
    log = (tmp_path / "train.out").read_text()
    assert res.returncode == 0, log[-3000:]
    assert "Starting with 2 processes" in log and "GLOBAL_RANK: 1, MEMBER: 2/2" in log
    assert "distributed_backend=gloo" in log
    assert (tmp_path / "run" / "checkpoints" / "surrogate.pt").is_file()


def test_pipeline_cluster_mode_and_resume(tmp_path: Path) -> None:
    out = tmp_path / "p"
    cmd = [
        *app("pipeline"),
        "pipeline=tiny",
        "launcher=slurm",
        f"out={out}",
        "progress=false",
        "launcher.poll_s=1",
        "scene.robot.n_joints=8",
        "pipeline.n_train=5000",
        "pipeline.n_predict=4096",
        "pipeline.n_exact=100",
    ]
    res = run(cmd, tmp_path, timeout=550)
    assert res.returncode == 0, (res.stdout[-3000:], res.stderr[-3000:])
    assert "submitted 2 morphnet-generate job(s)" in res.stdout  # the training file: 2 shards
    assert "submitted 1 morphnet-train job(s)" in res.stdout and "one Slurm job" in res.stdout
    report = (out / "report.md").read_text()
    assert "srun -N1 --ntasks-per-node=2 -c1 morphnet-train" in report
    assert "morphnet-generate -m hydra/launcher=slurm" in report
    train_log = next((out / "slurm" / "train").glob("*/*_0_log.err")).read_text()
    assert "Starting with 2 processes" in train_log
    again = run(cmd, tmp_path, timeout=400)  # resumes: data and training reused, the last job runs again
    assert again.returncode == 0, again.stderr[-3000:]
    assert "reusing the trained surrogate" in again.stdout
    assert "morphnet-generate job(s)" not in again.stdout and "one Slurm job" in again.stdout
