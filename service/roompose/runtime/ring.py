"""A bounded ring buffer between a sensor task and its localizer: drop-oldest, drops counted.

The sensor side never waits: when the localizer falls behind, the oldest frame is dropped so
the pose that comes out is always about the newest data.
"""

from __future__ import annotations

import asyncio
from collections import deque
from typing import Generic, TypeVar

T = TypeVar("T")


class RingClosed(Exception):
    """``get`` on a closed, drained ring."""


class Ring(Generic[T]):
    def __init__(self, size: int) -> None:
        if size < 1:
            raise ValueError("ring size must be >= 1")
        self.size = size
        self._items: deque[T] = deque()
        self._event = asyncio.Event()
        self.pushed = 0
        self.dropped = 0
        self.closed = False

    def put(self, item: T) -> T | None:
        """Append without waiting; returns the dropped oldest item when full."""
        dropped = None
        if len(self._items) >= self.size:
            dropped = self._items.popleft()
            self.dropped += 1
        self._items.append(item)
        self.pushed += 1
        self._event.set()
        return dropped

    async def get(self) -> T:
        while not self._items:
            if self.closed:
                raise RingClosed
            self._event.clear()
            await self._event.wait()
        return self._items.popleft()

    def close(self) -> None:
        self.closed = True
        self._event.set()

    def clear(self) -> int:
        n = len(self._items)
        self._items.clear()
        return n

    def __len__(self) -> int:
        return len(self._items)
