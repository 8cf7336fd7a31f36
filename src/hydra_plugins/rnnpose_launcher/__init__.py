"""hydra-submitit-launcher's SLURM launcher, awaiting every job of a sweep and naming the failed ones.

`hydra/launcher=slurm` (`conf/hydra/launcher/slurm.yaml`). Submitit's launcher collects the jobs'
results in order and stops at the first job that ended without one (killed, out of memory,
cancelled), leaving the others unawaited. This one waits for every job, then logs each failed
job with its sweep number, overrides, SLURM job id, state and the path of its log, and hands the
failure to Hydra's sweeper as the job's result (the sweep ends with that job's error once its batch
is done). A job knows it died from SLURM's accounting (`sacct`), which the cluster must have.
"""

from __future__ import annotations

import logging
import os
import sys
import traceback
from pathlib import Path
from typing import Any, Sequence

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, filter_overrides
from hydra_plugins.hydra_submitit_launcher import submitit_launcher
from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
from omegaconf import OmegaConf

log = logging.getLogger(__name__)


class SlurmLauncher(submitit_launcher.SlurmLauncher):
    """Submitit's `SlurmLauncher` (the same settings) whose `launch` awaits and reports every job,
    and whose jobs write the traceback of their error to their own log."""

    def __call__(self, *args: Any, **kwargs: Any) -> JobReturn:
        ret = super().__call__(*args, **kwargs)  # in the job: Hydra's run_job keeps the task's error
        if ret.status is JobStatus.FAILED and isinstance(ret._return_value, BaseException):
            traceback.print_exception(ret._return_value, file=sys.stderr)
        return ret

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import submitit

        assert self.config is not None and len(job_overrides) > 0
        specific = {"max_num_timeout"}
        init = {f"{self._EXECUTOR}_{k}": v for k, v in self.params.items() if k in specific}
        executor = submitit.AutoExecutor(cluster=self._EXECUTOR, folder=self.params["submitit_folder"], **init)
        shared = set(OmegaConf.structured(BaseQueueConf).keys())
        executor.update_parameters(**{k if k in shared else f"{self._EXECUTOR}_{k}": v for k, v in self.params.items()
                                      if k not in specific | {"submitit_folder"}})
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        log.info("Submitit '%s' sweep output dir : %s", self._EXECUTOR, sweep_dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        if "mode" in self.config.hydra.sweep:  # as submitit's launcher
            os.chmod(sweep_dir, mode=int(str(self.config.hydra.sweep.mode), 8))
        numbers = range(initial_job_idx, initial_job_idx + len(job_overrides))
        for number, overrides in zip(numbers, job_overrides):
            log.info("\t#%d : %s", number, " ".join(filter_overrides(overrides)))
        jobs = executor.map_array(self, *zip(*[(list(overrides), "hydra.sweep.dir", number, f"job_id_for_{number}",
                                                Singleton.get_state())
                                               for number, overrides in zip(numbers, job_overrides)]))
        returns = [_job_return(job, number, overrides) for job, number, overrides in zip(jobs, numbers, job_overrides)]
        failed = [number for number, ret in zip(numbers, returns) if ret.status is not JobStatus.COMPLETED]
        if failed:
            log.error("%d of %d jobs failed: #%s (their logs above)", len(failed), len(jobs),
                      ", #".join(map(str, failed)))
        return returns


def _job_return(job: Any, number: int, overrides: Sequence[str]) -> JobReturn:
    """The job's `JobReturn`, waiting for it; a failure is logged with the job's log and returned
    as a failed `JobReturn` holding the error."""
    from submitit.core.utils import FailedJobError, UncompletedJobError

    try:
        ret = job.results()[0]
    except (FailedJobError, UncompletedJobError) as error:  # the job ended without a result
        ret = JobReturn(overrides=list(overrides), status=JobStatus.FAILED, _return_value=error)
        reason = f"ended without its result (SLURM state {job.state})"
    else:
        if ret.status is JobStatus.COMPLETED:
            return ret
        reason = f"failed: {type(ret._return_value).__name__}: {ret._return_value}"
    log.error("#%d (%s; SLURM job %s) %s; its log: %s", number, " ".join(filter_overrides(overrides)), job.job_id,
              reason, job.paths.stderr)
    return ret
