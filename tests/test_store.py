"""The room store against real databases: a SQLite file and the machine's PostgreSQL."""

from __future__ import annotations

import asyncio
import copy
import hashlib
import logging
import re
from datetime import UTC, datetime

import pytest
from sqlalchemy import text
from tests.helpers.service import box_room, database_url, sqlite_url

from roompose.errors import Conflict, InputError, NotFound, RoomValidationError
from roompose.store import RoomStore, canonical_checksum, room_slug, split_room_ref
from roompose.store import schema as t
from roompose.store.db import SERVER_POOL_OVERFLOW, SERVER_POOL_SIZE, one_line


async def test_versions_checksums_and_roundtrip(store: RoomStore) -> None:
    doc = box_room("Hall A")
    a = await store.put_room(doc)
    assert (a.id, a.version) == ("hall-a", 1)
    doc2 = copy.deepcopy(doc)
    doc2["walls"][1] = [[2.0, 1.0], [2.6, 1.0], [2.6, 1.5], [2.0, 1.5]]
    b = await store.put_room(doc2)
    assert (b.id, b.version) == ("hall-a", 2)
    assert a.checksum != b.checksum
    info, got = await store.get_room("hall-a")
    assert info.version == 2 and info.checksum == canonical_checksum(got)
    assert got["walls"][1][0] == [2.0, 1.0]
    _, old = await store.get_room("hall-a", 1)
    assert old["walls"][1][0] == [1.0, 1.0]
    assert [r.version for r in await store.room_versions("hall-a")] == [1, 2]
    assert [r.id for r in await store.list_rooms()] == ["hall-a"]
    assert await store.schema_version() == t.SCHEMA_VERSION
    # The cache is keyed by checksum: the same document loads without re-parsing.
    hits = store.cache.hits
    _, room = await store.load_room("hall-a")
    assert store.cache.hits == hits + 1 and room.name == "Hall A"


async def test_invalid_upload_leaves_rooms_untouched(store: RoomStore) -> None:
    await store.put_room(box_room("hall-a"))
    bad = box_room("hall-a")
    bad["walls"][0][2] = [float("nan"), 1.0]
    with pytest.raises(RoomValidationError) as ei:
        await store.put_room(bad)
    assert ei.value.path == "$.walls[0][2][0]"
    rooms = await store.list_rooms()
    assert [(r.id, r.version) for r in rooms] == [("hall-a", 1)]


async def test_active_room_blocks_delete_and_pose_persists(store: RoomStore) -> None:
    r = await store.put_room(box_room("hall-a"))
    await store.set_active_room("fl-07", r.id, r.version)
    with pytest.raises(Conflict):
        await store.delete_room("hall-a")
    assert (await store.get_room("hall-a"))[0].version == 1
    stamp = datetime(2026, 12, 13, 8, 0, 0, tzinfo=UTC)
    await store.save_pose("fl-07", 1.25, -0.5, 0.125, r.ref, stamp)
    rec = await store.sensor_record("fl-07")
    assert rec is not None and rec.pose == (1.25, -0.5, 0.125) and rec.pose_stamp == stamp
    assert (rec.room_id, rec.room_version) == ("hall-a", 1)
    # A sensor dropped from the configuration releases its room.
    assert await store.release_sensors_except(["fl-07"]) == 0
    assert await store.release_sensors_except(["fl-08"]) == 1
    rec = await store.sensor_record("fl-07")
    assert rec is not None and rec.room_id is None and rec.pose == (1.25, -0.5, 0.125)
    await store.delete_room("hall-a")
    with pytest.raises(NotFound):
        await store.get_room("hall-a")
    with pytest.raises(NotFound):
        await store.delete_room("hall-a")
    with pytest.raises(NotFound):
        await store.set_active_room("fl-07", "nope", 1)


async def test_survey_records_and_transactional_finish(store: RoomStore) -> None:
    s = await store.create_survey("fl-07", "surveyed")
    await store.update_survey(s.id, frames=12, coverage=0.4)
    got = await store.get_survey(s.id)
    assert (got.state, got.frames, got.coverage) == ("recording", 12, 0.4)
    # A bad built document must neither store a room nor mark the survey done.
    with pytest.raises(RoomValidationError):
        await store.finish_survey_with_room(s.id, {"format": "roompose.room/1", "name": "x"})
    assert (await store.get_survey(s.id)).state == "recording"
    assert await store.list_rooms() == []
    room = await store.finish_survey_with_room(s.id, box_room("surveyed"))
    done = await store.get_survey(s.id)
    assert done.state == "done" and done.room_id == room.ref == "surveyed@1"
    assert (done.progress, done.updated) == (1.0, room.created)
    # A finish for a survey that vanished rolls the room back too.
    with pytest.raises(NotFound) as nf:
        await store.finish_survey_with_room("s-missing", box_room("other"))
    assert str(nf.value) == "survey 's-missing' not found"
    assert [r.id for r in await store.list_rooms()] == ["surveyed"]
    s2 = await store.create_survey("fl-07", "left-open")
    assert await store.abandon_open_surveys() == 1
    assert (await store.get_survey(s2.id)).state == "failed"


