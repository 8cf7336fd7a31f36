"""Scores in BOP results: the scorer's value of each written pose as the row's `score` (the BOP
toolkit ranks hypotheses by it), and `hypotheses=scored`: the best-scoring row per image and object."""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from rnnpose.objects import BopEstimate

from .base import PoseScorer


def scored_rows(scorer: PoseScorer | None, rgb: np.ndarray, K: np.ndarray, rows: Sequence[BopEstimate],
                results: Sequence) -> list[BopEstimate]:
    """`rows` with `score` the scorer's value of their refined pose (`results`: `RefineResult`s)
    in the full frame `rgb` (each pose scored alone); unchanged without a scorer or where the
    refinement failed."""
    if scorer is None:
        return list(rows)
    return [row if result.failed else replace(row, score=scorer.score(rgb, K, result.object, result.T_m2c))
            for row, result in zip(rows, results)]


def best_scored(written: Sequence[tuple]) -> list[tuple]:
    """Of `(row, T_m2c, seconds)` triples, the one of highest `row.score` per (scene, image, object),
    in the order of their first appearance (the first wins ties)."""
    best: dict = {}
    for entry in written:
        key = entry[0].key
        if key not in best or entry[0].score > best[key][0].score:
            best[key] = entry
    return list(best.values())
