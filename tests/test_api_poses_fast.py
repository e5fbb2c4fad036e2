"""``GET /api/v1/poses`` and the request path of every route (issue 16, HTTP capacity).

What these catch, without timing anything (the req/s figures live in ``roompose bench --only
service``):

- With bearer tokens configured the fast path of ``GET /poses`` stepped aside for every request,
  so each poll went through routing, dependency injection and a thread hop (the recorded run:
  41 req/s at 64 sensors against 1255 without tokens). It now serves every request the route would serve
  with 200 and leaves the rest (no, a wrong or a malformed token) to the route's 401.
- A plain ``def`` dependency runs in FastAPI's thread pool, a thread hop per request that waits
  for the GIL while the sensors keep the event loop busy; ``deps.service`` was one.
- The fast path ran outside the browser guard, so without tokens a DNS-rebinding page's Host
  got the poses (200) where every other route answers 421.
"""

from __future__ import annotations

import asyncio
import inspect
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from fastapi.dependencies.utils import get_dependant
from fastapi.routing import APIRoute, APIWebSocketRoute
from starlette.types import Receive, Scope, Send

from roompose.api.app import PosesFastPath, create_app
from roompose.api.auth import allows
from roompose.settings import Settings

POSES = [b'{"sensor":"a","x":1.0}', b'{"sensor":"b","x":2.0}']
BODY = b"[" + b",".join(POSES) + b"]"
TOKENS = {"view-secret": "viewer", "op-secret": "operator"}


class _Pipeline:
    def __init__(self, body: bytes | None) -> None:
        self.body = body

    def current_pose_json(self) -> bytes | None:
        return self.body


def _service() -> Any:
    ready = asyncio.Event()
    ready.set()
    pipelines = {str(i): _Pipeline(b) for i, b in enumerate([*POSES, None])}
    return SimpleNamespace(ready_event=ready, pipelines=pipelines,
                           bus=SimpleNamespace(published=0))


def _app(**settings: Any) -> FastAPI:
    app = create_app(Settings(**settings))
    app.state.service = _service()
    return app


class _Route:
    """Stands for everything inside the fast path: records what reached it."""

    def __init__(self) -> None:
        self.calls = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        self.calls += 1
        await send({"type": "http.response.start", "status": 299, "headers": []})
        await send({"type": "http.response.body", "body": b"route"})


def _client(app: Any) -> httpx.AsyncClient:
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://127.0.0.1")


@pytest.mark.parametrize(
    ("headers", "fast"),
    [
        ({"Authorization": "Bearer view-secret"}, True),
        ({"Authorization": "bearer op-secret "}, True),
        ({}, False),
        ({"Authorization": "Bearer not-a-token"}, False),
        ({"Authorization": "Basic view-secret"}, False),
        ({"Authorization": "Bearer"}, False),
        ({"Authorization": "view-secret"}, False),
    ],
)
async def test_the_fast_path_serves_valid_tokens_and_leaves_the_rest_to_the_route(
    headers: dict[str, str], fast: bool
) -> None:
    route = _Route()
    fp = PosesFastPath(route, _app(auth={"tokens": TOKENS}))
    async with _client(fp) as c:
        r = await c.get("/api/v1/poses", headers=headers)
    assert (r.status_code, r.content, route.calls) == ((200, BODY, 0) if fast else (299, b"route", 1))


def test_allows_answers_as_the_routes_role_check() -> None:
    """``auth.allows`` (the fast path's check) against the role table the routes apply: with no
    tokens configured everything is allowed, whatever the token. Bug caught (a mutant that
    survived ``make mutate``): ``allows`` refusing everything when no tokens are configured —
    unseen through the fast path, which returns before calling it, but a trap for the next
    caller."""
    for need in ("viewer", "operator"):
        assert allows({}, None, need) is True
        assert allows({}, "anything", need) is True
        assert allows(TOKENS, None, need) is False
        assert allows(TOKENS, "not-a-token", need) is False
        assert allows(TOKENS, "op-secret", need) is True
    assert allows(TOKENS, "view-secret", "viewer") is True
    assert allows(TOKENS, "view-secret", "operator") is False