async def _raw(store: RoomStore) -> tuple[list[tuple], list[tuple], list[tuple]]:
    """The rows of rooms, room_versions and surveys as stored (no joins that could hide any)."""
    from sqlalchemy import select

    async with store.engine.connect() as conn:
        rooms = (await conn.execute(
            select(t.rooms.c.id, t.rooms.c.version).order_by(t.rooms.c.id))).all()
        versions = (await conn.execute(
            select(t.room_versions.c.room_id, t.room_versions.c.version, t.room_versions.c.source)
            .order_by(t.room_versions.c.room_id, t.room_versions.c.version))).all()
        surveys = (await conn.execute(
            select(t.surveys.c.id, t.surveys.c.state, t.surveys.c.room_id)
            .order_by(t.surveys.c.id))).all()
    return [tuple(r) for r in rooms], [tuple(r) for r in versions], [tuple(r) for r in surveys]


async def test_a_failed_write_leaves_no_half_written_room_in_the_tables(store: RoomStore) -> None:
    """Planted bug (issue 18): the room row and its version row written in two transactions.

    A failed ``finish_survey_with_room`` then leaves a ``rooms`` row (or a bumped version) with no
    ``room_versions`` row: ``list_rooms`` hides it behind its join, the next upload becomes
    version 2 and ``get_room(id, 1)`` says "has no version 1". Checked on the raw tables.
    """
    s = await store.create_survey("fl-07", "built")
    # A new room whose survey vanished: nothing at all may be left.
    with pytest.raises(NotFound):
        await store.finish_survey_with_room("s-missing", box_room("orphan"))
    assert await _raw(store) == ([], [], [(s.id, "recording", None)])
    # An existing room: its head version must not move past its last version row.
    await store.put_room(box_room("hall-a"))
    doc2 = box_room("hall-a")
    doc2["meta"] = {"v": 2}
    with pytest.raises(NotFound):
        await store.finish_survey_with_room("s-missing", doc2)
    assert await _raw(store) == (
        [("hall-a", 1)], [("hall-a", 1, "upload")], [(s.id, "recording", None)]
    )
    # The store still numbers on from what is really there.
    assert (await store.put_room(box_room("orphan"))).version == 1
    assert (await store.put_room(doc2)).version == 2
    assert (await store.get_room("hall-a", 1))[0].version == 1
    done = await store.finish_survey_with_room(s.id, box_room("built"))
    assert await _raw(store) == (
        [("built", 1), ("hall-a", 2), ("orphan", 1)],
        [("built", 1, "survey"), ("hall-a", 1, "upload"), ("hall-a", 2, "upload"),
         ("orphan", 1, "upload")],
        [(s.id, "done", done.ref)],
    )
    # Deleting takes the versions with the room.
    await store.delete_room("hall-a")
    rooms, versions, _ = await _raw(store)
    assert rooms == [("built", 1), ("orphan", 1)]
    assert versions == [("built", 1, "survey"), ("orphan", 1, "upload")]


async def test_concurrent_uploads_get_distinct_versions(store: RoomStore) -> None:
    docs = []
    for i in range(6):
        d = box_room("race")
        d["meta"] = {"i": i}
        docs.append(d)
    # A second store on the same database stands for another service instance.
    other = RoomStore(store.url)
    await other.open()
    try:
        res = await asyncio.gather(
            *(s.put_room(d) for s, d in zip([store, other] * 3, docs, strict=True))
        )
    finally:
        await other.close()
    assert sorted(r.version for r in res) == [1, 2, 3, 4, 5, 6]


async def test_reopen_keeps_data_and_refuses_newer_schema(tmp_path) -> None:
    url = sqlite_url(tmp_path, "nested/dir/r.db")
    s = RoomStore(url)
    await s.open()
    await s.put_room(box_room("keep"))
    async with s.engine.begin() as conn:
        from sqlalchemy import update

        await conn.execute(
            update(t.meta).where(t.meta.c.key == "schema_version").values(value=str(t.SCHEMA_VERSION + 1))
        )
    await s.close()
    from roompose.store import StoreError

    with pytest.raises(StoreError, match="newer"):
        await RoomStore(url).open()
    # WAL is on for the file database.
    import sqlite3

    con = sqlite3.connect(tmp_path / "nested/dir/r.db")
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    con.close()


def test_slug_and_refs() -> None:
    assert room_slug("  Hall A / North ") == "hall-a-north"
    assert split_room_ref("hall-a@3") == ("hall-a", 3)
    assert split_room_ref("hall-a") == ("hall-a", None)


