"""`PoseScorer`: how well an object rendered at a pose explains a photograph, without ground truth.

A scorer reads an RGB image, its intrinsics `K`, an object (`ObjectModel`: mesh, surface points,
diameter) and poses; it returns one float per pose, higher for a pose that explains the image
better. Scores of the poses passed in one `score_poses` call are computed on the same pixels and
compare with each other; `score` of a single pose is the same function of that pose alone.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from torch import Tensor

from rnnpose.objects.model import ObjectModel


class PoseScorer(ABC):
    """The interface of a pose scorer (`conf/scorer/`); subclasses implement `score_poses`."""

    name: str = "scorer"
    # Acceptance (`rnnpose.scoring.acceptance`): a refined pose must score above the initial one by
    # more than this, in the scorer's units; one value for every refiner.
    margin: float = 0.0

    @abstractmethod
    def score_poses(self, image: np.ndarray | Tensor, K: np.ndarray | Tensor, obj: ObjectModel,
                    T_m2c: np.ndarray | Tensor) -> np.ndarray:
        """Scores (`P` float64, higher is better) of object `obj` at the poses `T_m2c P x 4 x 4`
        (model to camera, metres) in `image` (`H x W x 3` uint8 or float in [0, 1], or a torch
        `3 x H x W` patch) with intrinsics `K 3 x 3`. A pose that shows nothing of the object in
        the image scores `self.worst`."""

    worst: float = -np.inf

    def score(self, image: np.ndarray | Tensor, K: np.ndarray | Tensor, obj: ObjectModel,
              T_m2c: np.ndarray | Tensor) -> float:
        """The score of one pose `T_m2c 4 x 4`."""
        return float(self.score_poses(image, K, obj, np.asarray(T_m2c, np.float64).reshape(1, 4, 4))[0])
