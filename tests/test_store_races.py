"""The room store's answers to a writer racing it, provoked deterministically on real databases.

Two service instances on one PostgreSQL can take the same next version of a room; the primary
key of ``room_versions`` refuses the second insert and the loser retries (``put_room``) or
answers :class:`Conflict` (``put_room_version``). No test with two real instances hits that
window reliably, so these tests put the other writer's row in the way themselves: out of band
before the write, or from a hook on the very connection just before the store's own insert.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from sqlalchemy import event, insert, select, update
from tests.helpers.service import box_room

from roompose.errors import Conflict
from roompose.store import RoomStore
from roompose.store import db as store_db
from roompose.store import schema as t


async def _versions(store: RoomStore) -> list[tuple[str, int, str]]:
    async with store.engine.connect() as conn:
        rows = (await conn.execute(
            select(t.room_versions.c.room_id, t.room_versions.c.version, t.room_versions.c.source)
            .order_by(t.room_versions.c.room_id, t.room_versions.c.version))).all()
    return [(str(r[0]), int(r[1]), str(r[2])) for r in rows]


async def _head(store: RoomStore, rid: str) -> int:
    async with store.engine.connect() as conn:
        v = await conn.scalar(select(t.rooms.c.version).where(t.rooms.c.id == rid))
    return int(v)


async def _plant_version(store: RoomStore, rid: str, version: int) -> None:
    """Another instance's version row, its ``rooms`` row not advanced (yet)."""
    _, doc = await store.get_room(rid)
    async with store.engine.begin() as conn:
        await conn.execute(insert(t.room_versions).values(
            room_id=rid, version=version, document=doc, checksum="other", source="other",
            created=store_db.now_utc()))


def _recorded_backoff(monkeypatch: pytest.MonkeyPatch, on_sleep: Any = None) -> tuple[
        list[float], list[int]]:
    """The store's back-off sleeps and the bounds of its random factor, recorded; the factor
    fixed at 1 + 2 and the sleeps not slept (``on_sleep`` runs in their place)."""
    sleeps: list[float] = []
    bounds: list[int] = []
    real_sleep = asyncio.sleep

    async def sleep(seconds: float, *args: Any, **kwargs: Any) -> None:
        sleeps.append(seconds)
        if on_sleep is not None:
            await on_sleep(len(sleeps))
        await real_sleep(0)

    def randbelow(n: int) -> int:
        bounds.append(n)
        return 2

    # The store module's own references only: the event loop and the drivers keep theirs.
    monkeypatch.setattr(store_db, "asyncio", _Namespace(asyncio, sleep=sleep))
    monkeypatch.setattr(store_db, "secrets", _Namespace(store_db.secrets, randbelow=randbelow))
    return sleeps, bounds


class _Namespace:
    """A module with some names replaced."""

    def __init__(self, module: Any, **replaced: Any) -> None:
        self._module = module
        self.__dict__.update(replaced)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)


async def test_put_room_retries_eight_times_with_a_growing_backoff_then_refuses(
        store: RoomStore, monkeypatch: pytest.MonkeyPatch) -> None:
    """Mutation survivors of ``put_room``'s retry loop (reached only by instances racing): the
    number of attempts (``range(8)``), the back-off ``0.01 · (attempt + 1) · (1 + randbelow(4))``
    and the final refusal's text. A version the store keeps colliding with (another writer's
    row whose ``rooms`` row never advances) makes every attempt fail: eight inserts, eight
    sleeps of 0.03, 0.06, … 0.24 s, then :class:`Conflict`, and nothing of the upload stored."""
    first = await store.put_room(box_room("race"))
    await _plant_version(store, "race", 2)
    sleeps, bounds = _recorded_backoff(monkeypatch)
    doc = box_room("race")
    doc["meta"] = {"mine": True}
    with pytest.raises(Conflict) as ei:
        await store.put_room(doc)
    assert str(ei.value) == "room 'race' is being written concurrently; retry"
    assert sleeps == pytest.approx([0.01 * (a + 1) * 3 for a in range(8)], rel=1e-12)
    assert bounds == [4] * 8
    assert await _versions(store) == [("race", 1, "upload"), ("race", 2, "other")]
    assert await _head(store, "race") == first.version == 1


