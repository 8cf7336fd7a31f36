"""Acceptance: a refined pose is returned only where the scorer finds that it explains the image
better than the initial pose, by more than the scorer's margin; otherwise the initial pose is
returned, exactly, and the result says so.

    accepted = refinement usable  and  score(T_refined) > score(T_init) + margin

A refinement that failed (no usable estimate) is a rejected one: the initial pose is returned;
only where the initial pose shows nothing of the object either does the sample stay failed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from rnnpose.objects.model import ObjectModel

from .base import PoseScorer


@dataclass(frozen=True)
class Choice:
    """What acceptance chose, per sample: `T_m2c B x 4 x 4` (the refined pose where `accepted`,
    else the initial one), `failed B` (neither pose usable), `accepted B` bool, `score_init B`
    and `score B` (of the returned pose), on the devices and dtypes of the inputs."""

    T_m2c: Tensor
    failed: Tensor
    accepted: Tensor
    score_init: Tensor
    score: Tensor


def choose(scorer: PoseScorer, images: Tensor, K: Tensor, objects: Sequence[ObjectModel], T_init: Tensor,
           T_refined: Tensor, failed: Tensor) -> Choice:
    """Acceptance of a batch: `images B x 3 x H x W` in [0, 1] (or `B x H x W x 3`), their
    `K B x 3 x 3`, one object per sample, `T_init` and `T_refined B x 4 x 4`, `failed B` bool
    (the refinement gave no usable estimate). Both poses of a sample are scored on the same view."""
    B = T_init.shape[0]
    if not (len(objects) == B == T_refined.shape[0] == failed.shape[0] == K.shape[0] == images.shape[0]):
        raise ValueError(f"choose: {len(objects)} objects, {images.shape[0]} images, {K.shape[0]} K, "
                         f"{B} initial and {T_refined.shape[0]} refined poses, {failed.shape[0]} flags; "
                         "need one of each per sample")
    scores = np.full((B, 2), scorer.worst)
    for b in range(B):
        poses = torch.stack([T_init[b], T_refined[b]]).detach().cpu().double()
        if bool(failed[b]):
            scores[b, 0] = scorer.score(images[b], K[b], objects[b], poses[0])
        else:
            scores[b] = scorer.score_poses(images[b], K[b], objects[b], poses)
    init_shown = torch.from_numpy(scores[:, 0] > scorer.worst).to(failed.device)
    accepted = ~failed.bool() & torch.from_numpy(scores[:, 1] > scores[:, 0] + scorer.margin).to(failed.device)
    T_m2c = torch.where(accepted[:, None, None], T_refined, T_init)
    chosen = np.where(accepted.cpu().numpy(), scores[:, 1], scores[:, 0])
    return Choice(T_m2c, failed.bool() & ~init_shown, accepted,
                  torch.from_numpy(scores[:, 0]), torch.from_numpy(chosen))


def accept_refinements(scorer: PoseScorer, refined, images: Tensor, K: Tensor, T_init: Tensor,
                       objects: Sequence[ObjectModel]):
    """A refiner's `PatchRefinement` after acceptance: `T_m2c` and `failed` as `choose` decides,
    with `accepted`, `score_init` and `score` filled in (the trajectory and loop output kept)."""
    choice = choose(scorer, images, K, objects, T_init, refined.T_m2c, refined.failed)
    device = refined.T_m2c.device
    return replace(refined, T_m2c=choice.T_m2c, failed=choice.failed, accepted=choice.accepted,
                   score_init=choice.score_init.to(device), score=choice.score.to(device))