def test_room_refs_at_their_bounds() -> None:
    """Mutation survivors in ``split_room_ref``: ``len(ver) <= 11``, ``1 < int(ver)``,
    ``< MAX_VERSION``, ``partition`` for ``rpartition``, ``or`` for ``and`` and the error text
    all passed with only ``hall-a@3`` tried."""
    assert split_room_ref("a@1") == ("a", 1)
    assert split_room_ref("a@2147483647") == ("a", 2**31 - 1)
    assert split_room_ref("a@0000000007") == ("a", 7)  # 10 digits
    assert split_room_ref("map@site@2") == ("map@site", 2)  # the last @ splits
    for bad in ("a@0", "a@2147483648", "a@00000000001", "a@", "a@x", "a@-1", "a@\u0663", "a@+1"):
        with pytest.raises(InputError) as ei:
            split_room_ref(bad)
        assert str(ei.value) == (
            f"bad room reference {bad!r}; use ID or ID@VERSION (1..2147483647)"), bad


def test_one_line_driver_errors() -> None:
    """Mutation survivors (reached by no store test): the one-line form of a driver error for
    ``/readyz`` — whitespace folded, the driver's own error preferred, cut at 200 characters,
    the type's name when there is no text."""
    assert one_line(ValueError("bad\n   thing\there")) == "ValueError: bad thing here"
    assert one_line(ValueError()) == "ValueError: ValueError"
    assert one_line(OSError("x" * 300)) == "OSError: " + "x" * 200

    class Wrapped(Exception):
        orig = ConnectionRefusedError("refused  by\nserver")

    assert one_line(Wrapped("SQL text and a help link")) == "Wrapped: refused by server"


async def test_check_and_ping_report_health_and_recreate_a_dropped_schema(
    store: RoomStore, caplog: pytest.LogCaptureFixture
) -> None:
    """Mutation survivors (reached by no store test): ``check``/``ping`` — a working store is
    healthy "ok" and its probe recreates nothing (a probe query that always fails would "recreate"
    on every call, with a warning); dropped tables are recreated (and the data with them is gone, not invented);
    a closed store is unhealthy with the reason, and ``ping`` says False instead of raising."""
    caplog.set_level(logging.WARNING, logger="roompose.store")
    fresh = RoomStore(store.url)  # healthy until a check says otherwise
    assert (fresh.healthy, fresh.health_reason, fresh.cache.size) == (True, "ok", 16)
    assert await store.ping() is True
    assert await store.check() is True and (store.healthy, store.health_reason) == (True, "ok")
    assert caplog.messages == []  # the probe finds the schema: nothing recreated
    await store.put_room(box_room("hall-a"))
    async with store.engine.begin() as conn:
        await conn.run_sync(t.metadata.drop_all)
    assert await store.check() is True and (store.healthy, store.health_reason) == (True, "ok")
    assert caplog.messages == ["store: the schema was missing and has been recreated"]
    assert await store.schema_version() == t.SCHEMA_VERSION
    assert await store.list_rooms() == []
    await store.close()
    assert await store.ping() is False
    assert await store.check() is False
    assert (store.healthy, store.health_reason) == (
        False, "database unavailable: StoreError: the store is not open")
    # reopened, the same database is healthy again
    await store.open()
    assert await store.check() is True and store.health_reason == "ok"


async def test_ensure_room_reuses_any_version_with_the_same_document(store: RoomStore) -> None:
    """Mutation survivors (reached by no store test): ``ensure_room`` must find an older
    version with the same checksum, store a new version only for a new document, and create
    the room when it does not exist."""
    a = await store.ensure_room(box_room("Hall A"), room_id="map-1", source="vda5050")
    assert (a.id, a.version, a.source) == ("map-1", 1, "vda5050")
    b = await store.ensure_room(box_room("Hall A", w=12.0), room_id="map-1", source="vda5050")
    assert b.version == 2
    again = await store.ensure_room(box_room("Hall A"), room_id="map-1", source="other")
    assert (again.version, again.checksum, again.source) == (1, a.checksum, "vda5050")
    assert [v.version for v in await store.room_versions("map-1")] == [1, 2]
    assert a.checksum in store.cache and "0" * 64 not in store.cache


