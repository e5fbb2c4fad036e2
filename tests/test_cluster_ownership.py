"""The lease loop's stops, without a database: sessions stop all at once, each lease is given up
only after its own session has stopped, and its fence is closed before the stop begins."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping
from typing import Any

from roompose.cluster.leases import Lease
from roompose.cluster.ownership import Ownership

STOP_S = 0.3


class Hook:
    def __init__(self) -> None:
        self.own: Ownership | None = None
        self.stopped: dict[str, float] = {}
        self.owned_at_stop: dict[str, bool] = {}

    async def start_session(self, sensor: str, fence: int) -> None:
        pass

    async def stop_session(self, sensor: str) -> None:
        assert self.own is not None
        self.owned_at_stop[sensor] = self.own.owns(sensor)
        await asyncio.sleep(STOP_S)  # a session putting its device in standby
        self.stopped[sensor] = time.monotonic()

    def owners_seen(self, owners: Mapping[str, str]) -> None:
        pass


class Store:
    me = "a"
    lease_s = 3.0

    def __init__(self) -> None:
        self.released: dict[str, float] = {}
        self.left = False

    async def release(self, lease: Lease) -> None:
        self.released[lease.sensor] = time.monotonic()

    async def leave(self, leases: Any) -> None:
        self.left = True


async def test_leaving_stops_sessions_at_once_and_releases_each_after_its_stop() -> None:
    hook, store = Hook(), Store()
    own = Ownership(store, ["fl-1", "fl-2", "fl-3", "fl-4"], hook, every_s=0.5)  # type: ignore[arg-type]
    hook.own = own
    until = time.monotonic() + 10
    own.held = {s: Lease(s, 1, until) for s in own.sensors}
    t0 = time.monotonic()
    await own.leave()
    took = time.monotonic() - t0
    # Four 0.3 s stops one after the other took 1.2 s, with the renewals waiting behind them.
    assert took < 3 * STOP_S, took
    assert set(store.released) == set(own.sensors) and store.left and own.held == {}
    for s in own.sensors:
        assert store.released[s] >= hook.stopped[s]  # stopped, then released
        assert hook.owned_at_stop[s] is False  # no request once the stop has begun
