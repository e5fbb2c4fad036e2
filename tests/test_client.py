"""The shipped Python client (clients/python) against a real server with the emulated demo
sensor: rooms by ``ID@VERSION``, surveys listed and cancelled, history paged by cursor."""

from __future__ import annotations

import asyncio
import functools
from collections.abc import AsyncIterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from tests.helpers.modules import load_file
from tests.helpers.service import box_room, running_server, sqlite_url, wait_for

from roompose.settings import Settings

CLIENT = Path(__file__).resolve().parents[1] / "clients" / "python" / "roompose_client.py"


@functools.cache
def _client_module() -> ModuleType:
    return load_file(CLIENT, "roompose_client")


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[Any]:
    settings = Settings(database={"url": sqlite_url(tmp_path)}, emulate=True,
                        pipeline={"workers": 1})
    async with running_server(settings) as (url, _app):
        yield _client_module().RoomposeClient(url, timeout=30)


async def _call(fn: Any, *args: Any, **kwargs: Any) -> Any:
    # The client is synchronous (urllib); the server runs in this event loop.
    return await asyncio.to_thread(fn, *args, **kwargs)


async def test_client_rooms_by_ref_and_delete(client: Any) -> None:
    mod = _client_module()
    first = box_room("Hall A")
    second = box_room("Hall A")
    second["landmarks"][0]["y"] = -2.0
    assert (await _call(client.upload_room, first))["ref"] == "hall-a@1"
    assert (await _call(client.upload_room, second))["ref"] == "hall-a@2"
    one = await _call(client.room, "hall-a@1")
    assert one["version"] == 1 and one["document"]["landmarks"][0]["y"] == -3.0
    doc = await _call(client.room_document, "hall-a@2")
    assert doc["format"] == "roompose.room/1" and doc["landmarks"][0]["y"] == -2.0
    await _call(client.delete_room, "hall-a@2")
    assert (await _call(client.room, "hall-a"))["ref"] == "hall-a@1"
    await _call(client.delete_room, "hall-a")
    with pytest.raises(mod.RoomposeHTTPError) as err:
        await _call(client.room, "hall-a")
    assert err.value.status == 404 and err.value.error == "not_found"


async def test_client_lists_and_cancels_a_survey_and_pages_history(client: Any) -> None:
    started = await _call(client.start_survey, "demo", "Walk-through")
    sid = started["id"]
    recording = await _call(client.surveys, state="recording")
    assert [s["id"] for s in recording] == [sid]
    assert recording[0]["sensor"] == "demo" and recording[0]["created"].endswith("Z")
    cancelled = await _call(client.cancel_survey, sid)
    assert cancelled["state"] == "cancelled"
    assert await _call(client.surveys, state="recording") == []
    assert [s["id"] for s in await _call(client.surveys, sensor="demo")] == [sid]
    assert (await _call(client.surveys, state="cancelled"))[0]["state"] == "cancelled"

    async def has_poses() -> bool:
        return len(await _call(client.history, "demo", limit=10)) >= 6

    await wait_for(has_poses, timeout=60)
    first, cursor, gap = await _call(client.history_page, "demo", limit=2)
    assert len(first) == 2 and not gap
    later: list[dict[str, Any]] = []
    while len(later) < 4:
        page, cursor, gap = await _call(client.history_page, "demo", after=cursor, limit=2)
        assert not gap
        later += page
    seqs = [m["seq"] for m in first + later]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))


async def test_client_feeds_odometry(client: Any) -> None:
    mod = _client_module()
    await wait_for(lambda: _call_pose_ready(client), 60)
    ts = (await _call(client.pose, "demo"))["sensor_ts_ms"]
    got = await _call(client.feed_odometry, "demo", [
        {"stamp": ts, "vx": 0.5, "omega": 0.0},
        {"stamp": ts + 20, "vx": 0.5, "omega": 0.0},
        {"stamp": ts + 10, "vx": 0.5, "omega": 0.0},  # went back
    ])
    assert got["accepted"] == 2 and got["results"][:2] == [None, None]
    assert got["rejected"] == {"stamp went back": 1}
    with pytest.raises(mod.RoomposeHTTPError) as err:
        await _call(client.feed_odometry, "demo", [])
    assert err.value.status == 422


async def _call_pose_ready(client: Any) -> bool:
    try:
        await _call(client.pose, "demo")
    except Exception:
        return False
    return True
