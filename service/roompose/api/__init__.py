"""The HTTP / WebSocket API and the operator page (``create_app(settings)``)."""

from __future__ import annotations

from typing import Any


def create_app(*args: Any, **kwargs: Any) -> Any:
    from roompose.api.app import create_app as _create

    return _create(*args, **kwargs)


__all__ = ["create_app"]
