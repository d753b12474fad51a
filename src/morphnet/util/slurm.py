"""Slurm jobs as a user meets them: the cluster's accounting checked before anything is submitted, the jobs
watched until they end, and a job that cannot start or that failed reported in one line that names the
setting to change or the way out.

Used by the ``hydra/launcher=slurm`` launcher of ``morphnet-generate -m`` and by ``morphnet-pipeline
launcher=slurm``; both submit through submitit, whose jobs (``submitit.Job``) :func:`wait` takes.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "NEVER_CLEARS",
    "Failure",
    "SlurmError",
    "allocated_cpus",
    "failure_line",
    "queue_states",
    "request_vs_partition",
    "require_accounting",
    "stuck_message",
    "submit",
    "wait",
]


class SlurmError(RuntimeError):
    """A Slurm job that cannot start or that failed, or a cluster without what the launcher needs; the
    message is one line that says what to change."""


NEVER_CLEARS: dict[str, str] = {
    "PartitionConfig": "the request exceeds what the partition's nodes have or allow (CPUs, memory, nodes): "
    "lower {p}cpus_per_task / {p}mem_gb, or choose another {p}partition",
    "PartitionTimeLimit": "the time limit exceeds the partition's MaxTime: lower {p}timeout_min, or choose "
    "another {p}partition",
    "PartitionNodeLimit": "the node count is outside the partition's limits: change {p}nodes, or choose "
    "another {p}partition",
    "PartitionDown": "the partition is down: choose another {p}partition",
    "PartitionInactive": "the partition is inactive: choose another {p}partition",
    "ReqNodeNotAvail": "the partition's nodes are down, drained or reserved: choose another {p}partition "
    "(sinfo lists them)",
    "BadConstraints": "no node has the requested features: change {p}constraint",
    "InvalidAccount": "the account is unknown to Slurm: set {p}account to one of yours (sacctmgr show "
    "associations user=$USER)",
    "InvalidQOS": "the QOS is not allowed: change {p}qos",
    "AssocMaxJobsLimit": "your account's job limit is reached: lower {p}array_parallelism, or use another "
    "{p}account",
    "AssocMaxCpuPerJobLimit": "the CPUs per job exceed your account's limit: lower {p}cpus_per_task",
    "AssocMaxWallDurationPerJobLimit": "the time limit exceeds your account's: lower {p}timeout_min",
    "AssocGrpCpuLimit": "your account's CPU quota is used up: lower {p}cpus_per_task or "
    "{p}array_parallelism, or use another {p}account",
    "QOSMaxCpuPerJobLimit": "the CPUs per job exceed the QOS limit: lower {p}cpus_per_task or change {p}qos",
    "QOSMaxWallDurationPerJobLimit": "the time limit exceeds the QOS limit: lower {p}timeout_min or change "
    "{p}qos",
    "QOSMaxJobsPerUserLimit": "the QOS's jobs per user are reached: lower {p}array_parallelism or change "
    "{p}qos",
    "DependencyNeverSatisfied": "a job it depends on failed: cancel it and submit again",
    "JobHeldAdmin": "an administrator holds the job: ask them to release it (scontrol release)",
}
"""Pending reasons that do not clear on their own, with the setting to change (``{p}`` is the settings'
prefix, e.g. ``hydra.launcher.``)."""


def allocated_cpus() -> int | None:
    """CPUs Slurm gave each task of the current job (``SLURM_CPUS_PER_TASK``), or None outside Slurm."""
    value = os.environ.get("SLURM_CPUS_PER_TASK") if os.environ.get("SLURM_JOB_ID") else None
    return int(value) if value and value.isdigit() else None


def _run(cmd: Sequence[str]) -> subprocess.CompletedProcess[str]:
    """``cmd``'s output; a command that is missing or hangs comes back as a failed one (status 127)."""
    try:
        return subprocess.run(list(cmd), capture_output=True, text=True, timeout=60, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return subprocess.CompletedProcess(list(cmd), 127, "", str(exc))


def require_accounting() -> None:
    """Check that this machine can submit (``sbatch``) and that Slurm accounting answers (``sacct``): the
    launcher learns from it that a job ended, failed or was killed.

    Raises:
        SlurmError: a missing command or accounting that does not answer, with what to do.
    """
    for cmd in ("sbatch", "squeue"):
        if shutil.which(cmd) is None:
            raise SlurmError(
                f"{cmd} not found: submit from a machine of the Slurm cluster (a login node) with the Slurm "
                "commands on PATH"
            )
    if shutil.which("sacct") is None:
        raise SlurmError(
            "sacct not found: the Slurm launcher needs Slurm accounting (slurmdbd) to see that a job ended "
            "or failed; without it use data_gen/slurm_array.sbatch (an sbatch array, then morphnet-merge)"
        )
    res = _run(["sacct", "-n", "-X", "-S", "now", "-o", "JobID"])
    if res.returncode != 0:
        first = (res.stderr.strip().splitlines() or ["no output"])[0]
        raise SlurmError(
            f"sacct fails ({first}): the Slurm launcher needs Slurm accounting (slurmdbd) to see that a job "
            "ended or failed; ask the cluster's administrators, or use data_gen/slurm_array.sbatch"
        )


def queue_states(job_ids: Sequence[str]) -> dict[str, tuple[str, str]]:
    """``(state, reason)`` of each queued job (array tasks one by one, ``"8_0"``) among ``job_ids`` (array
    job ids or task ids), as ``squeue`` reports them (``("PENDING", "PartitionConfig")``)."""
    if not job_ids:
        return {}
    res = _run(["squeue", "-h", "-r", "-o", "%i|%T|%r", "-j", ",".join(sorted(set(job_ids)))])
    out: dict[str, tuple[str, str]] = {}
    for line in res.stdout.splitlines() if res.returncode == 0 else ():
        job, _, rest = line.partition("|")
        state, _, reason = rest.partition("|")
        if job.strip():
            out[job.strip()] = (state.strip(), reason.strip())
    return out


def request_vs_partition(job_id: str) -> str:
    """What a queued job asks for against what its partition's nodes have (``"asks 4 CPUs, 1G per CPU,
    time UNLIMITED; partition debug: at most 2 CPUs, 21694 MB per node, time limit infinite"``), or ``""``
    when Slurm does not say."""
    job = _run(["scontrol", "show", "job", "-o", job_id])
    fields = dict(x.split("=", 1) for x in job.stdout.split() if "=" in x) if job.returncode == 0 else {}
    part = fields.get("Partition")
    if not part:
        return ""
    per_cpu = f"{fields['MinMemoryCPU']} per CPU" if "MinMemoryCPU" in fields else ""
    limit = f"time {fields['TimeLimit']}" if "TimeLimit" in fields else ""
    asks = "asks " + ", ".join(
        x for x in (f"{fields.get('NumCPUs', '?')} CPUs", fields.get("MinMemoryNode", per_cpu), limit) if x
    )
    nodes = _run(["sinfo", "-h", "-p", part, "-o", "%c|%m|%l"])
    try:
        rows = [r.split("|") for r in nodes.stdout.split()] if nodes.returncode == 0 else []
        cpus = max(int(r[0].rstrip("+")) for r in rows)
        mem = max(int(r[1].rstrip("+")) for r in rows)
    except (ValueError, IndexError):  # no rows, or a format this version does not print
        return asks
    return f"{asks}; partition {part}: at most {cpus} CPUs, {mem} MB per node, time limit {rows[0][2]}"


def stuck_message(job_id: str, reason: str, prefix: str) -> str | None:
    """The one-line verdict for a job pending with ``reason`` when that reason never clears, else None
    (with the job's request against its partition where the reason is about the partition)."""
    key = reason.split(",")[0].strip("() ")
    hint = NEVER_CLEARS.get(key)
    if hint is None:
        return None
    known = request_vs_partition(job_id) if key.startswith("Partition") else ""
    return (
        f"Slurm job {job_id} cannot start: pending ({reason}{'; ' + known if known else ''}); "
        + hint.format(p=prefix)
    )


@dataclass
class Failure:
    """What :func:`wait` knows of a failed job: Slurm's state and the exception or log it left."""

    index: int
    job_id: str
    state: str
    detail: str
    log: str


def failure_line(
    what: str,
    failure: Failure,
    progress: tuple[int, int] | None = None,
    rerun: str | None = "the same command",
) -> str:
    """``"shard 0 (Slurm job 8_0) failed: FAILED; 1 of 3 parts done — re-run the same command to resume
    (log: …)"``; ``progress`` is (parts done, parts), None where the job has no parts; ``rerun`` None
    where re-running alone would not help (the job's own code refused its input)."""
    detail = f" ({failure.detail})" if failure.detail else ""
    done = f"; {progress[0]} of {progress[1]} parts done" if progress else ""
    resume = f" — re-run {rerun} to resume" if rerun else ""
    head = f"{what} (Slurm job {failure.job_id}) failed: {failure.state}"
    return f"{head}{detail}{done}{resume} (log: {failure.log})"


_REFUSED = {
    "Requested node configuration is not available": "no node of the partition has that many CPUs or that "
    "much memory: lower {p}cpus_per_task / {p}mem_gb, or choose another {p}partition",
    "Invalid partition name": "set {p}partition to one that sinfo lists",
    "Invalid account": "set {p}account to one of yours (sacctmgr show associations user=$USER)",
    "Invalid qos": "change {p}qos",
    "time limit": "lower {p}timeout_min, or choose another {p}partition",
    "Invalid generic resource": "change {p}gres / {p}gpus_per_node",
}


def submit(executor: Any, fn: Callable[..., Any], *arguments: Sequence[Any], prefix: str) -> list[Any]:
    """``executor.map_array(fn, *arguments)`` (one array job; one job when there is one element), with
    sbatch's refusal turned into one line naming the setting to change.

    Raises:
        SlurmError: sbatch refused the submission.
    """
    from submitit.core.utils import FailedJobError

    try:
        return list(executor.map_array(fn, *arguments))
    except FailedJobError as exc:
        lines = [x.strip() for x in str(exc).splitlines() if x.strip()]
        said = (lines[-1] if lines else "no message").removeprefix("sbatch: error: ")
        hint = next(
            (h for key, h in _REFUSED.items() if key.lower() in said.lower()), "check the {p}* settings"
        )
        raise SlurmError(f"sbatch refused the job: {said}; {hint.format(p=prefix)}") from None


def _failure(index: int, job: Any, exc: BaseException) -> Failure:
    from submitit.core.utils import FailedJobError

    state = str(job.watcher.get_state(job.job_id, mode="force"))
    detail = ""
    if isinstance(exc, FailedJobError):  # the function raised: keep the last line of its trace
        lines = [x for x in str(exc).split("----------------------")[1].strip().splitlines() if x.strip()]
        detail = lines[-1].strip() if lines else ""
    return Failure(index, str(job.job_id), state, detail, str(job.paths.stdout))


def wait(
    jobs: Sequence[Any],
    prefix: str,
    describe: Callable[[Failure], str],
    poll_s: float = 5.0,
    stuck_s: float = 30.0,
) -> list[Any]:
    """Wait for submitit ``jobs`` and return the result of each (one per job; its first task's).

    A job pending for ``stuck_s`` with a reason in :data:`NEVER_CLEARS`, while none of ``jobs`` runs,
    cancels all of them and raises.
    A job that failed (killed, out of time or memory, the function raised) raises once all have ended.

    Args:
        jobs: submitted jobs (``executor.map_array`` or ``executor.submit``).
        prefix: where the settings live, for the messages (``"hydra.launcher."``).
        describe: the one-line message of a failed job (``"shard 0 (Slurm job 8_0) failed: …"``).
        poll_s: seconds between looks at the queue.
        stuck_s: seconds a never-clearing pending reason must persist (a reason can be transient while
            the scheduler looks at a new job).

    Raises:
        SlurmError: a job that cannot start (the reason and the setting to change) or failed (``describe``).
    """
    seen: dict[str, tuple[str, float]] = {}
    while True:
        if jobs:
            jobs[0].watcher.update()  # one sacct call for all of them (submitit alone backs off to minutes)
        running = [j for j in jobs if not j.done()]
        if not running:
            break
        now = time.monotonic()
        ids = {str(j.job_id) for j in running}
        queued = {k: v for k, v in queue_states([i.split("_")[0] for i in ids]).items() if k in ids}
        if any(state != "PENDING" for state, _ in queued.values()):
            seen.clear()  # some of them run: a limit that holds the others back may clear
            queued = {}
        for job_id, (_, reason) in queued.items():
            first = seen.get(job_id)
            if first is None or first[0] != reason:
                seen[job_id] = (reason, now)
                continue
            message = stuck_message(job_id, reason, prefix)
            if message and now - first[1] >= stuck_s:
                _run(["scancel", *sorted({str(j.job_id).split("_")[0] for j in jobs})])
                raise SlurmError(f"{message} (cancelled {len(jobs)} job(s))")
        time.sleep(poll_s)
    results: list[Any] = []
    failures: list[Failure] = []
    for k, job in enumerate(jobs):
        try:
            results.append(job.results()[0])
        except Exception as exc:  # submitit's UncompletedJobError / FailedJobError
            failures.append(_failure(k, job, exc))
            results.append(None)
    if failures:
        more = f" ({len(failures) - 1} more failed)" if len(failures) > 1 else ""
        raise SlurmError(describe(failures[0]) + more)
    return results
