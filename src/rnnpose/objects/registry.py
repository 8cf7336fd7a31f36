"""The set of objects a DataModule, the model and the metrics agree on, indexed by `obj_index`."""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence

import torch

from rnnpose.objects.batch import ObjectBatch, object_key
from rnnpose.objects.model import ObjectModel


class ObjectRegistry(Sequence[ObjectModel]):
    """An ordered, immutable sequence of `ObjectModel` with unique names.

    Every object has the same number of surface points, so that the objects of a batch
    (`batch(obj_index)`) stack into one `ObjectBatch`. Evaluation points may differ in number per
    object.
    """

    def __init__(self, objects: Iterable[ObjectModel]):
        self._objects = tuple(objects)
        if not self._objects:
            raise ValueError("an ObjectRegistry needs at least one object")
        names = [o.name for o in self._objects]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"duplicate object names in registry: {duplicates}")
        counts = {o.name: o.num_points for o in self._objects}
        if len(set(counts.values())) != 1:
            raise ValueError(f"all objects need the same number of points, got {counts}")
        self._index = {n: i for i, n in enumerate(names)}
        self._diameters = torch.tensor([o.diameter for o in self._objects], dtype=torch.float32)
        self._keys = tuple(object_key(o) for o in self._objects)

    def __len__(self) -> int:
        return len(self._objects)

    def __getitem__(self, index: int) -> ObjectModel:  # type: ignore[override]
        if isinstance(index, slice):
            raise TypeError("use ObjectRegistry.subset(...) to select several objects")
        return self._objects[index]

    def __iter__(self) -> Iterator[ObjectModel]:
        return iter(self._objects)

    def __repr__(self) -> str:
        return f"ObjectRegistry({list(self.names)}, num_points={self.num_points})"

    def batch(self, obj_index: torch.Tensor | Sequence[int]) -> ObjectBatch:
        """The objects of a batch, `obj_index` (`B`) into this registry, on the host."""
        index = torch.as_tensor(obj_index).detach().to("cpu", torch.long).reshape(-1)
        if len(index) and not (0 <= int(index.min()) and int(index.max()) < len(self)):
            raise IndexError(f"obj_index {index.tolist()} out of range for a registry of {len(self)} objects")
        positions = index.tolist()
        return ObjectBatch.of([self._objects[i] for i in positions], index=index,
                              keys=tuple(self._keys[i] for i in positions))

    @property
    def names(self) -> list[str]:
        return [o.name for o in self._objects]

    def index(self, name: str) -> int:  # type: ignore[override]
        """Position of the object called `name`; KeyError naming the known objects otherwise."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"unknown object {name!r}; registry holds {self.names}") from None

    def get(self, name: str) -> ObjectModel:
        return self._objects[self.index(name)]

    def subset(self, names_or_indices: Iterable[str | int]) -> "ObjectRegistry":
        """A new registry with the chosen objects, in the given order."""
        return ObjectRegistry(self[self.index(k) if isinstance(k, str) else k] for k in names_or_indices)

    @property
    def num_points(self) -> int:
        return self._objects[0].num_points

    @property
    def diameters(self) -> torch.Tensor:
        """`num_obj` float32 diameters, metres (what the metrics are normalised by)."""
        return self._diameters

