"""The lease and heartbeat tables (PostgreSQL only) and the one transaction an instance runs
per tick.

Expiry is compared only against the database's clock (``now()``), so instances need no
synchronised clocks; each instance fences itself by its own monotonic clock (see
:class:`Lease`). The fencing number grows by one every time a sensor changes hands.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from sqlalchemy import (
    BigInteger,
    Column,
    DateTime,
    MetaData,
    String,
    Table,
    bindparam,
    text,
)
from sqlalchemy.exc import DBAPIError
from sqlalchemy.ext.asyncio import AsyncConnection, AsyncEngine

from roompose.store.db import SCHEMA_LOCK_KEY

metadata = MetaData()

instances = Table(
    "roompose_instances",
    metadata,
    Column("id", String(128), primary_key=True),
    Column("url", String(512), nullable=False),
    Column("expires_at", DateTime(timezone=True), nullable=False),
)

sensor_leases = Table(
    "sensor_leases",
    metadata,
    Column("sensor", String(64), primary_key=True),
    Column("owner", String(128), nullable=True),
    Column("fence", BigInteger, nullable=False),
    Column("expires_at", DateTime(timezone=True), nullable=False),
)


@dataclass(frozen=True, slots=True)
class Lease:
    """A lease this instance holds: valid locally until ``valid_until_mono``.

    ``valid_until_mono`` = monotonic time *before* the renewing transaction began, plus the
    lease, minus the safety margin. The database's expiry was computed at a later instant
    (its ``now()``), so the local deadline always falls before anyone else can take the sensor,
    however long this process is frozen in between.
    """

    sensor: str
    fence: int
    valid_until_mono: float

    def valid(self, now_mono: float | None = None) -> bool:
        return (time.monotonic() if now_mono is None else now_mono) < self.valid_until_mono


@dataclass(frozen=True, slots=True)
class Instance:
    id: str
    url: str


@dataclass(frozen=True, slots=True)
class TickResult:
    """What one tick saw and got: the live instances, the leases now held, every owner.

    ``heartbeat_lapse`` (per live instance) and ``lease_lapse`` (per owned sensor) give the
    monotonic instant by which that heartbeat or lease has lapsed unless renewed: the
    database's time left, counted from after the read (so never early). The loop wakes up
    then instead of up to a round later, so the sensors of a dead instance are taken as soon
    as they are free.
    """

    live: tuple[Instance, ...]
    held: Mapping[str, Lease]
    owners: Mapping[str, str]
    heartbeat_lapse: Mapping[str, float] = field(default_factory=dict)
    lease_lapse: Mapping[str, float] = field(default_factory=dict)


_HEARTBEAT = text(
    "INSERT INTO roompose_instances (id, url, expires_at) "
    "VALUES (:me, :url, now() + make_interval(secs => :ttl)) "
    "ON CONFLICT (id) DO UPDATE SET url = EXCLUDED.url, expires_at = EXCLUDED.expires_at"
)
_LIVE = text(
    "SELECT id, url, extract(epoch FROM expires_at - now()) FROM roompose_instances "
    "WHERE expires_at > now() ORDER BY id"
)
# Rows of instances gone for a minute: kept that long only so the sensor list can name them.
_FORGET = text("DELETE FROM roompose_instances WHERE expires_at < now() - interval '60 seconds'")
_RENEW = text(
    "UPDATE sensor_leases SET expires_at = now() + make_interval(secs => :lease) "
    "WHERE owner = :me AND sensor IN :sensors AND expires_at > now() "
    "RETURNING sensor, fence"
).bindparams(bindparam("sensors", expanding=True))
_ACQUIRE = text(
    "INSERT INTO sensor_leases AS l (sensor, owner, fence, expires_at) "
    "VALUES (:sensor, :me, 1, now() + make_interval(secs => :lease)) "
    "ON CONFLICT (sensor) DO UPDATE SET owner = EXCLUDED.owner, fence = l.fence + 1, "
    "expires_at = EXCLUDED.expires_at "
    "WHERE l.owner IS NULL OR l.expires_at <= now() OR l.owner = EXCLUDED.owner "
    "RETURNING fence"
)
_RELEASE = text(
    "UPDATE sensor_leases SET owner = NULL, expires_at = now() "
    "WHERE sensor = :sensor AND owner = :me AND fence = :fence"
)
_OWNERS = text(
    "SELECT sensor, owner, extract(epoch FROM expires_at - now()) FROM sensor_leases "
    "WHERE owner IS NOT NULL AND expires_at > now()"
)
_LEAVE = text("DELETE FROM roompose_instances WHERE id = :me")


class LeaseStore:
    """The lease SQL on the store's engine (PostgreSQL)."""

    def __init__(self, engine: AsyncEngine, me: str, url: str, *, lease_s: float,
                 margin_s: float) -> None:
        if margin_s >= lease_s:
            raise ValueError("the fencing margin must be shorter than the lease")
        self.engine = engine
        self.me = me
        self.url = url
        self.lease_s = lease_s
        self.margin_s = margin_s

    async def create(self) -> None:
        async with self.engine.begin() as conn:
            await conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": SCHEMA_LOCK_KEY})
            await conn.run_sync(metadata.create_all)

    async def tick(self, held: Mapping[str, Lease], want: Iterable[str]) -> TickResult:
        """Heartbeat, renew what is held, try to acquire ``want`` (sensors not held yet).

        Returns the live instances *after* this heartbeat, so the caller's next placement
        includes itself. Leases that could not be renewed are simply absent from ``held``.
        """
        t0 = time.monotonic()
        until = t0 + self.lease_s - self.margin_s
        got: dict[str, Lease] = {}
        live: list[Instance] = []
        owners: dict[str, str] = {}
        hb_left: dict[str, float] = {}
        lease_left: dict[str, float] = {}
        # Own rows only: nobody else locks them unless they have expired, so a frozen instance
        # holding locks elsewhere cannot delay this instance's renewals.
        async with self.engine.begin() as conn:
            await self._guard(conn)
            await conn.execute(_HEARTBEAT, {"me": self.me, "url": self.url, "ttl": self.lease_s})
            if held:
                rows = await conn.execute(
                    _RENEW, {"me": self.me, "sensors": list(held), "lease": self.lease_s}
                )
                for sensor, fence in rows:
                    if held[sensor].fence == int(fence):
                        got[sensor] = Lease(sensor, int(fence), until)
            for i, u, left in await conn.execute(_LIVE):
                live.append(Instance(i, u))
                hb_left[i] = float(left)
            for s, o, left in await conn.execute(_OWNERS):
                owners[s] = o
                lease_left[s] = float(left)
        # ``now()`` is the transaction's start: the time left counted from here is an upper
        # bound, so a wake-up at these instants never comes before the lapse.
        t_read = time.monotonic()
        acquired = await self.acquire(w for w in want if w not in got)
        got.update(acquired)
        owners.update(dict.fromkeys(acquired, self.me))
        try:
            async with self.engine.begin() as conn:
                await self._guard(conn)
                await conn.execute(_FORGET)
        except DBAPIError:
            pass
        return TickResult(
            tuple(live), got, owners,
            heartbeat_lapse={i: t_read + left for i, left in hb_left.items()},
            lease_lapse={s: t_read + left for s, left in lease_left.items()},
        )

    async def acquire(self, sensors: Iterable[str]) -> dict[str, Lease]:
        """Take the sensors that are free (never owned, released or expired); the others are
        simply absent from the answer."""
        got: dict[str, Lease] = {}
        for sensor in sensors:
            # One short transaction each: a row still locked by a frozen previous owner (its
            # transaction open when it stopped) fails this one acquisition, not the round.
            t1 = time.monotonic()
            try:
                async with self.engine.begin() as conn:
                    await self._guard(conn)
                    fence = await conn.scalar(
                        _ACQUIRE, {"sensor": sensor, "me": self.me, "lease": self.lease_s}
                    )
            except DBAPIError:
                continue
            if fence is not None:
                got[sensor] = Lease(sensor, int(fence), t1 + self.lease_s - self.margin_s)
        return got

    async def _guard(self, conn: AsyncConnection) -> None:
        """Bound every lease transaction: wait at most a fraction of the lease for a row lock,
        and let the server end this session if this process freezes inside the transaction
        (which releases its locks, so the others are not blocked for as long as it sleeps)."""
        ms = int(self.lease_s * 1000 / 3)
        await conn.execute(text(f"SET LOCAL lock_timeout = {ms}"))
        await conn.execute(text(f"SET LOCAL statement_timeout = {2 * ms}"))
        await conn.execute(text(f"SET LOCAL idle_in_transaction_session_timeout = {ms}"))

    async def release(self, lease: Lease) -> None:
        """Give a sensor up at once (its session has already stopped), so the next owner
        need not wait out the lease."""
        async with self.engine.begin() as conn:
            await conn.execute(_RELEASE, {"sensor": lease.sensor, "me": self.me,
                                          "fence": lease.fence})

    async def leave(self, leases: Iterable[Lease]) -> None:
        """Orderly shutdown: release every lease and drop the heartbeat row."""
        async with self.engine.begin() as conn:
            for lease in leases:
                await conn.execute(_RELEASE, {"sensor": lease.sensor, "me": self.me,
                                              "fence": lease.fence})
            await conn.execute(_LEAVE, {"me": self.me})
