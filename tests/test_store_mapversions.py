"""Room store: exact versions for VDA 5050 map distribution (``mapId@mapVersion``)."""

from __future__ import annotations

import pytest
from tests.helpers.service import box_room

from roompose.errors import Conflict, NotFound, RoomValidationError
from roompose.store import RoomStore


async def test_exact_versions_duplicates_and_latest(store: RoomStore) -> None:
    a = await store.put_room_version(box_room("Hall A"), room_id="map-1", version=3, source="vda5050")
    assert (a.id, a.version, a.ref) == ("map-1", 3, "map-1@3")
    # the id is the map id, not the document's name
    info, doc = await store.get_room("map-1")
    assert info.version == 3 and doc["name"] == "Hall A"
    with pytest.raises(Conflict):
        await store.put_room_version(box_room("Hall A"), room_id="map-1", version=3, source="x")
    await store.put_room_version(box_room("Hall A", w=12.0), room_id="map-1", version=1, source="x")
    assert (await store.get_room("map-1"))[0].version == 3  # an older version is not the latest
    with pytest.raises(RoomValidationError):
        await store.put_room_version({"format": "nope"}, room_id="map-1", version=7, source="x")
    assert [v.version for v in await store.room_versions("map-1")] == [1, 3]
    # a plain upload goes on top of the highest version
    nxt = await store.put_room(box_room("Hall A"), room_id="map-1")
    assert nxt.version == 4
    assert await store.all_room_versions() == [("map-1", 1), ("map-1", 3), ("map-1", 4)]


async def test_delete_one_version_refuses_the_active_one(store: RoomStore) -> None:
    for v in (1, 2):
        await store.put_room_version(box_room("B"), room_id="b", version=v, source="vda5050")
    await store.set_active_room("fl-07", "b", 2)
    with pytest.raises(Conflict):
        await store.delete_room_version("b", 2)
    await store.delete_room_version("b", 1)
    with pytest.raises(NotFound):
        await store.delete_room_version("b", 1)
    assert [v.version for v in await store.room_versions("b")] == [2]
    await store.set_active_room("fl-07", None, None)
    await store.delete_room_version("b", 2)
    # the last version takes the room with it
    with pytest.raises(NotFound):
        await store.get_room("b")
    assert await store.all_room_versions() == []
    # and the id is free for a fresh start
    again = await store.put_room_version(box_room("B"), room_id="b", version=5, source="x")
    assert again.version == 5
