"""Neighbourhood pyramids of object models, built once per object.

The KPConv networks recompute their features at every step (their weights change), but the
levels and neighbourhoods they run on depend on the object's points alone. `PyramidCache`
builds each object's pyramid the first time it is seen and assembles batches from the stored
ones. Objects are recognised by a digest of their points taken on the host, so a lookup never
waits for the device; points that live on an accelerator are not cached (built as before).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Sequence

import torch

from rnnpose.models.kpconv_unet import ObjectPointNet, PointPyramid


def points_digest(points: torch.Tensor, diameter: float) -> bytes | None:
    """A key for an `N x 3` cloud and its diameter; None for points not in host memory."""
    if points.device.type != "cpu":
        return None
    data = points.detach().contiguous().numpy().tobytes()
    return hashlib.blake2b(data + repr((tuple(points.shape), str(points.dtype), float(diameter))).encode(),
                           digest_size=16).digest()


class PyramidCache:
    """Single-object pyramids keyed by (network settings, points digest, device, dtype).

    Args:
        max_items: pyramids kept; the least recently used goes first. A 2048-point object costs
            about 1 MB per network setting.
    """

    def __init__(self, max_items: int = 128) -> None:
        assert max_items >= 1
        self.max_items = max_items
        self._items: OrderedDict[tuple, PointPyramid] = OrderedDict()

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        self._items.clear()

    def batch(self, net: ObjectPointNet, host_points: Sequence[torch.Tensor], diameters: Sequence[float],
              device: torch.device, dtype: torch.dtype,
              digests: Sequence[bytes | None] | None = None) -> PointPyramid | None:
        """The pyramid of B objects for `net`: their host points (`N x 3` each, metres) and diameters.

        `digests`: their `points_digest`, when the caller serves several networks (computed here if
        None). Returns None when some object cannot be keyed (points not on the host): build it directly.
        """
        if digests is None:
            digests = [points_digest(p, d) for p, d in zip(host_points, diameters, strict=True)]
        if any(d is None for d in digests):
            return None
        pyramids = []
        for points, diameter, digest in zip(host_points, diameters, digests, strict=True):
            key = (net.pyramid_settings, digest, str(device), dtype)
            pyramid = self._items.get(key)
            if pyramid is None:
                p = points.to(device=device, dtype=dtype)[None]
                pyramid = net.build_object_pyramid(p, torch.tensor([diameter], device=device, dtype=dtype))
                self._items[key] = pyramid
                while len(self._items) > self.max_items:
                    self._items.popitem(last=False)
            self._items.move_to_end(key)
            pyramids.append(pyramid)
        return PointPyramid.cat(pyramids)
