"""What an evaluation reports of acceptance: how many refined poses were accepted (metrics.json's
`acceptance`, the log) and, per instance, the decision and the scores (per_instance.csv)."""

from __future__ import annotations

from torch import Tensor
from torchmetrics.aggregation import SumMetric

from .base import PoseScorer


class AcceptanceCount:
    """Accepted and scored instances of an evaluation (instances with an initial pose), for a
    refiner with `scorer`; `record` is None for a refiner without one. The counts are torchmetrics
    sums, synchronised across ranks like the evaluation's pose-error metric."""

    def __init__(self, scorer: PoseScorer | None, sync_on_compute: bool = False) -> None:
        self.scorer = scorer
        self.instances = SumMetric(sync_on_compute=sync_on_compute)
        self.accepted = SumMetric(sync_on_compute=sync_on_compute)
        for count in (self.instances, self.accepted):
            count.update(0)  # an evaluation of no instance reports zeros

    def update(self, out, has_init: Tensor) -> None:
        """`out`: a `PatchRefinement`; `has_init B` bool: instances the initial estimator found."""
        if self.scorer is None or out.accepted is None:
            return
        has_init = has_init.bool().cpu()
        self.instances.update(has_init.sum())
        self.accepted.update((out.accepted.cpu() & has_init).sum())

    def record(self) -> dict | None:
        """`{"scorer", "margin", "instances", "accepted", "rejected", "accepted_percent"}` summed
        over the ranks of a distributed evaluation (all ranks call it), None without a scorer."""
        if self.scorer is None:
            return None
        instances, accepted = int(self.instances.compute()), int(self.accepted.compute())
        return {"scorer": self.scorer.name, "margin": float(self.scorer.margin), "instances": instances,
                "accepted": accepted, "rejected": instances - accepted,
                "accepted_percent": 100.0 * accepted / instances if instances else None}


def acceptance_columns(out, b: int) -> dict:
    """per_instance.csv's `accepted`, `score_init`, `score` of sample `b` (empty without a scorer,
    or `out` None: a sample that was not refined)."""
    if out is None or out.accepted is None:
        return {"accepted": "", "score_init": "", "score": ""}
    return {"accepted": bool(out.accepted[b]), "score_init": float(out.score_init[b]), "score": float(out.score[b])}