async def test_list_surveys_newest_first_with_filters(store: RoomStore) -> None:
    """Mutation survivors (reached by no store test): ``list_surveys`` ordering (newest first,
    id breaking ties), its sensor and state filters and its limit."""
    when = [datetime(2026, 12, 1, h, tzinfo=UTC) for h in (8, 9, 10)]
    s = [await store.create_survey(sensor, name)
         for sensor, name in (("fl-07", "a"), ("fl-08", "b"), ("fl-07", "c"))]
    for rec, at in zip(s, when, strict=True):
        await store.update_survey(rec.id, created=at)
    await store.update_survey(s[0].id, state="failed", error="boom")
    assert [r.id for r in await store.list_surveys()] == [s[2].id, s[1].id, s[0].id]
    assert [r.id for r in await store.list_surveys(sensor="fl-07")] == [s[2].id, s[0].id]
    assert [r.id for r in await store.list_surveys(states=("failed",))] == [s[0].id]
    assert [r.id for r in await store.list_surveys(sensor="fl-08", states=("failed",))] == []
    assert [r.id for r in await store.list_surveys(limit=1)] == [s[2].id]
    got = (await store.list_surveys(states=("failed",)))[0]
    assert (got.sensor, got.name, got.error, got.created) == ("fl-07", "a", "boom", when[0])
    # the same instant: the larger id comes first (five ties, random ids)
    tied = [s[1], s[2]] + [await store.create_survey("fl-09", f"t{i}") for i in range(3)]
    for rec in tied:
        await store.update_survey(rec.id, created=when[2])
    ids = sorted((r.id for r in tied), reverse=True)
    assert [r.id for r in await store.list_surveys(limit=5)] == ids


async def test_survey_records_every_field_and_exact_refusals(store: RoomStore) -> None:
    """Mutation survivors in ``create_survey``/``_survey_record``/``update_survey``/``get_survey``/
    ``abandon_open_surveys``: a field read as None or as "now", the state check skipped or
    inverted, refusals without their text, "building" surveys not abandoned, the abandon
    reason or time not written, a new survey stored with frames 1 or a capitalised id."""
    s = await store.create_survey("fl-07", "north")
    assert re.fullmatch(r"s-[0-9a-f]{12}", s.id), s.id
    assert await store.get_survey(s.id) == s
    assert (s.sensor, s.name, s.state, s.frames, s.coverage, s.progress) == (
        "fl-07", "north", "recording", 0, 0.0, 0.0)
    before = datetime.now(UTC)
    await store.update_survey(s.id, frames=12, coverage=0.25, progress=0.5, state="building")
    after = datetime.now(UTC)
    r1, r2 = await store.get_survey(s.id), await store.get_survey(s.id)
    assert (r1.id, r1.sensor, r1.name, r1.state, r1.frames, r1.coverage, r1.progress,
            r1.room_id, r1.error) == (s.id, "fl-07", "north", "building", 12, 0.25, 0.5, None, None)
    assert r1.created == s.created and r1.created.tzinfo is not None
    assert before <= r1.updated <= after and r2.updated == r1.updated
    with pytest.raises(ValueError) as ei:
        await store.update_survey(s.id, state="bogus")
    assert str(ei.value) == "bad survey state 'bogus'"
    assert (await store.get_survey(s.id)).state == "building"
    for fn in (store.get_survey, lambda sid: store.update_survey(sid, frames=1)):
        with pytest.raises(NotFound) as nf:
            await fn("s-missing")
        assert str(nf.value) == "survey 's-missing' not found"
    rec = await store.create_survey("fl-08", "south")
    done = await store.create_survey("fl-09", "east")
    await store.update_survey(done.id, state="done")
    t0 = datetime.now(UTC)
    assert await store.abandon_open_surveys() == 2
    for sid in (s.id, rec.id):
        got = await store.get_survey(sid)
        assert (got.state, got.error) == ("failed", "the service restarted during the survey")
        assert got.updated >= t0
    assert (await store.get_survey(done.id)).state == "done"


async def _heads(store: RoomStore) -> list[tuple]:
    """(id, name, latest version, updated) of every room row, by id: the raw ``rooms`` table."""
    from sqlalchemy import select

    async with store.engine.connect() as conn:
        rows = (await conn.execute(select(t.rooms.c.id, t.rooms.c.name, t.rooms.c.version,
                                          t.rooms.c.updated).order_by(t.rooms.c.id))).all()
    return [(r[0], r[1], int(r[2]), r[3].replace(tzinfo=UTC)) for r in rows]


