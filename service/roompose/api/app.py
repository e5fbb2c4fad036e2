"""FastAPI app factory: lifespan (one TaskGroup for every task), errors as JSON, limits, CORS.

``create_app(settings, running=...)`` builds the app without starting anything. ``running``
is the composition (``roompose serve``'s ``compose``): the lifespan enters it, which starts
the :class:`roompose.runtime.service.Service` and its other inputs and outputs in the
TaskGroup the composition owns, and leaves it on shutdown. Without it (the OpenAPI dump) the
app serves no service and every service route answers 503.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from pathlib import Path
from typing import Any, Protocol

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from sqlalchemy.exc import SQLAlchemyError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from roompose import __version__
from roompose.api.auth import allows, bearer_token
from roompose.api.sensors import latest_poses_json
from roompose.errors import (
    Conflict,
    InputError,
    NotFound,
    OwnerUnreachable,
    RoomposeError,
    RoomValidationError,
)
from roompose.runtime.service import Service
from roompose.settings import Settings

log = logging.getLogger("roompose.api")
STATIC = Path(__file__).parent / "static"
PREFIX = "/api/v1"
#: Seconds a client should wait after a 503 (the store probe runs every second).
RETRY_AFTER_S = "5"

_HTTP_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    409: "conflict",
    413: "payload_too_large",
    415: "unsupported_media_type",
    422: "invalid_input",
    500: "internal_error",
    503: "unavailable",
}


def error_response(status: int, code: str, detail: str, **extra: Any) -> JSONResponse:
    body: dict[str, Any] = {"error": code, "detail": detail}
    body.update({k: v for k, v in extra.items() if v is not None})
    headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
    return JSONResponse(body, status_code=status, headers=headers)


class BodyLimit:
    """Reject request bodies over ``limit`` bytes with 413, by header or while streaming."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    too_big = int(v) > self.limit
                except ValueError:
                    too_big = False
                if too_big:
                    await self._reject(scope, receive, send)
                    return
        seen = 0
        started = False

        async def limited() -> Message:
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.limit:
                    raise _TooLarge
            return msg

        async def tracking_send(msg: Message) -> None:
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, limited, tracking_send)
        except _TooLarge:
            if not started:
                await self._reject(scope, receive, send)

    async def _reject(self, scope: Scope, receive: Receive, send: Send) -> None:
        resp = error_response(413, "payload_too_large", f"request body exceeds {self.limit} bytes")
        await resp(scope, receive, send)


class _TooLarge(Exception):
    pass


