"""The map store: decoded maps by ``map_id``, in the main process.

``MapStore`` is the interface the routes use; ``MemoryMapStore`` is the embedded default (an LRU bounded
in bytes). A shared store (say Redis) would implement the same four methods over ``StoredMap.packed``.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class StoredMap:
    """What the service keeps per map: the metadata and the occupancy packed 8 cells a byte (what a worker
    needs to rebuild the grid; it is also all a remote store would have to hold)."""

    map_id: str
    width: int
    height: int
    free_fraction: float
    resolution: float | None
    packed: bytes

    @property
    def nbytes(self) -> int:
        return len(self.packed)

    def free(self) -> np.ndarray:
        bits = np.unpackbits(np.frombuffer(self.packed, dtype=np.uint8), count=self.width * self.height)
        return bits.reshape(self.height, self.width).astype(bool)

    @classmethod
    def from_free(cls, map_id: str, free: np.ndarray, resolution: float | None = None) -> StoredMap:
        h, w = free.shape
        return cls(map_id=map_id, width=int(w), height=int(h),
                   free_fraction=float(np.count_nonzero(free)) / free.size, resolution=resolution,
                   packed=np.packbits(free, axis=None).tobytes())


class MapStore(Protocol):
    def get(self, map_id: str) -> StoredMap | None: ...
    def put(self, item: StoredMap) -> bool: ...  # True when the map was new
    def delete(self, map_id: str) -> bool: ...
    @property
    def nbytes(self) -> int: ...


class MemoryMapStore:
    """An in-process LRU bounded by ``max_bytes`` (the newest map is always kept, even if larger)."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[str, StoredMap] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()  # routes decode in threads

    def get(self, map_id: str) -> StoredMap | None:
        with self._lock:
            item = self._items.get(map_id)
            if item is not None:
                self._items.move_to_end(map_id)
            return item

    def put(self, item: StoredMap) -> bool:
        with self._lock:
            if item.map_id in self._items:
                self._items.move_to_end(item.map_id)
                return False
            self._items[item.map_id] = item
            self._bytes += item.nbytes
            while self._bytes > self.max_bytes and len(self._items) > 1:
                _, old = self._items.popitem(last=False)
                self._bytes -= old.nbytes
            return True

    def delete(self, map_id: str) -> bool:
        with self._lock:
            item = self._items.pop(map_id, None)
            if item is None:
                return False
            self._bytes -= item.nbytes
            return True

    @property
    def nbytes(self) -> int:
        return self._bytes

    def __len__(self) -> int:
        return len(self._items)
