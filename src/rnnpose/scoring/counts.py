"""What an evaluation reports of acceptance: how many refined poses were accepted (metrics.json's
`acceptance`, the log) and, per instance, the decision and the scores (per_instance.csv)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .base import PoseScorer


@dataclass
class AcceptanceCount:
    """Accepted and scored instances of an evaluation (instances with an initial pose), for a
    refiner with `scorer`; `record` is None for a refiner without one."""

    scorer: PoseScorer | None
    instances: int = 0
    accepted: int = 0

    @classmethod
    def of(cls, scorer: PoseScorer | None) -> "AcceptanceCount":
        return cls(scorer)

    def update(self, out, has_init: Tensor) -> None:
        """`out`: a `PatchRefinement`; `has_init B` bool: instances the initial estimator found."""
        if self.scorer is None or out.accepted is None:
            return
        has_init = has_init.bool().cpu()
        self.instances += int(has_init.sum())
        self.accepted += int((out.accepted.cpu() & has_init).sum())

    def record(self, world_size: int = 1) -> dict | None:
        """`{"scorer", "margin", "instances", "accepted", "rejected", "accepted_percent"}` summed
        over the ranks of a distributed evaluation (all ranks call it), None without a scorer."""
        if self.scorer is None:
            return None
        counts = torch.tensor([self.instances, self.accepted], dtype=torch.long)
        if world_size > 1:
            nccl = torch.distributed.get_backend() == "nccl"  # NCCL reduces CUDA tensors only
            counts = counts.cuda() if nccl else counts
            torch.distributed.all_reduce(counts)
        instances, accepted = (int(v) for v in counts)
        return {"scorer": self.scorer.name, "margin": float(self.scorer.margin), "instances": instances,
                "accepted": accepted, "rejected": instances - accepted,
                "accepted_percent": 100.0 * accepted / instances if instances else None}


def acceptance_columns(out, b: int) -> dict:
    """per_instance.csv's `accepted`, `score_init`, `score` of sample `b` (empty without a scorer)."""
    if out.accepted is None:
        return {"accepted": "", "score_init": "", "score": ""}
    return {"accepted": bool(out.accepted[b]), "score_init": float(out.score_init[b]), "score": float(out.score[b])}
