"""Neighbourhood pyramids of object models, built once per object.

The KPConv networks recompute their features at every step (their weights change), but the
levels and neighbourhoods they run on depend on the object's points alone. `PyramidCache`
builds each object's pyramid the first time it is seen and assembles batches from the stored
ones. Objects are recognised by their `ObjectBatch.keys` (digests of the host points taken when
the registry was built), so a lookup never waits for the device.
"""

from __future__ import annotations

from collections import OrderedDict

import torch

from rnnpose.models.kpconv_unet import ObjectPointNet, PointPyramid
from rnnpose.objects.batch import ObjectBatch


class PyramidCache:
    """Single-object pyramids keyed by (network settings, object key, device, dtype).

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

    def batch(self, net: ObjectPointNet, objects: ObjectBatch) -> PointPyramid:
        """The pyramid of the B objects for `net`, on the device and in the dtype of `objects.points`."""
        device, dtype = objects.points.device, objects.points.dtype
        pyramids = []
        for model, key in zip(objects.models, objects.keys, strict=True):
            item = (net.pyramid_settings, key, str(device), dtype)
            pyramid = self._items.get(item)
            if pyramid is None:
                points = model.points.to(device=device, dtype=dtype)[None]
                pyramid = net.build_object_pyramid(points, torch.tensor([model.diameter], device=device, dtype=dtype))
                self._items[item] = pyramid
                while len(self._items) > self.max_items:
                    self._items.popitem(last=False)
            self._items.move_to_end(item)
            pyramids.append(pyramid)
        return PointPyramid.cat(pyramids)