async def test_the_fast_path_steps_aside_for_cors_queries_and_a_service_not_ready() -> None:
    route = _Route()
    fp = PosesFastPath(route, _app(http={"cors_origins": ["http://page.example"]}))
    async with _client(fp) as c:
        assert (await c.get("/api/v1/poses")).content == b"route"
    fp = PosesFastPath(route, _app())
    async with _client(fp) as c:
        assert (await c.get("/api/v1/poses?x=1")).content == b"route"
        fp.fastapi_app.state.service.ready_event.clear()
        assert (await c.get("/api/v1/poses")).content == b"route"
    assert route.calls == 3


@pytest.mark.parametrize(
    ("headers", "status"),
    [
        ({"Authorization": "Bearer view-secret"}, 200),
        ({"Authorization": "Bearer op-secret"}, 200),
        ({}, 401),
        ({"Authorization": "Bearer not-a-token"}, 401),
        ({"Authorization": "Basic view-secret"}, 401),
    ],
)
async def test_poses_with_tokens_answer_as_the_route(headers: dict[str, str], status: int) -> None:
    """The whole app, fast path and route: the same statuses and body either way."""
    for settings in ({"auth": {"tokens": TOKENS}},
                     # CORS keeps the fast path out: the route alone.
                     {"auth": {"tokens": TOKENS}, "http": {"cors_origins": ["http://p.example"]}}):
        async with _client(_app(**settings)) as c:
            r = await c.get("/api/v1/poses", headers=headers)
        assert r.status_code == status, (settings, r.text)
        if status == 200:
            assert r.content == BODY and r.headers["content-type"] == "application/json"
        else:
            assert r.json()["error"] == "unauthorized"
            assert r.headers["www-authenticate"] == "Bearer"


async def test_poses_check_the_host_without_tokens() -> None:
    async with _client(_app()) as c:
        r = await c.get("/api/v1/poses", headers={"host": "rebind.example"})
        assert r.status_code == 421 and r.json()["error"] == "misdirected_request"
        r = await c.get("/api/v1/poses")
        assert r.status_code == 200 and r.content == BODY


def _calls(dependant: Any) -> Iterator[Any]:
    if dependant.call is not None:
        yield dependant.call
    for sub in dependant.dependencies:
        yield from _calls(sub)


def _route_calls(routes: list[Any]) -> Iterator[tuple[str, Any]]:
    """Every endpoint and dependency callable under ``routes``, included routers and their
    router-level dependencies too."""
    for route in routes:
        router = getattr(route, "original_router", None)  # an included APIRouter
        if router is not None:
            for dep in router.dependencies:
                for call in _calls(get_dependant(path="", call=dep.dependency)):
                    yield router.prefix or "router", call
            yield from _route_calls(router.routes)
        elif isinstance(route, APIRoute | APIWebSocketRoute):
            for call in _calls(route.dependant):
                yield route.path, call


def test_no_route_or_dependency_runs_in_the_thread_pool() -> None:
    """FastAPI runs plain ``def`` endpoints and dependencies in its thread pool: a thread hop
    per request. Every one of the API's is a coroutine (or an object with an async
    ``__call__``, like HTTPBearer)."""
    calls = list(_route_calls(create_app(Settings()).routes))
    for where, call in calls:
        target = call if inspect.isfunction(call) or inspect.ismethod(call) else call.__call__
        assert inspect.iscoroutinefunction(target), (where, call)
    names = {getattr(c, "__name__", type(c).__name__) for _, c in calls}
    # The walk reached the routes, the service dependency and the token check.
    assert {"latest_poses", "service", "dep", "HTTPBearer"} <= names, names
    assert len(calls) > 30
