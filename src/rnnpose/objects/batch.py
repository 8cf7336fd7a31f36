"""One value for the objects of a batch: what the refinement loop, the loss and the metrics need.

`ObjectRegistry.batch(obj_index)` builds it once per batch on the host; `.to(device)` moves its
tensors. The nearest symmetric twin of a pose is chosen here, by one rule, for the oracle, the
training targets and the metrics alike.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from rnnpose.geometry import Pose
from rnnpose.geometry.symmetry import closest_symmetric_pose
from rnnpose.objects.model import ObjectModel

# Model points (a prefix of the farthest-point ordered surface points, so spread over the whole
# object) whose mean displacement picks the nearest symmetric twin.
TWIN_POINTS = 256


def object_key(obj: ObjectModel) -> bytes:
    """A stable identity of an object: a digest of its name, surface points and diameter."""
    points = obj.points.detach().to("cpu", torch.float32).contiguous().numpy().tobytes()
    return hashlib.blake2b(points + repr((obj.name, tuple(obj.points.shape), obj.diameter)).encode(),
                           digest_size=16).digest()


@dataclass(frozen=True)
class ObjectBatch:
    """The objects of a batch of B samples.

    Attributes:
        models: the B `ObjectModel`s (meshes for the renderer, host points for the KPConv cache).
        keys: B stable object identities (`object_key`), e.g. for caches.
        index: `B` long positions in the registry the batch was drawn from.
        points: `B x N x 3` surface points (metres, farthest-point order).
        diameters: `B`; symmetric: `B` bool (ADD-S / closest-point losses for these).
        symmetries: `B x S x 4 x 4` symmetry transformations padded with the identity;
            symmetry_valid: `B x S` bool, the padding False.
        symmetric_index: host `long` indices of the symmetric samples (found without a device sync).
        symmetry_count: host `B` long, the number of symmetries of each sample (1: the identity).
    """

    models: tuple[ObjectModel, ...]
    keys: tuple[bytes, ...]
    index: Tensor
    points: Tensor
    diameters: Tensor
    symmetric: Tensor
    symmetries: Tensor
    symmetry_valid: Tensor
    symmetric_index: Tensor
    symmetry_count: Tensor

    @classmethod
    def of(cls, models: tuple[ObjectModel, ...] | list[ObjectModel], index: Tensor | None = None,
           keys: tuple[bytes, ...] | None = None) -> "ObjectBatch":
        """The batch of `models` (all with the same number of points)."""
        models = tuple(models)
        if not models:
            raise ValueError("an ObjectBatch needs at least one object")
        counts = {o.num_points for o in models}
        if len(counts) != 1:
            raise ValueError(f"the objects of a batch need the same number of points, got {sorted(counts)}")
        sets = [o.symmetries if o.symmetries is not None else torch.eye(4)[None] for o in models]
        S = max(len(s) for s in sets)
        symmetries = torch.eye(4).repeat(len(models), S, 1, 1)
        valid = torch.zeros(len(models), S, dtype=torch.bool)
        for i, s in enumerate(sets):
            symmetries[i, : len(s)] = s
            valid[i, : len(s)] = True
        symmetric = torch.tensor([o.symmetric for o in models], dtype=torch.bool)
        return cls(
            models=models,
            keys=tuple(object_key(o) for o in models) if keys is None else tuple(keys),
            index=torch.arange(len(models)) if index is None else index.detach().to("cpu", torch.long),
            points=torch.stack([o.points for o in models]),
            diameters=torch.tensor([o.diameter for o in models], dtype=torch.float32),
            symmetric=symmetric,
            symmetries=symmetries,
            symmetry_valid=valid,
            symmetric_index=symmetric.nonzero()[:, 0],
            symmetry_count=torch.tensor([len(s) for s in sets]),
        )

    def __len__(self) -> int:
        return len(self.models)

    @property
    def device(self) -> torch.device:
        return self.points.device

    def select(self, index: list[int]) -> "ObjectBatch":
        """The batch of the samples `index` (host positions, in that order)."""
        rows = torch.tensor(index, dtype=torch.long)
        on_device = {k: getattr(self, k)[rows.to(self.device)]
                     for k in ("points", "diameters", "symmetric", "symmetries", "symmetry_valid")}
        host_symmetric = torch.tensor([self.models[i].symmetric for i in index], dtype=torch.bool)
        return replace(self, models=tuple(self.models[i] for i in index), keys=tuple(self.keys[i] for i in index),
                       index=self.index[rows], symmetric_index=host_symmetric.nonzero()[:, 0],
                       symmetry_count=self.symmetry_count[rows], **on_device)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "ObjectBatch":
        """The batch with its point, diameter and symmetry tensors on `device` in `dtype` (floats only)."""
        floats = {k: getattr(self, k).to(device=device, dtype=dtype) for k in ("points", "diameters", "symmetries")}
        masks = {k: getattr(self, k).to(device=device) for k in ("symmetric", "symmetry_valid")}
        return replace(self, **floats, **masks)  # symmetric_index and symmetry_count stay on the host

    def nearest_twin(self, T_gt: Pose, T_ref: Pose) -> Pose:
        """The symmetric twin `T_gt @ S` of each sample's true pose nearest `T_ref` (the one rule).

        Every twin is a correct pose; a local refiner, its training targets and the rotation and
        translation errors aim at the one nearest the estimate. Asymmetric samples get `T_gt`.
        """
        sym = self.symmetric_index
        if not len(sym):
            return T_gt
        dtype = T_gt.dtype
        S = int(self.symmetry_count[sym].max())  # the padding of the symmetric samples only
        sym = sym.to(T_gt.device)
        twins = closest_symmetric_pose(T_gt[sym], T_ref[sym].to(dtype=dtype), self.symmetries[sym, :S].to(dtype),
                                       self.symmetry_valid[sym, :S], self.points[sym, :TWIN_POINTS].to(dtype))
        return Pose(T_gt.data.index_copy(0, sym, twins.data))
