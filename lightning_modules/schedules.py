"""Learning-rate schedules over a training budget.

A run ends at `trainer.max_steps` or at `trainer.max_time`, whichever comes first; a schedule laid
out over `max_steps` alone never anneals in a run that the clock stops early (the quickstart's
2000-step cosine used to end near its peak). `budget_progress` is the fraction of the budget
spent, the larger of the two fractions, so the schedule reaches its end whichever budget binds.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from lightning.pytorch.callbacks import Timer
from torch.optim.lr_scheduler import LambdaLR


def budget_progress(trainer) -> Callable[[int], float]:
    """`progress(step)`: the fraction of `trainer`'s budget spent at `step`, in [0, 1]."""
    max_steps = int(trainer.estimated_stepping_batches)  # max_steps, or max_epochs' worth of steps
    timer = next((cb for cb in trainer.callbacks if isinstance(cb, Timer)), None)
    budget_s = None if timer is None or timer._duration is None else float(timer._duration)

    def progress(step: int) -> float:
        fraction = step / max(max_steps, 1)
        if budget_s:
            fraction = max(fraction, (timer.time_elapsed("train") or 0.0) / budget_s)
        return min(fraction, 1.0)

    return progress


def warmup_cosine(progress: float, warmup: float = 0.01, final: float = 0.0, start: float = 0.0) -> float:
    """The LR factor at `progress`: linear warm-up from `start` to 1 over the first `warmup`
    fraction, then a cosine from 1 down to `final` at the end of the budget (the one-cycle shape of
    the RNNPose code: start 0.1, 1e-5 -> 1e-4)."""
    if warmup > 0 and progress < warmup:
        return max(start + (1.0 - start) * progress / warmup, 1e-3)
    x = (progress - warmup) / max(1.0 - warmup, 1e-12)
    return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * min(max(x, 0.0), 1.0)))


class BudgetSchedule(LambdaLR):
    """Warm-up and cosine decay over whichever budget of the trainer ends first (stepped every step).

    Args:
        optimizer: the optimiser.
        trainer: the Lightning trainer whose `max_steps` / `max_time` set the budget.
        warmup: fraction of the budget for the linear warm-up (RNNPose code: 1%).
        final: the LR factor at the end of the budget.
        start: the LR factor the warm-up starts from (RNNPose code: 0.1).
    """

    def __init__(self, optimizer: torch.optim.Optimizer, trainer, warmup: float = 0.01, final: float = 0.0,
                 start: float = 0.0) -> None:
        if not 0 <= warmup < 1 or not 0 <= final <= 1 or not 0 <= start <= 1:
            raise ValueError(f"warmup must be in [0, 1), final and start in [0, 1], got {warmup}, {final}, {start}")
        progress = budget_progress(trainer)
        self.warmup, self.final, self.start = warmup, final, start
        super().__init__(optimizer, lambda step: warmup_cosine(progress(step), warmup, final, start))
