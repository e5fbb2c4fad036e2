"""Hostile room uploads against a real server with a real SQLite store (and PostgreSQL where
the store matters): floods, deep nesting, huge numbers, surrogates, NUL, colliding names.

Each case asserts the status, that nothing changed in the store, and that ``/livez`` kept
answering within 100 ms while the request was in flight (issue 13, items 1, 2, 7, 9, 10).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tests.conftest import free_port
from tests.helpers.service import box_room, database_url, running_server

from roompose.core import room as R
from roompose.settings import Settings

ROOT = Path(__file__).resolve().parents[1]

JSON = {"content-type": "application/json"}
#: The liveness bound of the issue. /livez is a trivial handler: anything near 100 ms means the
#: event loop was blocked by the upload (before the fix: 0.45-25 s), not ordinary scheduling
#: noise, which stays in single-digit milliseconds even on the loaded 2-core machine.
LIVEZ_BOUND_S = 0.1


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """``roompose serve`` in its own process (its own GIL: the client side of a 10 MB upload
    must not be what slows /livez), SQLite, one configured sensor nobody answers for (so
    sensor calls reach the store)."""
    tmp = tmp_path_factory.mktemp("hostile")
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROOMPOSE_")}
    env.update(
        PYTHONPATH=str(ROOT / "service"),
        ROOMPOSE_DATABASE__URL=f"sqlite+aiosqlite:///{tmp / 'roompose.db'}",
        ROOMPOSE_PIPELINE__WORKERS="1",
        ROOMPOSE_EMULATE="false",
        ROOMPOSE_SENSORS=json.dumps([{"id": "s1", "host": "127.0.0.1", "port": free_port()}]),
    )
    log = open(tmp / "serve.log", "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        [sys.executable, "-m", "roompose.cli", "--log-level", "warning", "serve",
         "--port", str(port)],
        env=env, cwd=tmp, stdout=log, stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, (tmp / "serve.log").read_text()
            try:
                if httpx.get(url + "/livez", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "the service did not start"
            time.sleep(0.2)
        yield url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()


@pytest.fixture
def client(server: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server, timeout=60) as c:
        yield c


def rooms(c: httpx.Client) -> list[Any]:
    r = c.get("/api/v1/rooms")
    assert r.status_code == 200
    return [(x["id"], x["version"], x["checksum"]) for x in r.json()]


@contextlib.contextmanager
def livez_watch(base: str) -> Iterator[list[float]]:
    """Poll /livez from another thread while the block runs; yields the latencies seen."""
    seen: list[float] = []
    stop = threading.Event()
    inflight: list[float] = []

    def poll() -> None:
        with httpx.Client(base_url=base, timeout=60) as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                inflight[:] = [t0]
                assert c.get("/livez").status_code == 200
                inflight.clear()
                seen.append(time.perf_counter() - t0)
                time.sleep(0.01)

    t = threading.Thread(target=poll, daemon=True)
    t.start()
    deadline = time.monotonic() + 30
    while not seen and time.monotonic() < deadline:  # the poller is up before the request
        time.sleep(0.01)
    try:
        yield seen
    finally:
        time.sleep(0.05)
        if inflight:  # a /livez still waiting for a blocked event loop counts as slow
            seen.append(time.perf_counter() - inflight[0])
        stop.set()
        t.join(60)


def post_raw(c: httpx.Client, body: bytes) -> httpx.Response:
    return c.post("/api/v1/rooms", content=body, headers=JSON)


def hostile(c: httpx.Client, body: bytes, status: int, *, mention: str = "") -> dict[str, Any]:
    """Post ``body``; assert the status, a JSON error naming ``mention``, an unchanged store
    and a live event loop."""
    before = rooms(c)
    with livez_watch(str(c.base_url)) as lat:
        r = post_raw(c, body)
    assert r.status_code == status, r.text[:300]
    out: dict[str, Any] = r.json()
    assert set(out) >= {"error", "detail"}
    assert mention in out["detail"], out
    assert rooms(c) == before
    assert lat and max(lat) < LIVEZ_BOUND_S, f"/livez took {max(lat):.3f} s during the upload"
    return out


def doc_with(**extra: Any) -> dict[str, Any]:
    d = box_room("hostile")
    d.update(extra)
    return d


def star(n: int, r0: float = 5.0) -> list[list[float]]:
    return [
        [(r0 + 0.5 * math.sin(37 * a)) * math.cos(a), (r0 + 0.5 * math.sin(37 * a)) * math.sin(a)]
        for a in (2 * math.pi * i / n for i in range(n))
    ]


# --- item 1: polygon validation is fast and bounded -----------------------------------------


def test_large_polygon_is_checked_without_freezing(client: httpx.Client) -> None:
    # 4000 vertices took 25 s on the event loop before; now it is vectorised and bounded.
    before = rooms(client)
    doc = {"format": "roompose.room/1", "name": "star-4000", "walls": [star(4000)]}
    with livez_watch(str(client.base_url)) as lat:
        r = client.post("/api/v1/rooms", json=doc)
    assert r.status_code == 201, r.text
    assert max(lat) < LIVEZ_BOUND_S, max(lat)
    assert len(rooms(client)) == len(before) + 1
    assert client.delete("/api/v1/rooms/star-4000").status_code == 204


def test_vertex_floods_are_refused_by_count(client: httpx.Client) -> None:
    poly = star(R.MAX_POLYGON_VERTICES + 1)
    out = hostile(client, json.dumps(doc_with(walls=[poly])).encode(), 422, mention="polygon_vertices")
    assert out["path"] == "$.walls[0]"
    # A 1.5 M-vertex polyline (about 10 MB, under the body limit) was stored before.
    line = b"[" + b",".join(b"[1.5,2.5]" for _ in range(1_500_000)) + b"]"
    body = b'{"format":"roompose.room/1","name":"flood","walls":[{"polyline":' + line + b"}]}"
    assert len(body) < 16 * 1024 * 1024
    hostile(client, body, 422, mention="limit")


# --- item 2: activation cost bounded by wall length ----------------------------------------


def test_zigzag_longer_than_the_wall_limit_is_refused(client: httpx.Client) -> None:
    # 20 000 vertices zig-zagging 8 m took 2 GB and 8.6 s in the worker on activation before;
    # 15 000 (under the vertex limit) are still 120 km of wall.
    zig = [[-9 + 18 * i / 14_999, -4.0 if i % 2 else 4.0] for i in range(15_000)]
    body = json.dumps(doc_with(walls=[box_room()["walls"][0], {"polyline": zig}])).encode()
    hostile(client, body, 422, mention="wall_length")


# --- items 7 and 10: 4xx, never 500, nothing unreadable stored -----------------------------


@pytest.mark.parametrize(
    "body",
    [
        pytest.param(b'{"meta":' + b"[" * 100_000 + b"]" * 100_000 + b"}", id="deep-100000"),
        pytest.param(
            json.dumps(doc_with(meta={"a": json.loads("[" * 900 + "]" * 900)})).encode(),
            id="meta-900-deep",
        ),
        pytest.param(json.dumps(doc_with(meta={"x": float("nan")})).encode(), id="nan-meta"),
        pytest.param(
            json.dumps(doc_with(corner_model={"w": [float("-inf")]})).encode(), id="inf-model"
        ),
        pytest.param(
            json.dumps(doc_with(walls=[[[10**400, 0], [1, 0], [1, 1]]])).encode(), id="int-400"
        ),
        pytest.param(
            json.dumps(doc_with(meta={"n": 10**30})).encode(), id="int-beyond-64-bit"
        ),
        pytest.param(json.dumps(doc_with(name="bad\ud800name")).encode(), id="surrogate-name"),
        pytest.param(json.dumps(doc_with(meta={"\udc00": 1})).encode(), id="surrogate-key"),
        pytest.param(json.dumps(doc_with(name="nul\u0000name")).encode(), id="nul-name"),
        pytest.param(json.dumps(doc_with(meta={"k": "nul\u0000"})).encode(), id="nul-meta"),
        pytest.param(
            json.dumps(doc_with(walls=[[[0, 0], [1, 0], [2, 0], [3, 0]]])).encode(),
            id="zero-area",
        ),
        pytest.param(
            json.dumps(doc_with(walls=[{"polyline": [[0, 0], [5, 0]]}], landmarks=[])).encode(),
            id="collinear",
        ),
    ],
)
def test_hostile_documents_are_422(client: httpx.Client, body: bytes) -> None:
    out = hostile(client, body, 422)
    assert out["error"] == "invalid_room"


def test_bad_references_and_dates_are_4xx(client: httpx.Client) -> None:
    r = client.put("/api/v1/sensors/s1/room", json={"room_id": "paper@99999999999999999999"})
    assert r.status_code == 422 and r.json()["error"] == "invalid_input", r.text
    r = client.get("/api/v1/sensors/s1/poses", params={"since": "0001-01-01T00:00:00+14:00"})
    assert r.status_code == 200 and r.json() == []


# --- item 9: ids never collide silently ------------------------------------------------------


def test_non_ascii_names_get_distinct_ids_and_slug_clashes_are_refused(client: httpx.Client) -> None:
    ids = []
    for name in ("房间", "部屋", "🏭🏭"):
        r = client.post("/api/v1/rooms", json=box_room(name))
        assert r.status_code == 201, r.text
        assert r.json()["version"] == 1 and r.json()["name"] == name
        ids.append(r.json()["id"])
    assert len(set(ids)) == 3 and "room" not in ids
    assert client.post("/api/v1/rooms", json=box_room("Café")).json()["id"] == "cafe"
    r = client.post("/api/v1/rooms", json=box_room("Hall X"))
    assert r.status_code == 201 and r.json()["id"] == "hall-x"
    before = rooms(client)
    r = client.post("/api/v1/rooms", json=box_room("hall-x"))
    assert r.status_code == 409 and "Hall X" in r.json()["detail"], r.text
    assert rooms(client) == before
    # The same name adds a version as before.
    assert client.post("/api/v1/rooms", json=box_room("Hall X")).json()["version"] == 2
    for rid in [*ids, "cafe", "hall-x"]:
        assert client.delete(f"/api/v1/rooms/{rid}").status_code == 204


# --- generated: anything goes into meta; the answer is 201 (and readable) or 4xx ------------

_text = st.text(st.characters(codec=None, exclude_categories=()), max_size=8)
_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**40), max_value=10**40),
    st.floats(allow_nan=True, allow_infinity=True),
    _text,
)
#: The values that broke the store before (issue 13, item 7), drawn often on purpose.
_poison = st.sampled_from(
    [float("nan"), float("inf"), -float("inf"), 10**400, 10**19, "\ud800", "a\x00b", "\udfff"]
)
_json = st.recursive(
    st.one_of(_poison, _scalars),
    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(_text, kids, max_size=3),
    max_leaves=40,
)
_nested = st.integers(min_value=1, max_value=40).map(
    lambda d: json.loads("[" * d + "]" * d)
)


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(
    meta=st.dictionaries(st.one_of(_text, st.just("\ud800")), st.one_of(_json, _nested), max_size=4),
    name=st.one_of(_text, st.just("hostile")),
    x=st.one_of(st.floats(allow_nan=True), st.integers(min_value=-(10**30), max_value=10**30)),
)
def test_generated_documents_never_500(client: httpx.Client, meta: Any, name: str, x: Any) -> None:
    doc = box_room("hostile")
    doc["name"] = name
    doc["meta"] = meta
    doc["landmarks"][0]["x"] = x
    before = rooms(client)
    r = post_raw(client, json.dumps(doc).encode())
    assert r.status_code in (201, 409, 422), r.text[:300]
    assert set(r.json()) >= {"error", "detail"} or r.status_code == 201
    if r.status_code == 201:
        rid = r.json()["id"]
        got = client.get(f"/api/v1/rooms/{rid}")
        assert got.status_code == 200, got.text[:300]  # stored means readable back
        assert client.delete(f"/api/v1/rooms/{rid}").status_code == 204
    else:
        assert rooms(client) == before


# --- PostgreSQL: NUL and the 64-bit version bound reach a real server -------------------------


async def test_postgresql_refuses_nul_and_huge_versions(tmp_path) -> None:
    async with database_url("postgresql", tmp_path) as db:
        s = Settings(database={"url": db}, pipeline={"workers": 1})
        async with running_server(s) as (url, _app), httpx.AsyncClient(base_url=url, timeout=30) as c:
            r = await c.post("/api/v1/rooms", json=box_room("nul\u0000"))
            assert r.status_code == 422, r.text
            r = await c.post("/api/v1/rooms", json=box_room("paper"))
            assert r.status_code == 201
            r = await c.get("/api/v1/rooms/paper", params={"version": 99999999999})
            assert r.status_code == 422
            assert [x["id"] for x in (await c.get("/api/v1/rooms")).json()] == ["paper"]
