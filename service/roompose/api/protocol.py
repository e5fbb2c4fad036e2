"""The HTTP protocol of ``roompose serve``: uvicorn's httptools protocol with a header deadline.

Uvicorn closes idle keep-alive connections, but a client that sends its request headers a
byte at a time (or never finishes them) was held forever: 1000 such connections stayed open
for as long as their sender liked. Each request must now complete its headers within
``HEADER_TIMEOUT_S`` of the connection opening (or of its first byte, on a kept-alive
connection), or the connection is closed.
"""

from __future__ import annotations

import asyncio
from asyncio import TimerHandle
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol


def header_deadline_protocol(timeout_s: float) -> type[HttpToolsProtocol]:
    """The protocol class with ``timeout_s`` as its header deadline (uvicorn takes a class)."""

    class HeaderDeadlineProtocol(HttpToolsProtocol):
        HEADER_TIMEOUT_S = timeout_s

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self._header_timer: TimerHandle | None = None

        def _arm(self) -> None:
            if self._header_timer is None:
                self._header_timer = self.loop.call_later(self.HEADER_TIMEOUT_S, self._expired)

        def _disarm(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None

        def _expired(self) -> None:
            self._header_timer = None
            if self.transport is not None and not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._arm()

        def on_message_begin(self) -> None:
            super().on_message_begin()
            self._arm()

        def on_headers_complete(self) -> None:
            self._disarm()
            super().on_headers_complete()

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

    return HeaderDeadlineProtocol
