"""Process-level settings the command-line entry points make before torch starts.

OpenMP's wait policy: torch's worker threads spin between parallel regions by default, which is
fastest on cores the process has to itself (measured, the quickstart on 2 cores: 1.13 s per step
spinning, 1.80 s with `OMP_WAIT_POLICY=PASSIVE`) and can be many times slower on cores that other
busy processes share (spinning threads wait on descheduled ones). So the entry points choose
PASSIVE only where the machine is already busy when they start, unless `OMP_WAIT_POLICY` is set.

Importing this module makes the choice: each entry point imports it before anything that loads torch.
"""

from __future__ import annotations

import os

BUSY_LOAD_PER_CORE = 0.5  # 1-minute load average per core above which the machine counts as busy


def choose_openmp_wait_policy() -> str:
    """Set `OMP_WAIT_POLICY` (where unset) to PASSIVE on a busy machine, ACTIVE otherwise; returns it.

    Must run before torch is imported (OpenMP reads the variable once).
    """
    if "OMP_WAIT_POLICY" not in os.environ:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        busy = hasattr(os, "getloadavg") and os.getloadavg()[0] > BUSY_LOAD_PER_CORE * cores
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE" if busy else "ACTIVE"
    return os.environ["OMP_WAIT_POLICY"]


choose_openmp_wait_policy()
