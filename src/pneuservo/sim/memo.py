"""A least-recently-used memo bounded by the bytes of array data it holds (a run's templates and tables, sim/run.py)."""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

__all__ = ["BoundedMemo"]


class BoundedMemo:
    """A least-recently-used memo holding at most ``max_bytes`` of array data."""

    def __init__(self, max_bytes: float) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[Any, tuple[Any, int]] = OrderedDict()
        self._bytes = 0

    def get(self, key: Any) -> Any:
        hit = self._items.get(key)
        if hit is None:
            return None
        self._items.move_to_end(key)
        return hit[0]

    def put(self, key: Any, value: Any, nbytes: int) -> None:
        if nbytes > self.max_bytes:
            return
        old = self._items.pop(key, None)
        if old is not None:
            self._bytes -= old[1]
        self._items[key] = (value, nbytes)
        self._bytes += nbytes
        while self._bytes > self.max_bytes:
            _, (_, dropped) = self._items.popitem(last=False)
            self._bytes -= dropped

    def __len__(self) -> int:
        return len(self._items)

    @property
    def nbytes(self) -> int:
        """Bytes held, as told by each :meth:`put`."""
        return int(self._bytes)

    def clear(self) -> None:
        self._items.clear()
        self._bytes = 0
