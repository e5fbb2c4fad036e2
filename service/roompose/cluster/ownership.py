"""The lease loop: heartbeat, place, release, renew, acquire — and start or stop sessions.

The loop is the only writer of :attr:`Ownership.held`. A sensor session is started only
after its lease is held and stopped *before* its lease is released; a lease that could not
be renewed is dropped locally as soon as its local deadline passes, even when the database is
unreachable (the session's own fence check has stopped sending by then anyway).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Protocol

from roompose.cluster.leases import Instance, Lease, LeaseStore, TickResult
from roompose.cluster.placement import place

log = logging.getLogger("roompose.cluster")

#: Woken this long after a heartbeat or lease could have lapsed (the database's clock and
#: ours agree only to within the round trip that read it).
LAPSE_SLACK_S = 0.03


class SessionHook(Protocol):
    """What ownership changes do to the service: start or stop one sensor's session."""

    async def start_session(self, sensor: str, fence: int) -> None: ...

    async def stop_session(self, sensor: str) -> None: ...

    def owners_seen(self, owners: Mapping[str, str]) -> None: ...


class Ownership:
    def __init__(self, leases: LeaseStore, sensors: Sequence[str], hook: SessionHook, *,
                 every_s: float) -> None:
        self.leases = leases
        self.me = leases.me
        self.sensors = tuple(sensors)
        self.hook = hook
        self.every_s = every_s
        self.held: dict[str, Lease] = {}
        self.live: tuple[Instance, ...] = ()
        self.owners: dict[str, str] = {}
        self.ticks = 0
        self.failures = 0
        self.last_error: str | None = None
        self.last_ok_mono: float | None = None
        #: the monotonic instant the next round could see a change (see ``_next_lapse``)
        self.next_lapse = math.inf

    # --- queries (any task) -------------------------------------------------------------

    def owns(self, sensor: str) -> bool:
        lease = self.held.get(sensor)
        return lease is not None and lease.valid()

    def fence(self, sensor: str) -> Callable[[], bool]:
        """The check a sensor session makes before every connect and request."""
        return lambda: self.owns(sensor)

    def owner_of(self, sensor: str) -> str | None:
        if self.owns(sensor):
            return self.me
        return self.owners.get(sensor)

    def url_of(self, instance: str) -> str | None:
        for i in self.live:
            if i.id == instance:
                return i.url
        return None

    # --- the loop ------------------------------------------------------------------------

    async def run(self) -> None:
        try:
            while True:
                t0 = time.monotonic()
                await self.step()
                # The next round is due after ``every_s`` or just after another instance's
                # heartbeat or a lease placed here lapses, whichever is first: a dead
                # instance's sensors are taken the moment they are free, not up to a round
                # later. (Renewals need only ``every_s``; waking earlier costs a round.)
                due = min(t0 + self.every_s, self.next_lapse + LAPSE_SLACK_S)
                await asyncio.sleep(max(0.05, due - time.monotonic()))
        finally:
            # Stopped (shutdown): each lease is released as soon as its own session has
            # stopped, so the next owner need not wait for the others nor the lease.
            await self._stop(list(self.held), "stopped", release=True)

    async def step(self) -> None:
        """One round; never raises for a database failure (it is retried next round)."""
        await self._drop_expired()
        want = self._wanted()
        await self._stop([s for s in self.held if s not in want], "handed over", release=True)
        tried = [s for s in want if s not in self.held]
        try:
            res = await self.leases.tick(self.held, tried)
        except Exception as exc:
            self._failed(exc)
            await self._drop_expired()
            self.next_lapse = math.inf
            return
        self.ticks += 1
        self.last_ok_mono = time.monotonic()
        self.live = res.live
        got = dict(res.held)
        # Placed again with the live list just read: the sensors of an instance whose
        # heartbeat lapsed (or, on joining, our own share) are taken in this round rather
        # than the next. Not those ``tick`` just failed to take: someone else holds them.
        late = [s for s in self._wanted() if s not in got and s not in tried]
        if late:
            try:
                got.update(await self.leases.acquire(late))
            except Exception as exc:  # the renewals above stand; these are tried next round
                self._failed(exc)
        self.owners = {**res.owners, **dict.fromkeys(got, self.me)}
        await self._stop([s for s in self.held if s not in got], "lease lost; session stopped")
        for sensor, lease in got.items():
            new = sensor not in self.held
            self.held[sensor] = lease
            if new:
                log.info("sensor %s: acquired (fence %d)", sensor, lease.fence)
                await self.hook.start_session(sensor, lease.fence)
        self.hook.owners_seen(self.owners)
        self.next_lapse = self._next_lapse(res)

    def _next_lapse(self, res: TickResult) -> float:
        """When the next round could change something: another instance's heartbeat lapses
        (the placement changes) or the lease of a sensor placed here but held elsewhere
        lapses (it can be taken). Leases of sensors placed elsewhere do not matter here."""
        others = [t for i, t in res.heartbeat_lapse.items() if i != self.me]
        wanted = self._wanted()
        leases = [t for s, t in res.lease_lapse.items() if s in wanted and s not in self.held]
        return min([*others, *leases], default=math.inf)

    def _wanted(self) -> set[str]:
        ids = [i.id for i in self.live]
        if self.me not in ids:
            return set()
        return {s for s, i in place(self.sensors, ids).items() if i == self.me}

    async def _drop_expired(self) -> None:
        now = time.monotonic()
        await self._stop([s for s, lease in self.held.items() if not lease.valid(now)],
                         "lease not renewed in time; session stopped")

    async def _stop(self, sensors: list[str], why: str, *, release: bool = False) -> None:
        """Stop these sessions all at once, and with ``release`` give each lease up as soon
        as its own session has stopped (stop first: the next owner may connect the moment
        it is released).

        At once, not one after the other: a session may take a moment to put its device in
        standby, and this loop has renewals to make before the other leases' deadlines.
        Dropped from ``held`` first, so their fence checks fail from now on.
        """
        leases = [self.held.pop(s) for s in sensors]

        async def one(lease: Lease) -> None:
            await self.hook.stop_session(lease.sensor)
            if release:
                try:
                    await asyncio.wait_for(self.leases.release(lease), self.leases.lease_s)
                except Exception as exc:  # it then expires on its own
                    self._failed(exc)
            level = logging.INFO if release else logging.WARNING
            log.log(level, "sensor %s: %s (fence %d)", lease.sensor, why, lease.fence)

        await asyncio.gather(*(one(lease) for lease in leases))

    def _failed(self, exc: BaseException) -> None:
        self.failures += 1
        self.last_error = f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
        log.warning("cluster: lease round failed: %s", self.last_error)

    async def leave(self) -> None:
        """Orderly shutdown: stop every session and release its lease at once, then drop the
        heartbeat row (the others place without this instance in their next round)."""
        await self._stop(list(self.held), "stopped", release=True)
        await self.leases.leave([])
