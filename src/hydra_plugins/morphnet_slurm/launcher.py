"""morphnet's Slurm launcher for Hydra multiruns:
``hydra/launcher=slurm`` (``conf/hydra/launcher/slurm.yaml``).

It is submitit's Slurm launcher (``hydra-submitit-launcher``: same settings, one array job, requeue on
preemption and timeout) that also checks Slurm accounting before it submits, watches the array while it
runs (a pending reason that never clears cancels it) and ends a job that cannot start, that sbatch refused
or that failed with one line, ``morphnet-<app>: error: …``, naming the setting to change or the way out
(see :mod:`morphnet.util.slurm`). Hydra finds launchers only in the ``hydra_plugins`` namespace, hence this
module outside the package.
"""

import logging
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, filter_overrides
from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf, SlurmQueueConf
from hydra_plugins.hydra_submitit_launcher.submitit_launcher import SlurmLauncher as SubmititSlurmLauncher
from omegaconf import OmegaConf, open_dict

log = logging.getLogger(__name__)

PREFIX = "hydra.launcher."


@dataclass
class MorphnetSlurmConf(SlurmQueueConf):
    """submitit's Slurm settings plus the watcher's."""

    _target_: str = "hydra_plugins.morphnet_slurm.launcher.SlurmLauncher"
    poll_s: float = 10.0  # seconds between looks at the queue (one sacct and one squeue call)
    stuck_s: float = 60.0  # a pending reason that never clears must persist this long to end the launch


ConfigStore.instance().store(
    group="hydra/launcher", name="morphnet_slurm", node=MorphnetSlurmConf, provider="morphnet"
)


class SlurmLauncher(SubmititSlurmLauncher):
    """submitit's Slurm launcher with accounting checked, the array watched and failures in one line."""

    def __init__(self, poll_s: float = 10.0, stuck_s: float = 60.0, **params: Any) -> None:
        super().__init__(**params)
        self.poll_s, self.stuck_s = float(poll_s), float(stuck_s)

    def _executor(self) -> Any:
        import submitit

        p = dict(self.params)
        executor = submitit.AutoExecutor(
            folder=p.pop("submitit_folder"), cluster="slurm", slurm_max_num_timeout=p.pop("max_num_timeout")
        )
        base = set(OmegaConf.structured(BaseQueueConf).keys())
        executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in p.items()})
        return executor

    def _what(self, overrides: Sequence[str], index: int) -> tuple[str, tuple[int, int] | None]:
        """How a failed job is named, and its parts (done, all) when it is a ``morphnet-generate`` shard."""
        assert self.hydra_context is not None and self.config is not None
        try:
            cfg = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(cfg):
                del cfg["hydra"]  # as the task sees it (the sweep's own keys need its job number)
            if "num_shards" not in cfg or "out" not in cfg:
                return f"job #{index}", None
            from morphnet.datagen.config import config_from_hydra
            from morphnet.datagen.job import shard_progress

            config = config_from_hydra(cfg)
            return f"shard {config.shard}", shard_progress(config)
        except Exception as exc:  # a description must never hide the failure it describes
            log.debug("no progress for job #%d: %r", index, exc)
            return f"job #{index}", None

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from morphnet.util import slurm

        assert self.config is not None
        app = f"morphnet-{self.config.hydra.job.config_name}"
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        try:
            slurm.require_accounting()
            executor = self._executor()
            sweep_dir.mkdir(parents=True, exist_ok=True)
            args = []
            for k, overrides in enumerate(job_overrides):
                idx = initial_job_idx + k
                log.info(f"\t#{idx} : {' '.join(filter_overrides(overrides))}")
                args.append(
                    (list(overrides), "hydra.sweep.dir", idx, f"job_id_for_{idx}", Singleton.get_state())
                )
            jobs = slurm.submit(executor, self, *zip(*args, strict=True), prefix=PREFIX)
            first = str(jobs[0].job_id).split("_")[0]
            print(
                f"{app}: submitted {len(jobs)} job(s) as Slurm job {first} "
                f"(logs: {jobs[0].paths.folder.parent})",
                file=sys.stderr,
                flush=True,
            )

            def describe(f: slurm.Failure) -> str:
                what, progress = self._what(job_overrides[f.index], initial_job_idx + f.index)
                return slurm.failure_line(what, f, progress)

            returns = slurm.wait(jobs, PREFIX, describe, poll_s=self.poll_s, stuck_s=self.stuck_s)
            for k, ret in enumerate(returns):
                if ret.status != JobStatus.FAILED:
                    continue
                # the task raised: Hydra keeps the exception (its return_value getter would log it again)
                exc = ret._return_value
                state = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
                failure = slurm.Failure(k, str(jobs[k].job_id), state, "", str(jobs[k].paths.stdout))
                what, _ = self._what(job_overrides[k], initial_job_idx + k)
                raise slurm.SlurmError(slurm.failure_line(what, failure, rerun=None))
        except slurm.SlurmError as exc:
            print(f"{app}: error: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(1) from None
        return returns
