"""Fixtures and helpers of the service tests: real databases, a real server, emulated sensors."""

from __future__ import annotations

import asyncio
import contextlib
import os
import secrets
import socket
from collections.abc import AsyncIterator, Iterator
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from roompose.store import RoomStore

PG_HOST = os.environ.get("ROOMPOSE_TEST_PG_HOST", "127.0.0.1")
PG_PORT = int(os.environ.get("ROOMPOSE_TEST_PG_PORT", "5432"))
PG_USER = os.environ.get("ROOMPOSE_TEST_PG_USER", "postgres")


def pg_reachable() -> bool:
    try:
        with socket.create_connection((PG_HOST, PG_PORT), timeout=1.0):
            return True
    except OSError:
        return False


async def _pg_admin(sql: str) -> None:
    import asyncpg

    conn = await asyncpg.connect(host=PG_HOST, port=PG_PORT, user=PG_USER, database="postgres")
    try:
        await conn.execute(sql)
    finally:
        await conn.close()


@contextlib.asynccontextmanager
async def throwaway_pg() -> AsyncIterator[str]:
    """A fresh PostgreSQL database for one test run; dropped afterwards."""
    name = "roompose_test_" + secrets.token_hex(4)
    await _pg_admin(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+asyncpg://{PG_USER}@{PG_HOST}:{PG_PORT}/{name}"
    finally:
        await _pg_admin(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def require_pg() -> None:
    if not pg_reachable():
        pytest.skip(
            f"!!! NO POSTGRESQL SERVER reachable on {PG_HOST}:{PG_PORT} — the PostgreSQL store "
            "tests did NOT run (set ROOMPOSE_TEST_PG_HOST/PORT/USER to point at one) !!!"
        )


def sqlite_url(tmp_path: Any, name: str = "roompose.db") -> str:
    return f"sqlite+aiosqlite:///{tmp_path / name}"


@contextlib.asynccontextmanager
async def database_url(kind: str, tmp_path: Any) -> AsyncIterator[str]:
    """A fresh database of ``kind`` ("sqlite" or "postgresql") for one test."""
    if kind == "sqlite":
        yield sqlite_url(tmp_path)
    else:
        require_pg()
        async with throwaway_pg() as url:
            yield url


@pytest.fixture(params=["sqlite", "postgresql"])
async def store(request: pytest.FixtureRequest, tmp_path: Any) -> AsyncIterator[RoomStore]:
    """An opened :class:`RoomStore` on a fresh SQLite file, then on a throw-away PostgreSQL
    database (the store tests import it by name)."""
    from roompose.store import RoomStore

    async with database_url(request.param, tmp_path) as url:
        s = RoomStore(url)
        await s.open()
        try:
            yield s
        finally:
            await s.close()


def box_room(name: str = "hall-a", w: float = 10.7, h: float = 8.9) -> dict[str, Any]:
    """A plain rectangular room document with a pillar (so it is not symmetric)."""
    hx, hy = w / 2, h / 2
    return {
        "format": "roompose.room/1",
        "name": name,
        "walls": [
            [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]],
            [[1.0, 1.0], [1.6, 1.0], [1.6, 1.5], [1.0, 1.5]],
        ],
        "landmarks": [{"id": "R1", "kind": "reflector", "x": -hx + 0.05, "y": -3.0}],
        "meta": {"source": "test"},
    }


@contextlib.contextmanager
def env(**values: str) -> Iterator[None]:
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


async def wait_for(pred: Any, timeout: float = 20.0, interval: float = 0.05) -> Any:
    """Poll ``pred()`` (sync or async) until truthy; fail the test on timeout."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while True:
        v = pred()
        if asyncio.iscoroutine(v):
            v = await v
        if v:
            return v
        if loop.time() > deadline:
            pytest.fail(f"condition not met within {timeout} s")
        await asyncio.sleep(interval)


@contextlib.asynccontextmanager
async def running_server(settings: Any, **app_kwargs: Any) -> AsyncIterator[tuple[str, Any]]:
    """The app under a real uvicorn server on a loopback port, in this event loop.

    Yields (base_url, app); the lifespan enters ``roompose serve``'s composition exactly as in
    production (``app.state.system`` is the running system, ``app.state.service`` its service).
    """
    import uvicorn

    from roompose.api.app import create_app
    from roompose.commands.serve import compose

    app = create_app(settings, running=lambda: compose(settings, **app_kwargs))
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(app, log_level="warning", lifespan="on", ws="websockets-sansio")
    server = uvicorn.Server(config)
    task = asyncio.create_task(server.serve(sockets=[sock]))
    try:
        await wait_for(lambda: server.started or task.done(), timeout=60)
        if task.done():
            task.result()  # re-raise the startup failure
            pytest.fail("the server stopped during startup")
        yield f"http://127.0.0.1:{port}", app
    finally:
        server.should_exit = True
        try:
            await asyncio.wait_for(task, timeout=30)
        finally:
            sock.close()


@contextlib.asynccontextmanager
async def emulated_sensor(
    scene: str = "paper", *, seed: int = 0, dialect: str | None = None, speed: float = 1.0,
    yaw_rate: float = 1.047, people: int = 0,
) -> AsyncIterator[Any]:
    """A NavEmulator driving through a built-in scene on a loopback port (real TCP)."""
    from roompose.runtime.emulator import NavEmulator
    from roompose.sim import DriveTrajectory, builtin_room

    room = builtin_room(scene)
    traj = DriveTrajectory.through_room(room, speed=speed, yaw_rate=yaw_rate, seed=seed)
    emu = NavEmulator(room, traj, seed=seed, dialect=dialect, people=people)  # type: ignore[arg-type]
    await emu.start("127.0.0.1", 0)
    try:
        yield emu
    finally:
        await emu.stop()


def pose_error(msg: dict[str, Any], emu: Any) -> tuple[float, float]:
    """(position error m, |heading error| rad) of a pose message against the emulator's truth."""
    import math

    truth = emu.truth_for_stamp(int(msg["sensor_ts_ms"]))
    d = math.hypot(msg["x"] - truth.x, msg["y"] - truth.y)
    dth = abs(math.remainder(msg["theta"] - truth.theta, 2 * math.pi))
    return d, dth


def metric_samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    """A Prometheus exposition parsed (by prometheus_client's own parser, not string search):
    {(sample name, sorted labels): value}."""
    from prometheus_client.parser import text_string_to_metric_families

    out: dict[tuple[str, tuple[tuple[str, str], ...]], float] = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = float(s.value)
    return out
