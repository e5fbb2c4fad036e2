"""The latest-value mailbox: one value per key, oldest key first, never blocking the writer.

Used wherever a fast producer meets a slower consumer and only the newest data matters: the
frame ring between a sensor and its worker (each frame its own key, bounded), each pose-bus
subscription (key = sensor) and the MQTT outbox (key = topic).
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict
from typing import Generic, TypeVar

K = TypeVar("K")
V = TypeVar("V")


class MailboxClosed(Exception):
    """``get`` on a closed, drained mailbox."""


class Mailbox(Generic[K, V]):
    """Keyed latest values; ``maxlen`` bounds the keys held (the oldest is evicted).

    ``superseded`` counts unread values replaced by a newer one of the same key, ``evicted``
    values dropped to keep within ``maxlen``; ``put`` returns whichever value it displaced.
    """

    def __init__(self, maxlen: int | None = None) -> None:
        if maxlen is not None and maxlen < 1:
            raise ValueError("mailbox size must be >= 1")
        self.maxlen = maxlen
        self._items: OrderedDict[K, V] = OrderedDict()
        self._event = asyncio.Event()
        self.pushed = 0
        self.superseded = 0
        self.evicted = 0
        self.closed = False

    @property
    def dropped(self) -> int:
        return self.superseded + self.evicted

    def put(self, key: K, value: V) -> V | None:
        """Store without waiting; returns the value it displaced, if any."""
        displaced = self._items.pop(key, None)
        if displaced is not None:
            self.superseded += 1
        elif self.maxlen is not None and len(self._items) >= self.maxlen:
            _k, displaced = self._items.popitem(last=False)
            self.evicted += 1
        self._items[key] = value
        self.pushed += 1
        self._event.set()
        return displaced

    def put_back(self, key: K, value: V) -> None:
        """Return an unsent value to the front unless a newer one of its key has arrived."""
        if key in self._items:
            self.superseded += 1
            return
        self._items[key] = value
        self._items.move_to_end(key, last=False)
        self._event.set()

    async def get(self) -> tuple[K, V]:
        """Wait for and take the oldest key's value; :class:`MailboxClosed` once closed and empty."""
        while not self._items:
            if self.closed:
                raise MailboxClosed
            self._event.clear()
            await self._event.wait()
        return self._items.popitem(last=False)

    def close(self) -> None:
        self.closed = True
        self._event.set()

    def clear(self) -> int:
        n = len(self._items)
        self._items.clear()
        return n

    def __len__(self) -> int:
        return len(self._items)
