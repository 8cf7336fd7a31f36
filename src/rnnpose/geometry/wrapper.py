"""Base class of the geometric value types: a tensor ``data ... x D`` with batch shape ``data.shape[:-1]``.

Modelled on pixloc's ``TensorWrapper``: a value type, not an ``nn.Module``. Indexing, device /
dtype moves, ``stack`` and ``cat`` act on the batch dimensions and return the same subclass.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import torch
from torch import Tensor

__all__ = ["TensorWrapper"]


class TensorWrapper:
    """Wraps ``data ... x D``; subclasses set ``_dim = D``."""

    _dim: int = 0

    def __init__(self, data: Tensor):
        if not isinstance(data, Tensor):
            raise TypeError(f"{type(self).__name__} expects a torch.Tensor, got {type(data).__name__}")
        if data.ndim == 0 or data.shape[-1] != self._dim:
            raise ValueError(f"{type(self).__name__} data must be ... x {self._dim}, got shape {tuple(data.shape)}")
        self._data = data

    @property
    def data(self) -> Tensor:
        """The underlying ``... x D`` tensor."""
        return self._data

    @property
    def shape(self) -> torch.Size:
        """Batch shape ``data.shape[:-1]``."""
        return self._data.shape[:-1]

    @property
    def dtype(self) -> torch.dtype:
        return self._data.dtype

    @property
    def device(self) -> torch.device:
        return self._data.device

    def __len__(self) -> int:
        if not self.shape:
            raise TypeError(f"len() of an unbatched {type(self).__name__}")
        return self.shape[0]

    def __getitem__(self, index) -> Self:
        if not self.shape:
            raise IndexError(f"cannot index an unbatched {type(self).__name__}")
        if isinstance(index, tuple) and any(i is Ellipsis for i in index):
            raise IndexError("Ellipsis indexing is ambiguous on a wrapper; index batch dims explicitly")
        return type(self)(self._data[index])

    def __setitem__(self, index, value: Self) -> None:
        self._data[index] = value.data

    def to(self, *args, **kwargs) -> Self:
        return type(self)(self._data.to(*args, **kwargs))

    def double(self) -> Self:
        return type(self)(self._data.double())

    def float(self) -> Self:
        return type(self)(self._data.float())

    def detach(self) -> Self:
        return type(self)(self._data.detach())

    def clone(self) -> Self:
        return type(self)(self._data.clone())

    def reshape(self, *shape: int) -> Self:
        """Reshape the batch dimensions."""
        if len(shape) == 1 and isinstance(shape[0], (tuple, list, torch.Size)):
            shape = tuple(shape[0])
        return type(self)(self._data.reshape(*shape, self._dim))

    def unsqueeze(self, dim: int) -> Self:
        """Insert a batch dimension (``dim`` counts batch dims only; negative counts from the end)."""
        d = dim if dim >= 0 else len(self.shape) + 1 + dim
        return type(self)(self._data.unsqueeze(d))

    def expand(self, *shape: int) -> Self:
        if len(shape) == 1 and isinstance(shape[0], (tuple, list, torch.Size)):
            shape = tuple(shape[0])
        return type(self)(self._data.expand(*shape, self._dim))

    @classmethod
    def stack(cls, items: Sequence[Self], dim: int = 0) -> Self:
        """Stack along a new batch dimension ``dim`` (non-negative)."""
        return cls(torch.stack([x.data for x in items], dim=dim))

    @classmethod
    def cat(cls, items: Sequence[Self], dim: int = 0) -> Self:
        """Concatenate along an existing batch dimension ``dim`` (non-negative)."""
        return cls(torch.cat([x.data for x in items], dim=dim))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(shape={tuple(self.shape)}, dtype={self.dtype}, device={self.device})"
