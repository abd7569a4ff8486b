"""The one in-memory cache policy of the numeric layer: bounded, least recently used, keyed by content.

Keys are built from what determines the cached value (a model's content hash, sizes, options),
never from ``id()`` of an object (ids are reused after garbage collection, so an ``id`` key can
return another object's entry). Thread-safe; a value is computed outside the lock, so two threads
asking for the same missing key may both compute it (the first stored wins, both results are equal).
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

__all__ = ["BoundedCache"]

V = TypeVar("V")


class BoundedCache(Generic[V]):
    """At most ``maxsize`` entries; the least recently used one is dropped first.

    Parameters
    ----------
    maxsize : int
        Entries kept (compiled functions are large: keep this small, e.g. 8–64).
    """

    def __init__(self, maxsize: int):
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._data: OrderedDict[Hashable, V] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable, make: Callable[[], V]) -> V:
        """The cached value for ``key``, made by ``make()`` (and stored) when missing."""
        with self._lock:
            if key in self._data:
                self._data.move_to_end(key)
                return self._data[key]
        value = make()
        with self._lock:
            if key in self._data:        # another thread stored it meanwhile: keep one
                self._data.move_to_end(key)
                return self._data[key]
            self._data[key] = value
            while len(self._data) > self.maxsize:
                self._data.popitem(last=False)
        return value

    def clear(self) -> None:
        with self._lock:
            self._data.clear()

    def __len__(self) -> int:
        return len(self._data)

    def __reduce__(self):   # a cache travels empty (its values may hold compiled objects)
        return (BoundedCache, (self.maxsize,))