async def test_put_room_retries_on_top_of_the_version_the_other_writer_took(
        store: RoomStore, monkeypatch: pytest.MonkeyPatch) -> None:
    """The loser of a race retries (``continue``, not ``break`` or ``return``) and lands on the
    version after the winner's: the other writer's ``rooms`` row advances during the first
    back-off, the second attempt stores version 3 and answers it."""
    await store.put_room(box_room("race"))
    await _plant_version(store, "race", 2)

    async def winner_commits(n: int) -> None:
        if n == 1:
            async with store.engine.begin() as conn:
                await conn.execute(update(t.rooms).where(t.rooms.c.id == "race").values(version=2))

    sleeps, _ = _recorded_backoff(monkeypatch, winner_commits)
    got = await store.put_room(box_room("race"), source="upload")
    assert (got.id, got.version) == ("race", 3)
    assert sleeps == pytest.approx([0.03], rel=1e-12)
    assert await _versions(store) == [("race", 1, "upload"), ("race", 2, "other"),
                                      ("race", 3, "upload")]
    assert await _head(store, "race") == 3
    info, _ = await store.get_room("race")
    assert (info.version, info.checksum) == (3, got.checksum)


@contextmanager
def _other_writer_inserts_first(store: RoomStore) -> Iterator[list[str]]:
    """Just before the store's first insert into ``room_versions``, the same row is inserted on
    the same connection: the state another instance's committed insert leaves. Yields the
    statements so seen (one)."""
    seen: list[str] = []

    def before(conn: Any, cursor: Any, statement: str, parameters: Any, context: Any,
               executemany: bool) -> None:
        if not seen and statement.lstrip().upper().startswith("INSERT INTO ROOM_VERSIONS"):
            seen.append(statement)
            cursor.execute(statement, parameters)

    target = store.engine.sync_engine
    event.listen(target, "before_cursor_execute", before)
    try:
        yield seen
    finally:
        event.remove(target, "before_cursor_execute", before)


async def test_put_room_version_lost_to_another_writer_is_a_conflict(store: RoomStore) -> None:
    """Mutation survivor: ``put_room_version``'s refusal when the primary key, not its own check,
    catches the duplicate (another instance stored the same version between the check and the
    insert) — ``Conflict(None)`` passed, since no test got past the check. The transaction is
    rolled back whole: the room row it created is gone too."""
    await store.put_room_version(box_room("M"), room_id="m", version=1, source="vda5050")
    with _other_writer_inserts_first(store) as seen, pytest.raises(Conflict) as ei:
        await store.put_room_version(box_room("M", w=12.0), room_id="m", version=3,
                                     source="vda5050")
    assert len(seen) == 1
    assert str(ei.value) == "room m@3 is stored already"
    assert await _versions(store) == [("m", 1, "vda5050")]
    assert await _head(store, "m") == 1
    # On a new room as well (the branch that creates the rooms row).
    with _other_writer_inserts_first(store), pytest.raises(Conflict) as ei:
        await store.put_room_version(box_room("N"), room_id="n", version=2, source="vda5050")
    assert str(ei.value) == "room n@2 is stored already"
    assert await _versions(store) == [("m", 1, "vda5050")]
    assert [r.id for r in await store.list_rooms()] == ["m"]


async def test_a_sensor_row_inserted_by_another_instance_first_gets_this_write(
        store: RoomStore) -> None:
    """Mutation survivors (untested): ``_upsert_sensor``'s fallback update after its insert
    lost to another instance's (the same new sensor's row inserted between this update, which
    matched nothing, and this insert). The other writer's row appears right after the update;
    the insert fails inside its savepoint, the fallback update writes this store's values into
    that row, and only into it (another sensor's row keeps its room)."""
    await store.put_room(box_room("B"))
    await store.put_room(box_room("C"))
    await store.set_active_room("fl-other", "c", 1)
    planted: list[str] = []

    def after(conn: Any, cursor: Any, statement: str, parameters: Any, context: Any,
              executemany: bool) -> None:
        if (not planted and statement.lstrip().upper().startswith("UPDATE SENSOR_STATE")
                and cursor.rowcount == 0):
            planted.append(statement)
            conn.execute(insert(t.sensor_state).values(
                sensor="fl-new", room_id=None, room_version=None, updated=store_db.now_utc()))

    target = store.engine.sync_engine
    event.listen(target, "after_cursor_execute", after)
    try:
        await store.set_active_room("fl-new", "b", 1)
    finally:
        event.remove(target, "after_cursor_execute", after)
    assert len(planted) == 1
    new = await store.sensor_record("fl-new")
    assert new is not None and (new.room_id, new.room_version) == ("b", 1)
    other = await store.sensor_record("fl-other")
    assert other is not None and (other.room_id, other.room_version) == ("c", 1)
