"""Test helpers for the simulator and the emulator: a bare CoLa client on real sockets."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from roompose import nav350
from roompose.nav350 import Dialect


class RawClient:
    """A minimal NAV-350 client: sends typed requests, returns decoded answers in order."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                 dialect: Dialect) -> None:
        self.reader, self.writer, self.dialect = reader, writer, dialect
        self.framer = nav350.Framer(dialect=dialect)
        self.pending: list[nav350.Telegram] = []
        self.raw = bytearray()

    @staticmethod
    async def connect(host: str, port: int, dialect: Dialect) -> RawClient:
        r, w = await asyncio.open_connection(host, port)
        return RawClient(r, w, dialect)

    def send(self, msg: nav350.Message) -> None:
        self.writer.write(nav350.encode(msg, self.dialect))

    async def telegram(self, timeout: float = 3.0) -> nav350.Telegram:
        while not self.pending:
            data = await asyncio.wait_for(self.reader.read(65536), timeout)
            if not data:
                raise ConnectionResetError("emulator closed the connection")
            self.raw += data
            self.pending.extend(self.framer.feed(data))
        return self.pending.pop(0)

    async def answer(self, timeout: float = 3.0) -> Any:
        return nav350.decode(await self.telegram(timeout))

    async def call(self, msg: nav350.Message, n: int = 1, timeout: float = 3.0) -> list[Any]:
        self.send(msg)
        return [await self.answer(timeout) for _ in range(n)]

    async def login_and_navigate(self, mode: int = nav350.MODE_NAVIGATION) -> None:
        (ok,) = await self.call(nav350.SetAccessModeRequest())
        assert ok == nav350.SetAccessModeAnswer(1)
        ack, done = await self.call(nav350.ChangeStateRequest(mode), n=2)
        assert ack == nav350.MethodAck("mNEVAChangeState")
        assert done == nav350.ChangeStateAnswer(0, mode)

    async def close(self) -> None:
        self.writer.close()
        with contextlib.suppress(Exception):
            await self.writer.wait_closed()