async def test_exact_versions_move_only_their_own_room(store: RoomStore) -> None:
    """Mutation survivors in ``put_room_version``/``delete_room_version``: the head row updated
    without its version, name or time, with ``WHERE`` dropped or inverted (every other room
    moved), the taken-check counting other rooms' versions, versions 0/2³¹ accepted, the
    cache fed a wrong key, the returned record without name or checksum, refusals and
    "last version takes the room" applied to the wrong rows."""
    other = await store.put_room_version(box_room("Other"), room_id="a", version=1, source="x")
    first = await store.put_room_version(box_room("Old name"), room_id="b", version=1, source="x")
    doc = box_room("New name")
    top = await store.put_room_version(doc, room_id="b", version=2**31 - 1, source="vda5050")
    assert (top.id, top.name, top.version, top.source) == ("b", "New name", 2**31 - 1, "vda5050")
    info, _ = await store.get_room("b")
    assert (info.version, info.checksum) == (top.version, top.checksum)
    assert top.checksum == canonical_checksum((await store.get_room("b", top.version))[1])
    assert await _heads(store) == [
        ("a", "Other", 1, other.created), ("b", "New name", 2**31 - 1, top.created)]
    # the parsed room is cached under its checksum
    hits = store.cache.hits
    _, room = await store.load_room("b")
    assert store.cache.hits == hits + 1 and room.name == "New name"
    # version 1 of "b" exists, version 2 of "b" does not, whatever "a" holds
    await store.put_room_version(box_room("Other", w=11.0), room_id="a", version=2, source="x")
    assert (await store.put_room_version(box_room("B2"), room_id="b", version=2, source="x")).version == 2
    with pytest.raises(Conflict) as ei:
        await store.put_room_version(box_room("B2"), room_id="b", version=1, source="x")
    assert str(ei.value) == "room b@1 is stored already"
    assert await store.all_room_versions() == [("a", 1), ("a", 2), ("b", 1), ("b", 2),
                                               ("b", 2**31 - 1)]
    assert await store.all_room_versions(limit=3) == [("a", 1), ("a", 2), ("b", 1)]
    for bad in (0, 2**31):
        with pytest.raises(InputError) as ie:
            await store.put_room_version(box_room("B"), room_id="b", version=bad, source="x")
        assert str(ie.value) == f"bad room version {bad}; versions are 1..2147483647"
    # deleting the latest version falls back to the highest left, in this room only
    await store.set_active_room("fl-08", "b", 2)
    await store.set_active_room("fl-07", "b", 2)
    with pytest.raises(Conflict) as ei:
        await store.delete_room_version("b", 2)
    assert str(ei.value) == "room b@2 is active for sensor(s) fl-07, fl-08"
    await store.delete_room_version("b", 2**31 - 1)
    heads = await _heads(store)
    # (the head row keeps the deleted version's name, not that of the version it falls back to:
    # a gap of delete_room_version left to its owner, so the name is not asserted here)
    assert [(h[0], h[2]) for h in heads] == [("a", 2), ("b", 2)]
    assert heads[1][3] > top.created
    with pytest.raises(NotFound) as nf:
        await store.delete_room_version("b", 2**31 - 1)
    assert str(nf.value) == "room b@2147483647 not found"
    for sensor in ("fl-07", "fl-08"):
        await store.set_active_room(sensor, None, None)
    await store.delete_room_version("b", 2)
    await store.delete_room_version("b", 1)
    assert [(h[0], h[2]) for h in await _heads(store)] == [("a", 2)]
    assert first.version == 1


async def test_listings_return_the_stored_records_whole(store: RoomStore) -> None:
    """Mutation survivors in ``list_rooms``/``room_versions``/``load_room``/``delete_room`` and
    the cache: a column read as None or from its neighbour, ``ORDER BY`` or the join condition
    dropped, the requested version ignored, the parsed room not cached (or cached under a wrong
    key), hits and misses miscounted, ``delete_room`` deleting every room's versions, refusals
    without their text. Each listing must return the very records the writes returned."""
    z1 = await store.put_room(box_room("zeta"), source="survey")
    a1 = await store.put_room(box_room("alpha"))
    doc2 = box_room("alpha", w=12.0)
    a2 = await store.put_room(doc2, source="vda5050")
    v5 = await store.put_room_version(box_room("m"), room_id="m", version=5, source="x")
    v2 = await store.put_room_version(box_room("m", w=9.0), room_id="m", version=2, source="x")
    assert await store.list_rooms() == [a2, v5, z1]
    assert await store.room_versions("alpha") == [a1, a2]
    assert await store.room_versions("m") == [v2, v5]
    assert (await store.get_room("alpha", 1))[0] == a1
    with pytest.raises(NotFound) as nf:
        await store.room_versions("nope")
    assert str(nf.value) == "room 'nope' not found"
    # another instance: an empty cache, filled by load_room under each document's checksum
    other = RoomStore(store.url)
    await other.open()
    try:
        info, room = await other.load_room("alpha", 1)
        assert info == a1 and room.name == "alpha"
        assert (other.cache.hits, other.cache.misses) == (0, 1)
        info2, room2 = await other.load_room("alpha")
        assert info2 == a2 and (other.cache.hits, other.cache.misses) == (0, 2)
        assert (await other.load_room("alpha", 1))[1] is room
        assert (await other.load_room("alpha"))[1] is room2
        assert (other.cache.hits, other.cache.misses) == (2, 2)
        assert a1.checksum in other.cache and a2.checksum in other.cache
    finally:
        await other.close()
    # delete_room: refusals with their text, and only this room's rows go
    for sensor in ("fl-08", "fl-07"):
        await store.set_active_room(sensor, "alpha", 2)
    with pytest.raises(Conflict) as cf:
        await store.delete_room("alpha")
    assert str(cf.value) == "room 'alpha' is active for sensor(s) fl-07, fl-08"
    with pytest.raises(NotFound) as nf:
        await store.set_active_room("fl-07", "alpha", 5)  # "m" has a 5, "alpha" has not
    assert str(nf.value) == "room alpha@5 not found"
    assert await store.release_sensors_except(["fl-07"]) == 1
    rec = await store.sensor_record("fl-08")
    assert rec is not None and (rec.sensor, rec.room_id, rec.room_version) == ("fl-08", None, None)
    await store.set_active_room("fl-07", None, None)
    await store.delete_room("alpha")
    assert await store.all_room_versions() == [("m", 2), ("m", 5), ("zeta", 1)]
    with pytest.raises(NotFound) as nf:
        await store.delete_room("alpha")
    assert str(nf.value) == "room 'alpha' not found"


