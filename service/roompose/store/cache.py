"""In-memory LRU of parsed rooms (and whatever was precomputed for them) keyed by checksum.

A checksum names one exact document, so an entry never goes stale: a new upload is a new key.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Generic, TypeVar

from roompose.core.room import Room

V = TypeVar("V")


class ChecksumLRU(Generic[V]):
    def __init__(self, size: int = 16) -> None:
        self.size = max(1, size)
        self._items: OrderedDict[str, V] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def get(self, checksum: str) -> V | None:
        item = self._items.get(checksum)
        if item is None:
            self.misses += 1
            return None
        self.hits += 1
        self._items.move_to_end(checksum)
        return item

    def put(self, checksum: str, value: V) -> None:
        self._items[checksum] = value
        self._items.move_to_end(checksum)
        while len(self._items) > self.size:
            self._items.popitem(last=False)

    def __contains__(self, checksum: object) -> bool:
        return checksum in self._items

    def __len__(self) -> int:
        return len(self._items)


class RoomCache(ChecksumLRU[Room]):
    """Parsed :class:`roompose.core.room.Room` objects by document checksum."""
