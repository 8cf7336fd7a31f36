"""`Period`: "every N steps or M minutes", the one rule of the callbacks that act during training
(the held-out evaluation, the newest checkpoint)."""

from __future__ import annotations

from time import monotonic

import lightning as L


class Period:
    """Due at every `every_n_train_steps`-th step, and once `every_n_minutes` of training have
    passed since it was last `restart`ed, whichever comes first (either may be None).

    Under DDP rank 0's clock decides for every rank (the ranks' clocks differ), so that all of
    them act at the same step; the step count is the same on every rank.
    """

    def __init__(self, every_n_train_steps: int | None = None, every_n_minutes: float | None = None) -> None:
        if every_n_train_steps is not None and every_n_train_steps < 1:
            raise ValueError(f"every_n_train_steps must be >= 1 (or null), got {every_n_train_steps}")
        if every_n_minutes is not None and not every_n_minutes > 0:
            raise ValueError(f"every_n_minutes must be > 0 (or null), got {every_n_minutes}")
        self.every_n_train_steps = None if every_n_train_steps is None else int(every_n_train_steps)
        self.every_n_seconds = None if every_n_minutes is None else 60.0 * float(every_n_minutes)
        self._start = monotonic()

    def restart(self) -> None:
        """Count the minutes from now (after the callback acted, or when training starts)."""
        self._start = monotonic()

    def due(self, trainer: L.Trainer) -> bool:
        """Whether the step that just ended is one to act at (every rank must call it)."""
        if self.every_n_train_steps is not None and trainer.global_step % self.every_n_train_steps == 0:
            return True
        if self.every_n_seconds is None:
            return False
        late = monotonic() - self._start >= self.every_n_seconds
        return bool(trainer.strategy.broadcast(late, src=0)) if trainer.world_size > 1 else late