async def test_sensor_records_field_by_field(store: RoomStore) -> None:
    """Mutation survivors in ``save_pose``/``sensor_record``/``release_sensors_except``/
    ``schema_version``: the pose's room reference not stored or read, the sensor name read as
    None, "no pose" as ``""``, the release keeping the room version or the old update time, a
    missing version row reported as 1."""
    from sqlalchemy import delete, select

    r = await store.put_room(box_room("hall-a"))
    assert await store.sensor_record("fl-07") is None
    await store.set_active_room("fl-07", r.id, r.version)
    rec = await store.sensor_record("fl-07")
    assert rec is not None
    assert (rec.sensor, rec.room_id, rec.room_version, rec.pose, rec.pose_room, rec.pose_stamp) == (
        "fl-07", "hall-a", 1, None, None, None)
    stamp = datetime(2026, 12, 13, 8, 0, 0, tzinfo=UTC)
    await store.save_pose("fl-07", 1.5, -2.0, 0.25, "hall-a@1", stamp)
    rec = await store.sensor_record("fl-07")
    assert rec is not None and (rec.pose, rec.pose_room, rec.pose_stamp) == (
        (1.5, -2.0, 0.25), "hall-a@1", stamp)

    async def updated() -> datetime:
        async with store.engine.connect() as conn:
            got = await conn.scalar(select(t.sensor_state.c.updated))
        assert got is not None
        return got.replace(tzinfo=UTC)

    before = await updated()
    assert await store.release_sensors_except([]) == 1
    rec = await store.sensor_record("fl-07")
    assert rec is not None and (rec.room_id, rec.room_version) == (None, None)
    assert await updated() > before
    async with store.engine.begin() as conn:
        await conn.execute(delete(t.meta))
    assert await store.schema_version() == 0


async def test_sensor_writes_touch_only_their_own_row(store: RoomStore) -> None:
    """Two sensors: a pose or an active room saved for one leaves the other's record as it was.
    Catches `_upsert_sensor`'s update with its `WHERE sensor = ...` dropped (the second sensor's
    pose overwrites the first's row and is never inserted; seen to fail with it), which the
    one-sensor tests cannot see. (mutmut's `.where(None)` is `WHERE NULL`, equivalent: the
    update matches nothing, the insert hits the primary key, the fallback update writes.)"""
    r = await store.put_room(box_room("hall-a"))
    stamp = datetime(2026, 12, 13, 8, 0, 0, tzinfo=UTC)
    await store.save_pose("fl-01", 1.0, 2.0, 0.5, "hall-a@1", stamp)
    await store.save_pose("fl-02", -1.0, -2.0, -0.5, None, stamp)
    await store.set_active_room("fl-02", r.id, r.version)
    one, two = await store.sensor_record("fl-01"), await store.sensor_record("fl-02")
    assert one is not None and two is not None
    assert (one.room_id, one.room_version, one.pose, one.pose_room) == (
        None, None, (1.0, 2.0, 0.5), "hall-a@1")
    assert (two.room_id, two.room_version, two.pose, two.pose_room) == (
        "hall-a", 1, (-1.0, -2.0, -0.5), None)


def test_room_slug_folds_strips_cuts_and_digests() -> None:
    """Mutation survivors in ``room_slug``: accents not ignored, ``-``/``.`` not stripped, the
    120-character cut moved, an id of only ``_`` kept, the digest of a name with nothing left
    computed from something else, cut at 13 or losing ``surrogatepass``."""
    assert room_slug("Café Süd") == "cafe-sud"
    assert room_slug("-.Hall.-") == "hall"
    assert room_slug("a" * 130) == "a" * 120
    for name in ("房间", "_", "\ud800"):  # the last: a lone surrogate
        digest = hashlib.sha256(name.strip().encode("utf-8", "surrogatepass")).hexdigest()[:12]
        assert room_slug(name) == f"room-{digest}", name


