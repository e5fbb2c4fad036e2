"""The lease SQL on a real, throw-away PostgreSQL database: one holder at a time, a new fencing
number per hand-over, no renewal of an expired lease, a local deadline before the database's."""

from __future__ import annotations

import asyncio
import time

from sqlalchemy.ext.asyncio import create_async_engine
from tests.helpers.service import require_pg, throwaway_pg

from roompose.cluster.leases import LeaseStore


async def test_a_sensor_has_one_holder_and_changes_hands_with_a_new_fence() -> None:
    require_pg()
    async with throwaway_pg() as url:
        engine = create_async_engine(url)
        try:
            a = LeaseStore(engine, "a", "http://a", lease_s=1.0, margin_s=0.3)
            b = LeaseStore(engine, "b", "http://b", lease_s=1.0, margin_s=0.3)
            await a.create()
            await b.create()
            t0 = time.monotonic()
            ra = await a.tick({}, ["fl-1", "fl-2"])
            assert set(ra.held) == {"fl-1", "fl-2"}
            lease = ra.held["fl-1"]
            # The local deadline is the lease minus the margin, counted from before the round.
            assert t0 < lease.valid_until_mono <= time.monotonic() + 1.0 - 0.3
            rb = await b.tick({}, ["fl-1"])
            assert rb.held == {}
            assert rb.owners == {"fl-1": "a", "fl-2": "a"}
            assert {i.id for i in rb.live} == {"a", "b"}
            # a renews fl-1 and gives fl-2 up: b can take fl-2 at once, with the next fence.
            ra = await a.tick(ra.held, [])
            await a.release(ra.held["fl-2"])
            rb = await b.tick({}, ["fl-2"])
            assert rb.held["fl-2"].fence == ra.held["fl-2"].fence + 1
            # a stops renewing: fl-1 passes to b only after a's lease has expired, and a's
            # own deadline had passed before that.
            held_a = {"fl-1": ra.held["fl-1"]}
            while (rb := await b.tick(rb.held, ["fl-1"])).held.keys() == {"fl-2"}:
                await asyncio.sleep(0.05)
            assert not held_a["fl-1"].valid()
            assert rb.held["fl-1"].fence == held_a["fl-1"].fence + 1
            # a, waking up, cannot renew what b now holds.
            assert (await a.tick(held_a, [])).held == {}
        finally:
            await engine.dispose()


async def test_the_lapse_instants_read_are_never_early() -> None:
    """A round started just after the instant ``tick`` gave for a lease or heartbeat finds it
    lapsed (so the loop, waking then, takes a dead instance's sensors at once); one started
    well before does not."""
    require_pg()
    async with throwaway_pg() as url:
        engine = create_async_engine(url)
        try:
            a = LeaseStore(engine, "a", "http://a", lease_s=1.0, margin_s=0.3)
            b = LeaseStore(engine, "b", "http://b", lease_s=1.0, margin_s=0.3)
            await a.create()
            ra = await a.tick({}, ["fl-1"])
            assert set(ra.held) == {"fl-1"}
            t0 = time.monotonic()
            rb = await b.tick({}, [])
            assert set(rb.heartbeat_lapse) == {"a", "b"} and set(rb.lease_lapse) == {"fl-1"}
            lapse = max(rb.lease_lapse["fl-1"], rb.heartbeat_lapse["a"])
            assert t0 < lapse <= time.monotonic() + 1.0
            # a is gone (renews no more). Well before the instant: still a's, a still live.
            await asyncio.sleep(max(0.0, lapse - 0.3 - time.monotonic()))
            early = await b.tick({}, ["fl-1"])
            assert early.held == {} and "a" in {i.id for i in early.live}
            # Just after it (the loop's slack): a is gone and fl-1 is b's in that round.
            await asyncio.sleep(max(0.0, lapse + 0.03 - time.monotonic()))
            late = await b.tick({}, ["fl-1"])
            assert [i.id for i in late.live] == ["b"]
            assert set(late.held) == {"fl-1"} and late.held["fl-1"].fence == 2
        finally:
            await engine.dispose()
