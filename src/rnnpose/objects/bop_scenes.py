"""BOP estimates matched to the instances of a dataset: the best row per (scene, image, object),
the instances a results file has an estimate for, and ground truth paired with estimates for the
metrics. The files themselves are read in `rnnpose.objects.bop_format`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from rnnpose.objects.bop_format import BopEstimate, BopResults, BopTarget, GtInstance, ImageObjectKey

log = logging.getLogger(__name__)


def best_estimates(estimates: Iterable[BopEstimate]) -> dict[ImageObjectKey, BopEstimate]:
    """The highest-score estimate per (scene, image, object); the first row wins ties."""
    best: dict[ImageObjectKey, BopEstimate] = {}
    for est in estimates:
        if est.key not in best or est.score > best[est.key].score:
            best[est.key] = est
    return best


def match_estimates(results: BopResults, keys: Iterable[ImageObjectKey]) -> dict[ImageObjectKey, BopEstimate]:
    """The best valid estimate (`best_estimates`) of each instance key that has one.

    `keys` holds one (scene, image, object) per instance, repeated for several instances of an
    object in an image. Logs one warning per rejected row (`path:line: reason`) and a summary
    line (rows read, instances matched, rows rejected). Raises ValueError when there are
    instances and no valid row matches any of them, naming the scene and object ids of both.
    """
    keys, best = list(keys), best_estimates(results.estimates)
    matched = {k: best[k] for k in keys if k in best}
    log_rejected(results)
    n_matched = sum(k in matched for k in keys)
    log.info("%s: %d rows read, %d of %d instances matched, %d rows rejected",
             results.path, results.rows_read, n_matched, len(keys), len(results.rejected))
    if keys and not matched:
        rejected = f" ({len(results.rejected)} of {results.rows_read} rows rejected)" if results.rejected else ""
        raise ValueError(
            f"{results.path}: no valid row matches an instance of the dataset{rejected}: the file's rows are for "
            f"scenes {_ids(best, 0)} and objects {_ids(best, 2)}, the dataset's instances for "
            f"scenes {_ids(keys, 0)} and objects {_ids(keys, 2)}"
        )
    return matched


def log_rejected(results: BopResults) -> None:
    """One warning per rejected row of a results file: `path:line: reason`."""
    for row in results.rejected:
        log.warning("%s", row)


def _ids(keys: Iterable[ImageObjectKey], field: int) -> list[int]:
    return sorted({k[field] for k in keys})


@dataclass(frozen=True)
class EvalPairs:
    """Ground truth paired with estimates, one row per GT instance (`P` rows).

    `obj_id` P int64; `T_gt`, `T_pred` P x 4 x 4 float64 (identity where missing);
    `valid` P bool (False: no estimate, which counts as wrong); `keys` the (scene, image, object).
    """

    keys: list[ImageObjectKey]
    obj_id: np.ndarray
    T_gt: np.ndarray
    T_pred: np.ndarray
    valid: np.ndarray


def pair_estimates_with_gt(
    scene_gts: Mapping[int, Mapping[int, list[GtInstance]]],
    estimates: Mapping[ImageObjectKey, BopEstimate],
    targets: Iterable[BopTarget] | None = None,
) -> EvalPairs:
    """One row per GT instance to evaluate, with the estimate of its image and object.

    `scene_gts` maps scene id to `read_scene_gt` output. With `targets`, only the targeted
    (scene, image, object) triples are evaluated; otherwise every annotated instance is.
    Objects with one instance per image only (as in LM-O and LINEMOD): several instances of
    one object in an image need a BOP-style matching this function does not do.
    """
    if targets is None:
        keys = [(s, im, g.obj_id) for s, gts in scene_gts.items() for im, inst in gts.items() for g in inst]
    else:
        keys = [t.key for t in targets]
    rows_gt, rows_pred, valid = [], [], []
    for scene_id, im_id, obj_id in keys:
        try:
            instances = [g for g in scene_gts[scene_id][im_id] if g.obj_id == obj_id]
        except KeyError:
            raise KeyError(f"no ground truth for scene {scene_id} image {im_id}") from None
        if len(instances) != 1:
            raise ValueError(
                f"scene {scene_id} image {im_id}: {len(instances)} instances of object {obj_id}; "
                "pairing supports exactly one instance per object"
            )
        rows_gt.append(instances[0].T_m2c)
        est = estimates.get((scene_id, im_id, obj_id))
        rows_pred.append(np.eye(4) if est is None else est.T_m2c)
        valid.append(est is not None)
    return EvalPairs(
        keys=keys,
        obj_id=np.asarray([k[2] for k in keys], dtype=np.int64),
        T_gt=np.asarray(rows_gt, dtype=np.float64).reshape(-1, 4, 4),
        T_pred=np.asarray(rows_pred, dtype=np.float64).reshape(-1, 4, 4),
        valid=np.asarray(valid, dtype=bool),
    )