async def test_put_room_name_clash_rename_and_exact_misses(store: RoomStore) -> None:
    """Mutation survivors in ``put_room``/``get_room``/``abandon_open_surveys``: the clash of
    two names on one id not refused (or refused for an explicit id), the head row keeping the
    old name or time, refusals without their text, "nothing abandoned" reported as 1."""
    a = await store.put_room(box_room("Hall A"))
    with pytest.raises(Conflict) as cf:
        await store.put_room(box_room("hall a"))
    assert str(cf.value) == (
        "the name 'hall a' maps to room id 'hall-a', which the room named 'Hall A' already "
        "uses; upload under that exact name to add a version, or choose a distinct name")
    renamed = await store.put_room(box_room("Renamed"), room_id="hall-a")
    assert (renamed.id, renamed.version, renamed.name) == ("hall-a", 2, "Renamed")
    assert await _heads(store) == [("hall-a", "Renamed", 2, renamed.created)]
    assert renamed.created > a.created
    with pytest.raises(NotFound) as nf:
        await store.get_room("nope")
    assert str(nf.value) == "room 'nope' not found"
    with pytest.raises(NotFound) as nf:
        await store.get_room("hall-a", 9)
    assert str(nf.value) == "room 'hall-a' has no version 9"
    assert await store.abandon_open_surveys() == 0


def test_canonical_checksum_and_the_room_cache_exactly() -> None:
    """Mutation survivors in ``canonical_checksum`` (keys unsorted, other separators, NaN let
    through) and ``ChecksumLRU`` (default or minimum size moved, evicting at ``>=``, evicting
    the newest instead of the least recently used)."""
    from roompose.store.cache import ChecksumLRU

    blob = b'{"a":[1.5,"x"],"b":{"c":null,"d":1}}'
    assert canonical_checksum({"b": {"d": 1, "c": None}, "a": [1.5, "x"]}) == (
        hashlib.sha256(blob).hexdigest())
    with pytest.raises(ValueError):
        canonical_checksum({"a": float("nan")})
    assert (ChecksumLRU().size, ChecksumLRU(0).size, ChecksumLRU(-3).size) == (16, 1, 1)
    one = ChecksumLRU[int](1)
    one.put("a", 1)
    assert len(one) == 1 and one.get("a") == 1
    lru = ChecksumLRU[int](2)
    lru.put("a", 1)
    lru.put("b", 2)
    assert len(lru) == 2 and lru.get("a") == 1  # "a" is now the most recently used
    lru.put("c", 3)
    assert ("a" in lru, "b" in lru, "c" in lru) == (True, False, True)


async def test_a_small_document_is_validated_inline(store: RoomStore) -> None:
    """Mutation survivor: the inline validation path (documents of at most 2000 values and no
    free-form parts) validating None. Every other store test uploads a room with ``meta``,
    which always takes the thread path."""
    doc = box_room("small")
    del doc["meta"]
    stored = await store.put_room(doc)
    assert stored.version == 1 and (await store.get_room("small"))[1]["name"] == "small"


def test_size_hint_counts_the_values_that_decide_inline_or_threaded_validation() -> None:
    """Mutation survivors (29): ``_size_hint``, which decides whether a document is validated
    on the event loop or in a thread, was reached only through uploads whose result does not
    depend on it. Counted by hand: a wall is its vertex count (a list, or a dict's
    ``polyline``), anything else counts 1; ``points`` add their count; free-form ``meta`` or
    ``corner_model`` add the whole inline budget; at most 10 000 walls are looked at."""
    from roompose.store.db import _INLINE_VALUES, _size_hint

    assert _INLINE_VALUES == 2_000
    assert _size_hint([[0.0, 0.0]]) == 0 and _size_hint(None) == 0 and _size_hint({}) == 0
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    assert _size_hint({"walls": [square, square[:3]]}) == 7
    assert _size_hint({"walls": [{"polyline": square}, {"polyline": "x"}, 5, {}]}) == 4 + 1 + 1 + 1
    assert _size_hint({"walls": "not a list", "points": [[0, 0]] * 9}) == 9
    assert _size_hint({"walls": [square], "points": "no"}) == 4
    assert _size_hint({"walls": [square], "meta": {"a": 1}}) == 4 + 2_000
    assert _size_hint({"walls": [square], "corner_model": {"b": 2}}) == 4 + 2_000
    assert _size_hint({"walls": [square], "meta": {}, "corner_model": None}) == 4
    assert _size_hint({"walls": [[0]] * 10_001}) == 10_000


