"""Browser guard of the no-token mode, and tokens kept out of the access log.

Without ``auth.tokens`` the service trusts whoever can reach it, which on loopback is the
operator. A web page in the operator's browser can reach loopback too, so in that mode:

- ``Host`` must be one of the configured names (``http.host``, loopback names, the host of
  ``cluster.advertise_url`` and ``http.allowed_hosts``): a DNS-rebinding page sends its own
  name and is refused (421).
- ``Origin``, when the browser sends one, must be this service itself or one of
  ``http.cors_origins``, on every write and on the WebSocket (403): a cross-site page cannot
  create or delete rooms, nor read the pose stream.
- Writes with a body must be ``application/json`` (415): forms and ``text/plain`` are the
  "simple" requests a browser sends cross-site without asking first.

With tokens configured the token is the protection (browsers never add it on their own), so
only the token scrubbing below applies.

Browsers cannot set headers on a WebSocket, so the operator page sends the token as
``?token=``. It is moved into an ``Authorization`` header before anything (uvicorn's access
log included) sees the query string.
"""

from __future__ import annotations

from urllib.parse import parse_qsl, urlencode, urlsplit

from starlette.types import ASGIApp, Receive, Scope, Send

from roompose.settings import Settings

LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
_WRITES = {"POST", "PUT", "PATCH", "DELETE"}


def _hostname(host: str) -> str:
    """``[::1]:8350`` → ``::1``; ``Example.com:80`` → ``example.com``."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:].split("]", 1)[0]
    if host.count(":") == 1:
        return host.split(":", 1)[0]
    return host


def scrub_token(scope: Scope) -> None:
    """Move ``token=`` of a WebSocket's query string into an Authorization header, in place."""
    qs = scope.get("query_string", b"")
    if b"token=" not in qs:
        return
    pairs = parse_qsl(qs.decode("latin-1"), keep_blank_values=True)
    token = next((v for k, v in pairs if k == "token"), None)
    scope["query_string"] = urlencode([(k, v) for k, v in pairs if k != "token"]).encode("latin-1")
    headers = [(k, v) for k, v in scope.get("headers", []) if k != b"authorization"]
    if token:
        headers.append((b"authorization", b"Bearer " + token.encode("latin-1")))
    scope["headers"] = headers


class BrowserGuard:
    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        http = settings.http
        self.open_mode = not settings.auth.tokens
        # The advertised URL too: other instances forward commands to it (its Host).
        advertised = settings.cluster.advertise_url if settings.cluster is not None else None
        self.hosts = {
            _hostname(h)
            for h in (http.host, *LOOPBACK_NAMES, *http.allowed_hosts,
                      urlsplit(advertised).netloc if advertised else "")
            if h
        }
        self.origins = {o.rstrip("/").lower() for o in http.cors_origins}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind == "websocket":
            scrub_token(scope)
        if not self.open_mode or kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k: v for k, v in scope.get("headers", [])}
        host = headers.get(b"host", b"").decode("latin-1")
        if not host or _hostname(host) not in self.hosts:
            await self._refuse(
                scope, receive, send, 421, "misdirected_request",
                f"Host {host!r} is not a name of this service (add it to http.allowed_hosts)",
            )
            return
        method = scope.get("method", "GET")
        if kind == "websocket" or method in _WRITES:
            origin = headers.get(b"origin")
            if origin is not None and not self._origin_ok(origin.decode("latin-1"), host):
                await self._refuse(
                    scope, receive, send, 403, "forbidden",
                    "cross-site request refused: without auth.tokens only this service's own "
                    "page (or http.cors_origins) may write or stream",
                )
                return
        if kind == "http" and method in _WRITES and self._has_body(headers):
            ctype = headers.get(b"content-type", b"").decode("latin-1").lower()
            media, _, params = ctype.partition(";")
            media = media.strip()
            charset = params.strip().removeprefix("charset=").strip('" ') if params else ""
            json_type = media == "application/json" or (
                media.startswith("application/") and media.endswith("+json")
            )
            if not json_type or charset not in ("", "utf-8"):
                await self._refuse(
                    scope, receive, send, 415, "unsupported_media_type",
                    "writes take Content-Type: application/json (UTF-8)",
                )
                return
        await self.app(scope, receive, send)

    def _origin_ok(self, origin: str, host: str) -> bool:
        origin = origin.strip().rstrip("/").lower()
        if origin in self.origins:
            return True
        parts = urlsplit(origin)
        # Same origin: the page was served by this service under the same Host.
        return parts.scheme in ("http", "https") and parts.netloc == host.strip().lower()

    @staticmethod
    def _has_body(headers: dict[bytes, bytes]) -> bool:
        length = headers.get(b"content-length")
        if length is not None:
            return length.strip() not in (b"", b"0")
        return b"transfer-encoding" in headers

    @staticmethod
    async def _refuse(
        scope: Scope, receive: Receive, send: Send, status: int, code: str, detail: str
    ) -> None:
        if scope["type"] == "websocket":
            # Refused before the handshake completes: the browser sees a failed connection.
            await send({"type": "websocket.close", "code": 4403 if status == 403 else 4400})
            return
        from roompose.api.app import error_response

        await error_response(status, code, detail)(scope, receive, send)
