"""The pose bus: fan-out of pose messages with latest-value semantics per subscriber.

A slow subscriber never slows the publisher or another subscriber: each subscription holds at
most the newest message per sensor, and an older unread one is replaced (and counted).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any


class Subscription:
    """Latest-value mailbox. Iterate it to receive messages in publish order per sensor."""

    def __init__(self, bus: PoseBus, sensor: str | None) -> None:
        self._bus = bus
        self.sensor = sensor
        self._latest: dict[str, dict[str, Any]] = {}
        self._event = asyncio.Event()
        self.replaced = 0
        self.closed = False

    def _offer(self, msg: dict[str, Any]) -> None:
        key = str(msg.get("sensor"))
        if self.sensor is not None and key != self.sensor:
            return
        if key in self._latest:
            self.replaced += 1
        self._latest[key] = msg
        self._event.set()

    async def get(self) -> dict[str, Any]:
        """Wait for and return the oldest pending sensor's newest message."""
        while not self._latest:
            if self.closed:
                raise StopAsyncIteration
            self._event.clear()
            await self._event.wait()
        key = next(iter(self._latest))
        return self._latest.pop(key)

    def close(self) -> None:
        self.closed = True
        self._bus._unsubscribe(self)
        self._event.set()

    def __aiter__(self) -> AsyncIterator[dict[str, Any]]:
        return self

    async def __anext__(self) -> dict[str, Any]:
        return await self.get()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PoseBus:
    """Publish pose messages (dicts, see :mod:`roompose.posemsg`) to any number of subscribers."""

    def __init__(self) -> None:
        self._subs: list[Subscription] = []
        self.published = 0

    def subscribe(self, sensor: str | None = None) -> Subscription:
        sub = Subscription(self, sensor)
        self._subs.append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)

    def publish(self, msg: dict[str, Any]) -> None:
        """Non-blocking; call from the event loop thread."""
        self.published += 1
        for sub in list(self._subs):
            sub._offer(msg)

    @property
    def subscribers(self) -> int:
        return len(self._subs)