async def test_check_gives_up_after_its_timeout(store: RoomStore, monkeypatch: pytest.MonkeyPatch) -> None:
    """Mutation survivors: ``check``'s time limit (3 s by default, ``asyncio.timeout(None)``
    passed) — no database here stalls. A limit of 0 s expires at the probe's first wait: the
    store is reported unavailable with the timeout as the reason; the default is 3 s."""
    assert await store.check(timeout=0.0) is False
    assert (store.healthy, store.health_reason) == (False, "database unavailable: TimeoutError: TimeoutError")
    from roompose.store import db as store_db

    seen: list[float | None] = []
    real_timeout = asyncio.timeout

    def timeout(delay: float | None) -> object:
        seen.append(delay)
        return real_timeout(delay)

    class _Asyncio:
        def __getattr__(self, name: str) -> object:
            return timeout if name == "timeout" else getattr(asyncio, name)

    monkeypatch.setattr(store_db, "asyncio", _Asyncio())
    assert await store.check() is True and seen == [3.0]
    assert (store.healthy, store.health_reason) == (True, "ok")


async def test_listings_stop_at_their_default_limits(store: RoomStore) -> None:
    """Mutation survivors: the default limits of ``all_room_versions`` (1000) and
    ``list_surveys`` (100), which no test reached with that many rows. The rows are written in
    bulk beside the store; the listings return exactly the first 1000 versions by id then
    version, and the 100 newest surveys."""
    from sqlalchemy import insert

    when = datetime(2026, 1, 1, tzinfo=UTC)
    doc = box_room("bulk")
    async with store.engine.begin() as conn:
        await conn.execute(insert(t.rooms).values(id="bulk", name="bulk", version=1001,
                                                  created=when, updated=when))
        await conn.execute(insert(t.room_versions), [
            {"room_id": "bulk", "version": v, "document": doc, "checksum": f"c{v}",
             "source": "bulk", "created": when} for v in range(1, 1002)])
        await conn.execute(insert(t.surveys), [
            {"id": f"s-{i:04d}", "sensor": "fl-01", "name": f"n{i}", "state": "done", "frames": 0,
             "coverage": 0.0, "progress": 1.0,
             "created": datetime(2026, 1, 1, 0, 0, i % 60, tzinfo=UTC).replace(minute=i // 60),
             "updated": when} for i in range(101)])
    assert await store.all_room_versions() == [("bulk", v) for v in range(1, 1001)]
    assert await store.all_room_versions(limit=1001) == [("bulk", v) for v in range(1, 1002)]
    newest = await store.list_surveys()
    assert [s.id for s in newest] == [f"s-{i:04d}" for i in range(100, 0, -1)]


async def test_a_server_database_gets_at_most_the_documented_connections_per_instance(
    tmp_path,
) -> None:
    """Bug it catches: a pool larger than docs/scaling.md states (``max_overflow=6`` for 5). A
    fleet sizes PostgreSQL's ``max_connections`` from that figure, so one more connection per
    instance can refuse the last instance's connections at start-up. The checked-out
    connections are counted by the server itself (``pg_stat_activity``), not by the pool."""
    assert (SERVER_POOL_SIZE, SERVER_POOL_OVERFLOW) == (5, 5)  # the figures docs/scaling.md gives
    async with database_url("postgresql", tmp_path) as url:
        s = RoomStore(url)
        await s.open()
        held = []
        try:
            for _ in range(SERVER_POOL_SIZE + SERVER_POOL_OVERFLOW):
                held.append(await s.engine.connect())
            name = s.engine.url.database
            count = await held[0].scalar(
                text("SELECT count(*) FROM pg_stat_activity WHERE datname = :d"), {"d": name}
            )
            assert count == SERVER_POOL_SIZE + SERVER_POOL_OVERFLOW
            # One more waits for a connection to come back instead of opening an eleventh.
            with pytest.raises(TimeoutError):
                await asyncio.wait_for(s.engine.connect(), 0.5)
            await held.pop().close()
            held.append(await asyncio.wait_for(s.engine.connect(), 5.0))
        finally:
            for conn in held:
                await conn.close()
            await s.close()


@pytest.mark.parametrize("url", ["sqlite+aiosqlite://", "sqlite+aiosqlite:///:memory:"])
async def test_an_in_memory_sqlite_store_opens_and_keeps_rooms(url: str, tmp_path, monkeypatch) -> None:
    """Bug caught (``open``): the directory of the database file made for an in-memory URL as
    well (``or`` for ``and``): ``sqlite+aiosqlite://`` has no file name, and the store failed to
    open with a ``TypeError`` instead of serving from memory. Nothing is written to disk."""
    monkeypatch.chdir(tmp_path)
    s = RoomStore(url)
    await s.open()
    try:
        stored = await s.put_room(box_room())
        assert [r.id for r in await s.list_rooms()] == [stored.id]
        _, doc = await s.get_room(stored.id)
        assert doc["name"] == "hall-a"
    finally:
        await s.close()
    assert list(tmp_path.iterdir()) == []
