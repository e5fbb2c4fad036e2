"""A scripted fake NAV-350 on a real loopback TCP socket, for sensor-client tests.

It speaks one CoLa dialect (bytes of the other dialect are garbage to its framer, as on a
real device), answers the session requests of PROTOCOL.md with the codec's encoders and
misbehaves on demand: ``sFA`` answers, errorCode 1/4 poll answers, a stall, a close in the
middle of a frame, a malformed answer, garbage between frames, a restart.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field

import numpy as np

from roompose import nav350
from roompose.nav350 import Dialect

N_BEAMS = 1440


def ranges_mm(seq: int) -> np.ndarray:
    """Deterministic ranges of poll answer ``seq``: a wobbling circle with a few dropouts."""
    i = np.arange(N_BEAMS)
    r = 4000 + 1500 * np.sin(i * 2 * np.pi / N_BEAMS * 3 + seq * 0.1) + (i % 7) * 11
    r = r.astype(np.uint32)
    r[(i + seq) % 97 == 0] = 0
    return r


def pose_answer(
    seq: int, *, error_code: int = 0, command: str = "mNPOSGetData", with_scan: bool = True
) -> nav350.PoseDataAnswer:
    ts = 1_000_000 + 125 * seq
    pose = None
    opt = None
    lm = None
    if command == "mNPOSGetData" and error_code == 0:
        pose = nav350.PoseData(1000 + seq, -2000 - seq, (45_000 + 100 * seq) % 360_000)
        opt = nav350.PoseOptData(0, ts, 7, 1, 0, 3)
    if error_code in (0, 4):
        lm = nav350.LandmarkData(
            1,
            tuple(
                nav350.Reflector((1000 * k, -500 * k), (1100 * k, 10_000 * k), None)
                for k in range(1, 4)
            ),
        )
    dist = rssi = None
    if with_scan and error_code in (0, 4):
        dist = nav350.Channel("DIST1", 1.0, 0.0, 0, 250, ts, ranges_mm(seq))
        rssi = nav350.Channel(
            "RSSI1", 1.0, 0.0, 0, 250, ts, (np.arange(N_BEAMS) % 255).astype(np.uint32)
        )
    return nav350.PoseDataAnswer(
        1, error_code, 1, 2, pose, opt, lm, dist, None, rssi, command
    )


@dataclass
class Script:
    """What the fake device does; tests mutate it, each trick fires once unless stated."""

    #: name of a request → sFA code answered instead (removed once used).
    sfa: dict[str, int] = field(default_factory=dict)
    #: errorCodes for the next poll answers (popped from the front; then 0).
    poll_errors: list[int] = field(default_factory=list)
    #: stop answering (connection left open) after this many poll answers.
    stall_after: int | None = None
    #: send half of the poll answer then close, after this many poll answers.
    close_mid_frame_after: int | None = None
    #: send one poll answer with a corrupt hex token / checksum after this many answers.
    malformed_after: int | None = None
    #: garbage bytes written before every poll answer.
    garbage: bytes = b""
    #: delay before each poll answer (a real device paces at 8 Hz).
    poll_delay: float = 0.0
    #: mNEVAChangeState answers fail with this errorCode (once).
    mode_error: int | None = None


class FakeNav350:
    def __init__(self, dialect: Dialect = "A", port: int = 0, script: Script | None = None):
        self.dialect: Dialect = dialect
        self.port = port
        self.script = script or Script()
        self.log: list[tuple[int, str, str]] = []  # (connection no, cmd, name)
        self.connections = 0
        self.polls = 0  # poll answers sent in total
        self.mode = 1
        self._server: asyncio.Server | None = None
        self._writers: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task[None]] = set()

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", self.port)
        self.port = self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
        for w in list(self._writers):
            w.close()
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        if self._server is not None:
            with contextlib.suppress(Exception):
                await self._server.wait_closed()
        self._server = None

    async def restart(self, down_for: float) -> None:
        """Drop every connection, refuse connections for ``down_for`` s, listen again."""
        await self.stop()
        self.mode = 1
        await asyncio.sleep(down_for)
        await self.start()

    def requests(self, conn: int | None = None) -> list[tuple[str, str]]:
        return [(c, n) for k, c, n in self.log if conn is None or k == conn]

    async def __aenter__(self) -> FakeNav350:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # ---------------------------------------------------------------- serving
    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        self._writers.add(writer)
        self.connections += 1
        conn = self.connections
        framer = nav350.Framer(self.dialect)
        stalled = False
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    return
                for tel in framer.feed(data):
                    try:
                        msg = nav350.decode(tel)
                    except Exception:
                        continue
                    self.log.append((conn, nav350.msg_cmd(msg), nav350.msg_name(msg)))
                    if stalled:
                        continue
                    out = await self._answer(msg, writer)
                    if out is None:
                        stalled = True
                        continue
                    if out == b"CLOSE":
                        return
                    writer.write(out)
                    await writer.drain()
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            self._writers.discard(writer)
            self._tasks.discard(task)
            writer.close()

    def _enc(self, msg: nav350.Message) -> bytes:
        return nav350.encode(msg, self.dialect)

    async def _answer(self, msg: nav350.Message, writer: asyncio.StreamWriter) -> bytes | None:
        """Bytes to send back; None = stall from now on; b"CLOSE" = already handled."""
        s = self.script
        name = nav350.msg_name(msg)
        if name in s.sfa:
            return self._enc(nav350.ErrorAnswer(s.sfa.pop(name)))
        match msg:
            case nav350.ReadVariableRequest(name="SCdevicestate"):
                return self._enc(nav350.DeviceStateAnswer(1))
            case nav350.SetAccessModeRequest(level=lv, password=pw):
                ok = (lv, pw) in ((3, 0xF4724744), (4, 0x81BE23AA))
                return self._enc(nav350.SetAccessModeAnswer(1 if ok else 0))
            case nav350.ChangeStateRequest(mode=mode):
                ack = self._enc(nav350.MethodAck("mNEVAChangeState"))
                if s.mode_error is not None:
                    ec, s.mode_error = s.mode_error, None
                    return ack + self._enc(nav350.ChangeStateAnswer(ec, self.mode))
                self.mode = mode
                return ack + self._enc(nav350.ChangeStateAnswer(0, mode))
            case nav350.WriteVariableRequest(name=vname):
                return self._enc(nav350.WriteAck(vname))
            case nav350.GetPoseDataRequest() | nav350.GetLandmarkDataRequest():
                return await self._poll(msg, writer)
        return self._enc(nav350.ErrorAnswer(2))

    async def _poll(self, msg: nav350.Message, w: asyncio.StreamWriter) -> bytes | None:
        s = self.script
        name = nav350.msg_name(msg)
        want_mode = 4 if name == "mNPOSGetData" else 3
        if s.stall_after is not None and self.polls >= s.stall_after:
            s.stall_after = None
            return None
        if s.poll_delay:
            await asyncio.sleep(s.poll_delay)
        ack = self._enc(nav350.MethodAck(name))
        ec = s.poll_errors.pop(0) if s.poll_errors else 0
        if self.mode != want_mode:
            ec = 1
        if ec == 1:
            self.mode = 1  # the device dropped out of its mode
        body = self._enc(pose_answer(self.polls, error_code=ec, command=name))
        self.polls += 1
        if s.close_mid_frame_after is not None and self.polls > s.close_mid_frame_after:
            s.close_mid_frame_after = None
            w.write(ack + body[: len(body) // 2])
            await w.drain()
            return b"CLOSE"
        if s.malformed_after is not None and self.polls > s.malformed_after:
            s.malformed_after = None
            body = self._corrupt(body)
        return s.garbage + ack + s.garbage + body

    def _corrupt(self, body: bytes) -> bytes:
        if self.dialect == "A":
            # A non-hex character inside the DIST1 values: framed fine, fails to decode.
            i = body.index(b"DIST1") + 60
            j = body.index(b" ", i) + 1
            return body[:j] + b"Z" + body[j + 1 :]
        # CoLa B: declare more DIST1 values than the telegram holds, checksum kept valid.
        payload = bytearray(body[8:-1])
        k = payload.index(b"DIST1") + 5 + 4 + 4 + 4 + 2 + 4
        payload[k : k + 2] = (60000).to_bytes(2, "big")
        return nav350.frame(bytes(payload), "B")
