"""Process-level settings the command-line entry points make before torch starts.

OpenMP's wait policy: torch's worker threads spin between parallel regions by default, which is
fastest on cores the process has to itself (measured, the quickstart on 2 cores: 1.13 s per step
spinning, 1.80 s with `OMP_WAIT_POLICY=PASSIVE`) and can be many times slower on cores that other
busy processes share (spinning threads wait on descheduled ones). So the entry points choose
PASSIVE only where the machine is already busy when they start, unless `OMP_WAIT_POLICY` is set.
The choice is this process's alone: torch is loaded with it (OpenMP reads the variable once, as
it loads) and the variable is taken out of the environment again, so that a process this one
starts (a launcher's job, a SLURM job, a test's command) makes its own choice from the load when
it starts instead of spinning beside this one.

Importing this module makes the choice: each entry point imports it before anything that loads torch.
"""

from __future__ import annotations

import os

BUSY_LOAD_PER_CORE = 0.5  # 1-minute load average per core above which the machine counts as busy


def choose_openmp_wait_policy() -> str:
    """Load torch with `OMP_WAIT_POLICY` PASSIVE on a busy machine, ACTIVE otherwise, unless the
    variable is set (a setting of the user's is kept, and passed on); returns the policy. Where it
    chose, the variable is removed again once torch is loaded: child processes choose for themselves.

    Takes effect only where torch is not loaded yet (OpenMP reads the variable once).
    """
    if "OMP_WAIT_POLICY" in os.environ:
        return os.environ["OMP_WAIT_POLICY"]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    busy = hasattr(os, "getloadavg") and os.getloadavg()[0] > BUSY_LOAD_PER_CORE * cores
    policy = "PASSIVE" if busy else "ACTIVE"
    os.environ["OMP_WAIT_POLICY"] = policy
    try:
        import torch  # noqa: F401  (loads OpenMP, which reads the policy now)
    finally:
        del os.environ["OMP_WAIT_POLICY"]
    return policy


choose_openmp_wait_policy()
