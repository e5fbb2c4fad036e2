"""Commands forwarded to the instance that polls the sensor (with ``cluster:``; docs/scaling.md).

A load balancer sends a command to any instance. The one that does not poll the sensor sends
it on, once, to the owner's advertised URL (method, path, query, body, the caller's
``Authorization``), marked with :data:`FORWARDED_BY`, and answers with the owner's status and
body. The owner's answer names it in :data:`INSTANCE`; the forwarding instance adds its own
name in :data:`FORWARDED_BY`. No answer within ``cluster.forward_timeout_s`` is a 503
(:class:`OwnerUnreachable`).
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping
from dataclasses import dataclass

import httpx
from fastapi import Request
from fastapi.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from roompose.cluster.routing import FORWARDED_BY, INSTANCE, Forward
from roompose.errors import OwnerUnreachable
from roompose.runtime.service import Service

#: Request headers carried to the owner: the caller's credentials and the body's type.
_PASS_REQUEST = ("authorization", "content-type", "accept")
#: Answer headers carried back to the caller.
_PASS_ANSWER = ("content-type", "retry-after", "www-authenticate", INSTANCE.lower())


@dataclass(frozen=True, slots=True)
class Answer:
    """The owner's answer to a forwarded command."""

    status: int
    body: bytes
    headers: tuple[tuple[str, str], ...]


class Forwarder:
    """One pooled HTTP client for the commands this instance forwards (never blocks the loop:
    every wait is bounded by ``timeout_s``)."""

    def __init__(self, me: str, timeout_s: float) -> None:
        self.me = me
        self.timeout_s = timeout_s
        self.forwarded = 0
        self.failed = 0
        self._client: httpx.AsyncClient | None = None

    def open(self) -> None:
        """Build the client now (at start-up): its SSL context, with the CA bundle, took
        0.29 s on a loaded 2-core machine, on the event loop and inside the first forwarded
        command's ``timeout_s``."""
        self._http()

    def _http(self) -> httpx.AsyncClient:
        if self._client is None:
            # trust_env off: an HTTP(S)_PROXY meant for the internet must not carry
            # pod-to-pod calls (nor see the caller's token).
            self._client = httpx.AsyncClient(
                timeout=self.timeout_s, follow_redirects=False, trust_env=False
            )
        return self._client

    async def send(
        self, target: Forward, method: str, path: str, query: str, body: bytes,
        headers: Mapping[str, str],
    ) -> Answer:
        out = {k: v for k in _PASS_REQUEST if (v := headers.get(k)) is not None}
        out[FORWARDED_BY] = self.me
        url = target.url.rstrip("/") + path + (f"?{query}" if query else "")
        try:
            # The client's timeout bounds each phase; this bounds the whole exchange.
            async with asyncio.timeout(self.timeout_s):
                r = await self._http().request(method, url, content=body, headers=out)
        except (httpx.HTTPError, TimeoutError, OSError) as exc:
            self.failed += 1
            why = "no answer" if isinstance(exc, TimeoutError | httpx.TimeoutException) else (
                type(exc).__name__)
            raise OwnerUnreachable(
                f"the instance polling this sensor, {target.owner} at {target.url}, did not "
                f"answer the forwarded command within {self.timeout_s:g} s ({why}); "
                "nothing was changed there that this instance knows of; retry (its sensors "
                "move to a live instance within a lease)",
                target.owner, target.url,
            ) from exc
        self.forwarded += 1
        kept = tuple((k, v) for k in _PASS_ANSWER if (v := r.headers.get(k)) is not None)
        if not any(k == INSTANCE.lower() for k, _ in kept):
            kept += ((INSTANCE.lower(), target.owner),)
        return Answer(r.status_code, r.content, (*kept, (FORWARDED_BY.lower(), self.me)))

    async def close(self) -> None:
        if self._client is not None:
            await self._client.aclose()
            self._client = None


async def at_owner(request: Request, svc: Service, sensor: str) -> Response | None:
    """``None`` when this instance carries the command out; else the owner's answer to it,
    forwarded. Raises as :meth:`Service.command_route` (404, 409) and OwnerUnreachable."""
    forwarded = request.headers.get(FORWARDED_BY) is not None
    target = svc.command_route(sensor, forwarded=forwarded)
    if target is None:
        return None
    fwd: Forwarder = request.app.state.forwarder  # made by create_app with ``cluster:``
    a = await fwd.send(target, request.method, request.url.path, request.url.query,
                       await request.body(), request.headers)
    return Response(a.body, status_code=a.status, headers=dict(a.headers))


class InstanceHeader:
    """With ``cluster:`` every HTTP answer names the instance that gave it in
    :data:`INSTANCE`, unless it already names one (a forwarded command's answer names the
    owner)."""

    def __init__(self, app: ASGIApp, instance: str) -> None:
        self.app = app
        self.value = instance.encode("latin-1", "replace")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def named(msg: Message) -> None:
            if msg["type"] == "http.response.start":
                headers = list(msg.get("headers", ()))
                if not any(k.lower() == b"x-roompose-instance" for k, _ in headers):
                    headers.append((b"x-roompose-instance", self.value))
                    msg = {**msg, "headers": headers}
            await send(msg)

        await self.app(scope, receive, named)
