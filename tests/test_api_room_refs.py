"""Rooms named as ``ID@VERSION`` on every room route, the plain document download, and the
downloaded answer fed back to ``roompose localize`` — a real server and a real store."""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from tests.helpers.service import running_server, sqlite_url

from roompose.cli import main
from roompose.settings import Settings


@pytest.fixture
async def api(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    settings = Settings(database={"url": sqlite_url(tmp_path)}, pipeline={"workers": 1})
    async with running_server(settings) as (url, _app), httpx.AsyncClient(
        base_url=url, timeout=30
    ) as c:
        yield c


@pytest.fixture
def recorded(tmp_path: Path) -> dict[str, Path]:
    paths = {"rec": tmp_path / "rec.cola", "truth": tmp_path / "truth.jsonl",
             "room": tmp_path / "paper.json"}
    assert main(["sim", "--scene", "paper", "--trajectory", "static:1", "--frames-per-pose", "3",
                 "--seed", "2", "--output", str(paths["rec"]), "--truth", str(paths["truth"]),
                 "--room", str(paths["room"])]) == 0
    return paths


def _doc(paths: dict[str, Path], name: str) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(paths["room"].read_text())
    doc["name"] = name
    return doc


async def test_id_at_version_names_one_version_on_every_room_route(
    api: httpx.AsyncClient, recorded: dict[str, Path]
) -> None:
    v1 = _doc(recorded, "Hall B")
    v2 = _doc(recorded, "Hall B")
    v2["meta"] = {**v2.get("meta", {}), "edition": "second"}
    assert (await api.post("/api/v1/rooms", json=v1)).json()["ref"] == "hall-b@1"
    assert (await api.post("/api/v1/rooms", json=v2)).json()["ref"] == "hall-b@2"

    # Before: 404 (only ?version=1 worked).
    r = await api.get("/api/v1/rooms/hall-b@1")
    assert r.status_code == 200, r.text
    assert (r.json()["version"], r.json()["ref"]) == (1, "hall-b@1")
    assert "edition" not in r.json()["document"].get("meta", {})
    assert (await api.get("/api/v1/rooms/hall-b")).json()["version"] == 2
    assert (await api.get("/api/v1/rooms/hall-b@1", params={"version": 1})).status_code == 200
    clash = await api.get("/api/v1/rooms/hall-b@1", params={"version": 2})
    assert clash.status_code == 422 and clash.json()["error"] == "invalid_input"
    assert (await api.get("/api/v1/rooms/hall-b@9")).status_code == 404
    assert (await api.get("/api/v1/rooms/hall-b@x")).status_code == 422

    # DELETE ID@VERSION removes that version only; the room falls back to the other.
    assert (await api.delete("/api/v1/rooms/hall-b@2")).status_code == 204
    assert (await api.get("/api/v1/rooms/hall-b@2")).status_code == 404
    assert (await api.get("/api/v1/rooms/hall-b")).json()["ref"] == "hall-b@1"


async def test_downloaded_rooms_feed_roompose_localize(
    api: httpx.AsyncClient, recorded: dict[str, Path], tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert (await api.post("/api/v1/rooms", json=_doc(recorded, "Hall C"))).status_code == 201
    plain = await api.get("/api/v1/rooms/hall-c@1/document")
    assert plain.status_code == 200
    assert plain.json()["format"] == "roompose.room/1" and "active_for" not in plain.json()
    assert plain.headers["content-disposition"] == 'attachment; filename="hall-c@1.json"'
    envelope = (await api.get("/api/v1/rooms/hall-c")).json()
    assert envelope["document"] == plain.json()

    for name, body in (("plain.json", plain.json()), ("envelope.json", envelope)):
        room = tmp_path / name
        room.write_text(json.dumps(body))
        out = tmp_path / f"{name}.jsonl"
        # Before: the envelope failed with `$.active_for: unknown key` (exit 2).
        rc = main(["localize", "--room", str(room), "--input", str(recorded["rec"]),
                   "--output", str(out)])
        assert rc == 0, capsys.readouterr().err
        poses = [json.loads(ln) for ln in out.read_text().splitlines()]
        assert len(poses) == 3 and poses[-1]["status"] == "tracking"
