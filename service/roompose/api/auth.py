"""Bearer tokens with roles: ``viewer`` reads, ``operator`` also mutates.

With no tokens configured every call is allowed (the default bind is loopback).
"""

from __future__ import annotations

import hmac
from typing import Annotated, Any, Literal

from fastapi import Depends, HTTPException, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

_bearer = HTTPBearer(auto_error=False, description="A token from `auth.tokens`.")
Role = Literal["viewer", "operator"]
_RANK = {"viewer": 0, "operator": 1}


def role_of(tokens: dict[str, str], token: str | None) -> str | None:
    if token is None:
        return None
    for secret, role in tokens.items():
        # Constant-time compare: the token is a secret.
        if hmac.compare_digest(secret.encode(), token.encode()):
            return role
    return None


def bearer_token(authorization: str | None) -> str | None:
    """The token of an ``Authorization`` header value, read the way :class:`HTTPBearer` reads
    it (scheme ``bearer`` in any case, then the rest stripped); ``None`` when there is none."""
    if not authorization:
        return None
    scheme, _, token = authorization.partition(" ")
    token = token.strip()
    if not token or scheme.lower() != "bearer":
        return None
    return token


def allows(tokens: dict[str, str], token: str | None, need: Role) -> bool:
    """Whether ``token`` may make a call that needs ``need`` (always, with no tokens)."""
    if not tokens:
        return True
    role = role_of(tokens, token)
    return role is not None and _RANK[role] >= _RANK[need]


def _check(tokens: dict[str, str], token: str | None, need: Role) -> None:
    if not tokens:
        return
    role = role_of(tokens, token)
    if role is None:
        raise HTTPException(401, "a valid bearer token is required")
    if _RANK[role] < _RANK[need]:
        raise HTTPException(403, f"the {role} role may not do this; an {need} token is needed")


def authorize(request: Request, cred: HTTPAuthorizationCredentials | None, need: Role) -> None:
    """The role check of one request (raises 401 / 403)."""
    _check(request.app.state.settings.auth.tokens, cred.credentials if cred else None, need)


def requires(need: Role) -> Any:
    # Runs once, at import, to build the route dependencies: keep the logic in authorize(),
    # which runs per request (and so can be mutation-tested).
    async def dep(
        request: Request, cred: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
    ) -> None:
        authorize(request, cred, need)  # pragma: no mutate

    return Depends(dep)  # pragma: no mutate


def ws_allowed(ws: WebSocket) -> bool:
    """Any valid token may open a WebSocket.

    Browsers cannot set headers on a WebSocket and send ``?token=`` instead; the browser guard
    (:func:`roompose.api.guard.scrub_token`, installed on every app) has moved it into the
    ``Authorization`` header before the route runs, so the header is the only place to look.
    """
    tokens = ws.app.state.settings.auth.tokens
    if not tokens:
        return True
    auth = ws.headers.get("authorization", "")
    token = auth[7:].strip() if auth.lower().startswith("bearer ") else None
    return role_of(tokens, token) is not None


viewer = requires("viewer")
operator = requires("operator")
