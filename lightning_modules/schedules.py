"""Learning-rate schedules over a training budget.

A run ends at `trainer.max_steps` or at `trainer.max_time`, whichever comes first; a schedule laid
out over `max_steps` alone never anneals in a run that the clock stops early (the quickstart's
2000-step cosine used to end near its peak). `budget_progress` is the fraction of the budget
spent, the larger of the two fractions, so the schedule reaches its end whichever budget binds.

`StretchableSchedule` drives a schedule by the fraction of the training done, so that a run
resumed with a larger `trainer.max_steps` goes on from the learning rate it had and stretches what
is left of its schedule to the new end (instead of Lightning's restored cosine, whose `T_max`
stays the old one and whose LR climbs back up after the old last step).

Every schedule is called as `schedule(optimizer, trainer, **settings)`: `CosineSchedule` and
`BudgetSchedule` read the length of the training from the trainer.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from lightning.pytorch.callbacks import Timer
from torch.optim.lr_scheduler import CosineAnnealingLR, LambdaLR, LRScheduler


def training_steps(trainer) -> int:
    """The number of steps of `trainer`'s training (max_steps, or max_epochs' worth of steps), at least 1."""
    return max(1, int(trainer.estimated_stepping_batches))


def budget_progress(trainer) -> Callable[[int], float]:
    """`progress(step)`: the fraction of `trainer`'s budget spent at `step`, in [0, 1]."""
    max_steps = training_steps(trainer)
    timer = next((cb for cb in trainer.callbacks if isinstance(cb, Timer)), None)
    budget_s = None if timer is None or timer._duration is None else float(timer._duration)

    def progress(step: int) -> float:
        fraction = step / max_steps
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


class CosineSchedule(CosineAnnealingLR):
    """Cosine annealing over all training steps (`trainer.estimated_stepping_batches`), no warm-up.

    Args:
        optimizer: the optimiser.
        trainer: the Lightning trainer whose number of steps is the schedule's length.
        eta_min: the learning rate at the end.
    """

    def __init__(self, optimizer: torch.optim.Optimizer, trainer, eta_min: float = 0.0) -> None:
        super().__init__(optimizer, T_max=training_steps(trainer), eta_min=eta_min)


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


class StretchableSchedule(LRScheduler):
    """`schedule`, laid out over the `end` steps of the training, as a function of the fraction
    of the training done, `progress(step)` (stepped every step).

    The fraction is `step / end` in a run that keeps its length. A run resumed at step `s0` with
    another end `E` (a larger `trainer.max_steps`) goes on from the fraction `p0` it had reached:
    `progress(s) = p0 + (s - s0) (1 - p0) / (E - s0)`, so the learning rate continues from its
    value at `s0` and reaches the schedule's final value at `E`. A run that had reached its end
    (the LR at its final value, often 0) goes on from `p0 = s0 / E` instead: the LR a run laid out
    over `E` steps has at `s0`, annealed to the final value at `E`. Past its end the schedule stays
    at its final value. The stretch is part of the state (`segment`), so a later resume with the
    same end repeats it exactly.

    Args:
        schedule: a `CosineAnnealingLR` (its `eta_min`; `T_max` is replaced by the progress) or a
            `LambdaLR` such as `BudgetSchedule` (its factor at `progress * end`).
        end: the step at which the schedule ends (`training_steps(trainer)`).
    """

    def __init__(self, schedule: CosineAnnealingLR | LambdaLR, end: int) -> None:
        if not isinstance(schedule, (CosineAnnealingLR, LambdaLR)):
            raise TypeError(f"cannot stretch a {type(schedule).__name__}: a CosineAnnealingLR or a LambdaLR")
        self.schedule, self.end = schedule, max(int(end), 1)
        self.segment = (0, 0.0, self.end)  # (first step, progress there, step where it reaches 1)
        super().__init__(schedule.optimizer)

    def progress(self, step: int) -> float:
        start, at_start, end = self.segment
        return min(at_start + max(step - start, 0) * (1.0 - at_start) / max(end - start, 1), 1.0)

    def get_lr(self) -> list[float]:
        p = self.progress(self.last_epoch)
        if isinstance(self.schedule, CosineAnnealingLR):
            eta = self.schedule.eta_min
            return [eta + (base - eta) * 0.5 * (1.0 + math.cos(math.pi * p)) for base in self.base_lrs]
        return [base * factor(p * self.end) for base, factor in zip(self.base_lrs, self.schedule.lr_lambdas)]

    def state_dict(self) -> dict:
        state = {key: value for key, value in self.__dict__.items() if key not in ("optimizer", "schedule")}
        state["schedule"] = self.schedule.state_dict()
        return state

    def load_state_dict(self, state_dict: dict) -> None:
        state = dict(state_dict)
        if "segment" not in state:  # saved by the schedule alone: it ran over its own length
            self.schedule.load_state_dict(state)
            old_end = getattr(self.schedule, "T_max", self.end)
            self.last_epoch, self.segment = int(state["last_epoch"]), (0, 0.0, int(old_end))
        else:
            self.schedule.load_state_dict(state.pop("schedule"))
            end = self.end
            self.__dict__.update(state)
            self.end, self.segment = end, tuple(self.segment)
        if self.segment[2] != self.end:  # resumed with another length: stretch what is left
            reached = self.progress(self.last_epoch)
            if reached >= 1.0:  # the schedule had ended: go on along the new length's curve
                reached = min(self.last_epoch / self.end, 1.0)
            self.segment = (self.last_epoch, reached, self.end)
            self._last_lr = self.get_lr()  # the optimiser (restored first) takes this step's LR
            for group, lr in zip(self.optimizer.param_groups, self._last_lr):
                group["lr"] = lr