class PosesFastPath:
    """``GET /api/v1/poses`` straight from ASGI: the most polled call skips routing and
    dependency injection and serves bytes cached until the next pose (or 50 ms, so `stale`
    shows up). Same body, status and auth as the FastAPI route, which stays for the docs and
    answers everything this one does not serve: a missing or wrong token (401), a service not
    yet ready (503), CORS.

    Installed inside the browser guard, so the guard's Host check of the no-token mode applies
    to this path as to every other."""

    PATH = PREFIX + "/poses"

    def __init__(self, app: ASGIApp, fastapi_app: FastAPI) -> None:
        self.app = app
        self.fastapi_app = fastapi_app
        self.cors = bool(fastapi_app.state.settings.http.cors_origins)
        self._key: tuple[int, int] | None = None
        self._body = b"[]"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["path"] != self.PATH
            or scope["method"] != "GET"
            or scope.get("query_string")
        ):
            await self.app(scope, receive, send)
            return
        svc = self.fastapi_app.state.service
        if svc is None or not svc.ready_event.is_set() or self.cors or not self._allowed(scope):
            await self.app(scope, receive, send)  # the route answers 401s, 503s and CORS
            return
        key = (svc.bus.published, int(time.monotonic() * 20))
        if key != self._key:
            self._body = latest_poses_json(svc)
            self._key = key
        await send(
            {
                "type": "http.response.start",
                "status": 200,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(self._body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": self._body})

    def _allowed(self, scope: Scope) -> bool:
        """The route's viewer check. Serving only what the route would serve (anything else
        falls through to it) keeps its 401 answers the only ones."""
        tokens = self.fastapi_app.state.settings.auth.tokens
        if not tokens:
            return True
        # The first Authorization header, as Starlette's ``request.headers.get`` takes it.
        value = next((v for k, v in scope.get("headers", ()) if k == b"authorization"), None)
        token = bearer_token(value.decode("latin-1")) if value is not None else None
        return allows(tokens, token, "viewer")


class Running(Protocol):
    """What the composition hands the HTTP adapter: the running service."""

    @property
    def service(self) -> Service: ...


#: Enters the composition (starts everything) and leaves it (stops everything).
Composition = Callable[[], AbstractAsyncContextManager[Running]]


def create_app(settings: Settings | None = None, *, running: Composition | None = None) -> FastAPI:
    settings = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if running is None:
            yield
            return
        if app.state.forwarder is not None:
            app.state.forwarder.open()
        try:
            async with running() as system:
                app.state.system = system
                app.state.service = system.service
                yield
        finally:
            if app.state.forwarder is not None:
                await app.state.forwarder.close()

    app = FastAPI(
        title="roompose",
        version=__version__,
        description="Room localization for NAV-350 vehicles: poses, rooms, surveys.",
        lifespan=lifespan,
        # /docs is served below from packaged assets: the default pulls Swagger UI from a CDN
        # and is blank on a site network without internet. ReDoc has no packaged assets.
        docs_url=None,
        redoc_url=None,
        responses={
            401: {"model": _error_model(), "description": "Missing or unknown bearer token"},
            403: {"model": _error_model(), "description": "The token's role may not do this"},
        },
    )
    app.state.settings = settings
    app.state.service = None
    app.state.system = None
    app.state.forwarder = None
    if settings.cluster is not None:
        from roompose.api.forward import Forwarder

        c = settings.cluster
        app.state.forwarder = Forwarder(c.instance_id, c.forward_timeout_s)

    _install_error_handlers(app)
    _install_cluster_error_handler(app)
    _install_routes(app)
    _install_middleware(app, settings)
    _install_openapi(app)
    return app


def _install_error_handlers(app: FastAPI) -> None:
    """Every error answers ``{error, detail}`` with its status (docs/service.md)."""

    @app.exception_handler(RoomValidationError)
    async def _room_invalid(_: Request, exc: RoomValidationError) -> JSONResponse:
        return error_response(422, "invalid_room", str(exc), path=exc.path)

    @app.exception_handler(NotFound)
    async def _not_found(_: Request, exc: NotFound) -> JSONResponse:
        return error_response(404, "not_found", str(exc))

    @app.exception_handler(Conflict)
    async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
        return error_response(409, "conflict", str(exc))

    @app.exception_handler(InputError)
    async def _bad_input(_: Request, exc: InputError) -> JSONResponse:
        return error_response(422, "invalid_input", str(exc))

    @app.exception_handler(RoomposeError)
    async def _roompose(_: Request, exc: RoomposeError) -> JSONResponse:
        log.error("request failed: %s", exc)
        resp = error_response(503, "unavailable", str(exc))
        resp.headers["Retry-After"] = RETRY_AFTER_S
        return resp

    @app.exception_handler(SQLAlchemyError)
    @app.exception_handler(OSError)
    async def _store_down(_: Request, exc: Exception) -> JSONResponse:
        # The database is unreachable, dropped, read-only or out of disk: nothing was stored
        # (every write is one transaction), and retrying later is the right answer.
        from roompose.store.db import one_line

        log.error("store unavailable: %s", one_line(exc))
        svc = app.state.service
        if svc is not None:
            svc.store.healthy = False
            svc.store.health_reason = f"database unavailable: {one_line(exc)}"
        resp = error_response(503, "unavailable", "the room store is unavailable; retry later")
        resp.headers["Retry-After"] = RETRY_AFTER_S
        return resp

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, "error")
        detail = exc.detail if isinstance(exc.detail, str) else json.dumps(exc.detail)
        resp = error_response(exc.status_code, code, detail)
        # Keep the exception's headers: a 405 must say `Allow` (RFC 9110), found by the
        # schemathesis coverage phase.
        for k, v in (exc.headers or {}).items():
            resp.headers.setdefault(k, v)
        if exc.status_code == 405:
            resp.headers["Allow"] = _allowed_methods(app, request)
        return resp

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        errs = exc.errors()
        first = errs[0] if errs else {"loc": (), "msg": "invalid request"}
        loc = ".".join(str(p) for p in first.get("loc", ()))
        return error_response(422, "invalid_request", f"{loc}: {first.get('msg')}", path=loc or None)

    @app.exception_handler(Exception)
    async def _internal(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error", exc_info=exc)
        return error_response(500, "internal_error", "internal error; see the service log")


def _install_cluster_error_handler(app: FastAPI) -> None:
    @app.exception_handler(OwnerUnreachable)
    async def _owner_unreachable(_: Request, exc: OwnerUnreachable) -> JSONResponse:
        log.warning("forwarding failed: %s", exc)
        resp = error_response(503, "owner_unreachable", str(exc), owner=exc.owner,
                              owner_url=exc.url)
        # About when the owner's leases have passed to a live instance, if it is gone.
        settings = app.state.settings
        lease = settings.cluster.lease_s if settings.cluster is not None else 3.0
        resp.headers["Retry-After"] = str(math.ceil(lease))
        return resp


def _install_routes(app: FastAPI) -> None:
    from roompose.api import health, rooms, scans, sensors, surveys, ws

    app.include_router(health.router)
    app.include_router(sensors.router, prefix=PREFIX)
    app.include_router(scans.router, prefix=PREFIX)
    app.include_router(rooms.router, prefix=PREFIX)
    app.include_router(surveys.router, prefix=PREFIX)
    app.include_router(ws.router, prefix=PREFIX)

    @app.get("/", include_in_schema=False)
    async def index() -> Response:
        return FileResponse(STATIC / "index.html", media_type="text/html")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    _mount_swagger_ui(app)


def _install_middleware(app: FastAPI, settings: Settings) -> None:
    if settings.http.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.http.cors_origins,
            allow_methods=["GET", "POST", "PUT", "DELETE"],
            allow_headers=["Authorization", "Content-Type"],
        )
    app.add_middleware(BodyLimit, limit=settings.http.max_upload_bytes)
    # The last added runs first: the guard, then the fast path of GET /poses (outside the
    # guard it answered a DNS-rebinding page's Host in the no-token mode), then the rest.
    app.add_middleware(PosesFastPath, fastapi_app=app)
    from roompose.api.guard import BrowserGuard

    app.add_middleware(BrowserGuard, settings=settings)
    if settings.cluster is not None:
        from roompose.api.forward import InstanceHeader

        # Outermost: every answer names the instance that gave it, refusals included.
        app.add_middleware(InstanceHeader, instance=settings.cluster.instance_id)


def _install_openapi(app: FastAPI) -> None:
    """The generated schema, with the shape of validation errors documented."""
    default_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            _document_validation_errors(default_openapi())
        return app.openapi_schema  # type: ignore[return-value]

    app.openapi = openapi  # type: ignore[method-assign]


def _mount_swagger_ui(app: FastAPI) -> None:
    """``/docs``: Swagger UI from the ``swagger-ui-bundle`` package, no CDN."""
    from fastapi.openapi.docs import get_swagger_ui_html
    from swagger_ui_bundle import swagger_ui_path

    app.mount("/docs/assets", StaticFiles(directory=swagger_ui_path), name="swagger-ui")

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui() -> Response:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} API",
            swagger_js_url="/docs/assets/swagger-ui-bundle.js",
            swagger_css_url="/docs/assets/swagger-ui.css",
            swagger_favicon_url="/docs/assets/favicon-32x32.png",
        )


