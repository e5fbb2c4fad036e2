"""Store outages against a real PostgreSQL behind a TCP relay the test can cut (issue 13,
item 8): 503 with Retry-After while it is gone, /readyz naming the store, reconnection when
it is back, and the schema recreated when the tables were dropped."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

import asyncpg
import httpx
from tests.helpers.service import (
    PG_HOST,
    PG_PORT,
    PG_USER,
    box_room,
    require_pg,
    running_server,
    throwaway_pg,
    wait_for,
)

from roompose.settings import Settings


class Relay:
    """A loopback TCP relay to PostgreSQL; :meth:`cut` drops every connection and stops
    listening (the database host is gone), :meth:`restore` listens again on the same port."""

    def __init__(self) -> None:
        self.port = 0
        self._server: asyncio.Server | None = None
        self._writers: set[asyncio.StreamWriter] = set()

    async def restore(self) -> None:
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", self.port)
        self.port = self._server.sockets[0].getsockname()[1]

    async def cut(self) -> None:
        assert self._server is not None
        self._server.close()
        for w in list(self._writers):
            w.transport.abort()
        self._writers.clear()
        await self._server.wait_closed()

    async def _serve(self, r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            ur, uw = await asyncio.open_connection(PG_HOST, PG_PORT)
        except OSError:
            w.transport.abort()
            return
        self._writers.update((w, uw))

        async def pump(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            with contextlib.suppress(Exception):
                while data := await src.read(65536):
                    dst.write(data)
                    await dst.drain()
            dst.transport.abort()

        await asyncio.gather(pump(r, uw), pump(ur, w))


@contextlib.asynccontextmanager
async def relayed_pg() -> AsyncIterator[tuple[str, Relay, str]]:
    require_pg()
    relay = Relay()
    await relay.restore()
    async with throwaway_pg() as direct:
        name = direct.rsplit("/", 1)[1]
        yield f"postgresql+asyncpg://{PG_USER}@127.0.0.1:{relay.port}/{name}", relay, name
        with contextlib.suppress(Exception):
            await relay.cut()


async def test_database_outage_is_503_and_recovers(tmp_path) -> None:
    async with relayed_pg() as (url, relay, name):
        settings = Settings(database={"url": url}, pipeline={"workers": 1})
        async with running_server(settings) as (base, _app), httpx.AsyncClient(
            base_url=base, timeout=30
        ) as c:
            assert (await c.post("/api/v1/rooms", json=box_room("keep"))).status_code == 201
            assert (await c.get("/readyz")).json()["store"]["ready"] is True

            await relay.cut()
            for call in (
                c.post("/api/v1/rooms", json=box_room("lost")),
                c.get("/api/v1/rooms"),
                c.delete("/api/v1/rooms/keep"),
            ):
                r = await call
                assert r.status_code == 503, r.text
                assert r.json()["error"] == "unavailable" and r.headers["retry-after"]

            async def store_down() -> bool:
                r = await c.get("/readyz")
                return r.status_code == 503 and r.json()["store"]["ready"] is False

            await wait_for(store_down, timeout=20)
            assert "database" in (await c.get("/readyz")).json()["store"]["reason"]

            await relay.restore()  # the database is back: no restart needed

            async def rooms_back() -> bool:
                r = await c.get("/api/v1/rooms")
                return r.status_code == 200 and [x["id"] for x in r.json()] == ["keep"]

            await wait_for(rooms_back, timeout=30)
            await wait_for(
                lambda: _store_ready(c), timeout=20
            )

            # Tables dropped under the running service: the schema is recreated.
            conn = await asyncpg.connect(host=PG_HOST, port=PG_PORT, user=PG_USER, database=name)
            try:
                await conn.execute("DROP SCHEMA public CASCADE; CREATE SCHEMA public")
            finally:
                await conn.close()

            async def writable() -> bool:
                r = await c.post("/api/v1/rooms", json=box_room("again"))
                return r.status_code == 201

            await wait_for(writable, timeout=30, interval=0.5)
            assert [x["id"] for x in (await c.get("/api/v1/rooms")).json()] == ["again"]


async def _store_ready(c: httpx.AsyncClient) -> bool:
    body = (await c.get("/readyz")).json()
    return bool(body["store"]["ready"])
