"""``morphnet-pipeline launcher=slurm``: the stages as Slurm jobs (through submitit) instead of local
processes — each data file as an array of shards, the training as one DDP job with one task per device,
the evaluation, morphology and inverse stages as one job — all watched by :func:`morphnet.util.slurm.wait`
(a job that cannot start or that failed ends the run with one line). The settings are the ``launcher``
group (``conf/launcher/slurm.yaml``)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from morphnet.util import slurm
from morphnet.util.options import from_mapping

__all__ = ["PREFIX", "SlurmSettings", "launcher_settings"]

PREFIX = "launcher."
"""Where the settings are set on the command line (``launcher.partition=cpu``), for the messages."""


@dataclass
class SlurmSettings:
    """Resources and watching of the pipeline's Slurm jobs (``conf/launcher/slurm.yaml``)."""

    name: str = "slurm"
    """The launcher (``slurm``; ``local`` runs every stage in this process and its children)."""
    partition: str | None = None
    """Slurm partition; None = the cluster's default."""
    account: str | None = None
    """Slurm account, where the cluster wants one."""
    qos: str | None = None
    """Slurm QOS."""
    timeout_min: int = 60
    """Time limit of each job (minutes); a timed-out shard is requeued and resumes (``max_num_timeout``)."""
    cpus_per_task: int = 1
    """CPUs of each task (shard, training rank, final stages); torch uses as many threads."""
    mem_gb: int = 4
    """Memory of each job (GB; per node)."""
    shards: int = 2
    """Array tasks per data file (shards merged into one file; the samples do not depend on it)."""
    train_tasks: int = 2
    """DDP processes of the training job on one node (``--ntasks-per-node``): one per device."""
    accelerator: str = "cpu"
    """``cpu`` (DDP over gloo, one process per CPU task) or ``gpu`` (one GPU per task)."""
    max_num_timeout: int = 3
    """Requeues of a job after a timeout (preemptions are requeued without limit)."""
    setup: list[str] = field(default_factory=list)
    """Shell lines run before each job (``module load …``, ``source venv/bin/activate``)."""
    poll_s: float = 10.0
    """Seconds between looks at the queue."""
    stuck_s: float = 60.0
    """How long a pending reason that never clears (``PartitionConfig``, …) may last before the run ends."""

    def __post_init__(self) -> None:
        if self.name != "slurm":
            raise ValueError(f"launcher.name must be slurm or local, got {self.name!r}")
        for key in ("timeout_min", "cpus_per_task", "mem_gb", "shards", "train_tasks"):
            if int(getattr(self, key)) < 1:
                raise ValueError(f"launcher.{key} must be >= 1, got {getattr(self, key)}")
        if self.accelerator not in ("cpu", "gpu"):
            raise ValueError(f"launcher.accelerator must be cpu or gpu, got {self.accelerator!r}")

    def executor(self, folder: Path, name: str, tasks: int = 1) -> Any:
        """A submitit Slurm executor for jobs of ``tasks`` tasks on one node (logs under ``folder``)."""
        import submitit

        executor = submitit.AutoExecutor(
            folder=str(folder / "%j"), cluster="slurm", slurm_max_num_timeout=self.max_num_timeout
        )
        gpus = tasks if self.accelerator == "gpu" else 0
        executor.update_parameters(
            name=name,
            timeout_min=self.timeout_min,
            cpus_per_task=self.cpus_per_task,
            mem_gb=self.mem_gb,
            nodes=1,
            tasks_per_node=tasks,
            slurm_array_parallelism=self.shards,
            **({"gpus_per_node": gpus} if gpus else {}),
            **{f"slurm_{k}": v for k in ("partition", "account", "qos") if (v := getattr(self, k))},
            **({"slurm_setup": list(self.setup)} if self.setup else {}),
        )
        return executor

    def run(
        self,
        fn: Callable[..., Any],
        arguments: Sequence[Sequence[Any]],
        folder: Path,
        name: str,
        describe: Callable[[slurm.Failure], str],
        tasks: int = 1,
        echo: Callable[[str], None] = print,
    ) -> list[Any]:
        """``fn(*args)`` for each ``args`` of ``arguments`` as one Slurm array (a job per element); waits
        and returns their results (the first task's where ``tasks > 1``).

        Raises:
            SlurmError: accounting missing, a job refused, unable to start or failed (one line).
        """
        slurm.require_accounting()
        executor = self.executor(folder, name, tasks)
        jobs = slurm.submit(executor, fn, *zip(*arguments, strict=True), prefix=PREFIX)
        first = str(jobs[0].job_id).split("_")[0]
        echo(f"submitted {len(jobs)} {name} job(s) as Slurm job {first} (logs: {folder})")
        return slurm.wait(jobs, PREFIX, describe, poll_s=self.poll_s, stuck_s=self.stuck_s)


def launcher_settings(data: Mapping[str, Any] | None) -> SlurmSettings | None:
    """The ``launcher`` group of the pipeline's config: None for ``local`` (or absent), else the Slurm
    settings (unknown keys and bad values are ``ValueError``\\ s naming ``launcher.<key>``)."""
    data = dict(data or {"name": "local"})
    if data.get("name") == "local":
        if set(data) - {"name"}:
            raise ValueError(f"launcher.{sorted(set(data) - {'name'})[0]}: unknown key of launcher=local")
        return None
    return from_mapping(SlurmSettings, data, "launcher")
