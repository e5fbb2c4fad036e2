"""The pose bus: fan-out of pose messages with latest-value semantics per subscriber.

A slow subscriber never slows the publisher or another subscriber: each subscription holds at
most the newest message per sensor, and an older unread one is replaced (and counted).
"""

from __future__ import annotations

from collections.abc import AsyncIterator

from roompose.poses.mailbox import Mailbox, MailboxClosed
from roompose.poses.message import PoseMessage


class Subscription:
    """One subscriber's mailbox. Iterate it to receive messages in publish order per sensor."""

    def __init__(self, bus: PoseBus, sensor: str | None) -> None:
        self._bus = bus
        self.sensor = sensor
        self._box: Mailbox[str, PoseMessage] = Mailbox()

    @property
    def replaced(self) -> int:
        return self._box.superseded

    @property
    def closed(self) -> bool:
        return self._box.closed

    def _offer(self, msg: PoseMessage) -> None:
        if self.sensor is None or msg.sensor == self.sensor:
            self._box.put(msg.sensor, msg)

    async def get(self) -> PoseMessage:
        """Wait for and return the oldest pending sensor's newest message."""
        try:
            return (await self._box.get())[1]
        except MailboxClosed:
            raise StopAsyncIteration from None

    def close(self) -> None:
        self._bus._unsubscribe(self)
        self._box.close()

    def __aiter__(self) -> AsyncIterator[PoseMessage]:
        return self

    async def __anext__(self) -> PoseMessage:
        return await self.get()

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PoseBus:
    """Publish :class:`PoseMessage` values to any number of subscribers."""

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

    def publish(self, msg: PoseMessage) -> None:
        """Non-blocking; call from the event loop thread."""
        self.published += 1
        for sub in list(self._subs):
            sub._offer(msg)

    @property
    def subscribers(self) -> int:
        return len(self._subs)