def _document_validation_errors(doc: dict[str, Any]) -> None:
    """Request validation errors are answered as ``ErrorOut`` (see ``_validation``), not as
    FastAPI's default ``HTTPValidationError`` list, and an unreadable body as a 400 ``ErrorOut``:
    say so in the document."""
    ref = {"$ref": "#/components/schemas/ErrorOut"}
    for ops in doc.get("paths", {}).values():
        for op in ops.values():
            if "requestBody" in op and "400" not in op["responses"]:
                # A body FastAPI cannot even read (not JSON, not UTF-8) is a 400 before any
                # validation.
                op["responses"]["400"] = {
                    "description": "The body could not be parsed",
                    "content": {"application/json": {"schema": dict(ref)}},
                }
            r422 = op.get("responses", {}).get("422")
            if r422 is None:
                continue
            content = r422.setdefault("content", {}).setdefault("application/json", {})
            if content.get("schema") == {"$ref": "#/components/schemas/HTTPValidationError"}:
                content["schema"] = ref
                r422["description"] = "Invalid request; `detail` names the parameter"
    schemas = doc.get("components", {}).get("schemas", {})
    blob = json.dumps(doc.get("paths", {}))
    if "HTTPValidationError" not in blob:
        schemas.pop("HTTPValidationError", None)
        schemas.pop("ValidationError", None)


def _allowed_methods(app: FastAPI, request: Request) -> str:
    """Every method of every route at this path: Starlette's 405 names only the first route's
    (GET and DELETE of /rooms/{id} are two routes), but `Allow` must list them all."""
    from starlette.routing import Match

    methods: set[str] = set()
    for route in app.router.routes:
        match, _ = route.matches(request.scope)
        if match != Match.NONE:
            methods |= set(getattr(route, "methods", None) or ())
    return ", ".join(sorted(methods))


def _error_model() -> Any:
    from roompose.api.schemas import ErrorOut

    return ErrorOut
