"""An emulated SICK NAV-350 on TCP, serving :mod:`roompose.sim` frames (or a recording).

The emulated vehicle drives with the wall clock: frame k covers ``[k, k+1) x 125 ms`` after
:meth:`NavEmulator.start`, whether or not anyone polls. A client speaks CoLa A or B (detected
from its first frame unless the port is pinned), logs in, switches modes (answered twice:
``sMA`` then ``sAN``), writes the data-format variables and polls ``mNPOSGetData`` (mode 4) or
``mNLMDGetData`` (mode 3); with wait = 1 the answer goes out when the next scan completes.
Fault switches (:class:`Faults`) let tests drop, stall, corrupt and slow the session.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from roompose import nav350
from roompose.core.room import Room
from roompose.core.types import Pose2D
from roompose.errors import DecodeError, RecordingError
from roompose.nav350 import Dialect
from roompose.sim import FrameSimulator, People, SensorModel, SimFrame
from roompose.sim.geometry import Scene
from roompose.sim.trajectory import Trajectory

log = logging.getLogger(__name__)

DEVICE_NAME = "NAV350-3232"
DEVICE_VERSION = "V3.20 roompose-emulator"
#: Methods a real NAV-350 refuses with ``sFA 1`` (they belong to other SICK scanners).
FORBIDDEN = frozenset({"LMCstartmeas", "LMCstopmeas", "LMDscandata", "mLMPsetscancfg", "Run"})
_MDEG_PER_RAD = 180_000.0 / math.pi
#: Sends one answer on the connection being served.
_Say = Callable[[nav350.Message], Awaitable[None]]
_U32 = 1 << 32


def _unknown_telegram_error(cmd: str, name: str) -> int:
    """The ``sFA`` code a NAV-350 answers a telegram it does not implement with: 1 for a
    method of other SICK scanners (:data:`FORBIDDEN`), 3 for an unknown variable, 2 otherwise."""
    if name in FORBIDDEN:
        return 1
    if cmd == "sWN" or cmd == "sRN":
        return 3
    return 2


@dataclass(frozen=True, slots=True)
class Faults:
    """Fault injection. Counts are pose/landmark answers on one connection.

    - ``drop_after``: close the connection after N answers.
    - ``stall_after``: after N answers stop answering for ``stall_seconds`` (None: until the
      client hangs up).
    - ``corrupt_at``: damage the N-th answer (1-based) on the wire (CoLa B: one payload byte,
      so the checksum fails; CoLa A: an ETX in the middle, so the frame is cut short).
    - ``answer_delay``: seconds added before every answer (a slow device).
    - ``connections``: how many connections the count-based faults hit (None: every one);
      later connections are served cleanly, so a client can show that it recovers.
    """

    drop_after: int | None = None
    stall_after: int | None = None
    stall_seconds: float | None = None
    corrupt_at: int | None = None
    answer_delay: float = 0.0
    connections: int | None = 1


@dataclass(slots=True)
class DeviceState:
    """State shared by every connection (it is one device)."""

    mode: int = nav350.MODE_STANDBY
    layer: int = 0
    scan_format: tuple[int, int] = (1, 1)  # dataMode (0 none, 1 DIST1, 2 DIST1+ANGL1), RSSI
    pose_format: tuple[int, int] = (1, 1)  # outputMode, showOptParam
    landmark_format: tuple[int, int, int] = (0, 1, 1)  # format, showOptParam, landmarkFilter
    host_cola: int = 0
    refl_size: int = 80


@dataclass(slots=True)
class _Conn:
    peer: str
    index: int
    access: int = 0
    answers: int = 0
    replay_pos: int = 0
    stalled: bool = False
    faulty: bool = True
    dialect: Dialect | None = None
    sent: list[int] = field(default_factory=list)
    opened: float = 0.0
    first_request: float | None = None
    last_request: float | None = None
    requests: int = 0
    closed: float | None = None


@dataclass(frozen=True, slots=True)
class SessionSpan:
    """One client connection the emulator served, in its monotonic clock (seconds).

    ``first_request``..``last_request`` is when the client actually talked to the device:
    two spans of one device overlapping there means two sessions at once.
    """

    index: int
    peer: str
    opened: float
    closed: float | None
    first_request: float | None
    last_request: float | None
    requests: int


def _mm(v: float) -> int:
    return round(v * 1000.0)


def _mdeg(a: float) -> int:
    return round(a * _MDEG_PER_RAD) % 360_000


def answer_for_frame(frame: SimFrame, *, wait: int = 1, mask: int = 2,
                     command: str = "mNPOSGetData", state: DeviceState | None = None) -> nav350.PoseDataAnswer:
    """The ``sAN mNPOSGetData`` (or ``mNLMDGetData``) answer a NAV-350 sends for ``frame``."""
    st = state or DeviceState()
    scan = frame.scan
    ts = scan.stamp_ms % _U32
    pose = pose_opt = None
    error = 0
    if command == "mNPOSGetData":
        dp = scan.device_pose
        if dp is None:
            error = 4  # no position: fewer than 3 reflectors seen
        else:
            pose = nav350.PoseData(_mm(dp.x), _mm(dp.y), _mdeg(dp.theta))
            if st.pose_format[1]:
                pose_opt = nav350.PoseOptData(
                    output_mode=st.pose_format[0], timestamp=ts,
                    mean_dev=_mm(dp.mean_deviation or 0.0), nav_mode=dp.nav_mode or 1,
                    info_state=0, quant_used_reflectors=dp.reflectors_used or 0,
                )
    landmarks = None
    if mask in (0, 2):
        _, show_opt, filt = st.landmark_format
        refl = []
        for r in scan.reflectors:
            x, y = r.x or 0.0, r.y or 0.0
            opt = None
            if show_opt:
                b = scan.angle_start
                idx = round(((r.bearing or 0.0) - b) / scan.angle_step) % scan.n
                opt = nav350.ReflectorOptData(
                    local_id=r.local_id or 0, global_id=r.global_id or 0, type=1, subtype=2,
                    quality=r.quality or 0, timestamp=ts, size=_mm(r.size or 0.08),
                    hit_count=3, mean_echo=3000, start_index=max(idx - 1, 0),
                    end_index=min(idx + 1, scan.n - 1),
                )
            # Both position blocks are sent whatever the format says, so either reading works.
            refl.append(nav350.Reflector(
                cartesian=(_mm(x), _mm(y)),
                polar=(_mm(math.hypot(x, y)), _mdeg(math.atan2(y, x))),
                opt=opt,
            ))
        landmarks = nav350.LandmarkData(filt, tuple(refl))
    dist = angl = rssi = None
    if mask in (1, 2) and st.scan_format[0] > 0:
        start = _mdeg(scan.angle_start)
        res = round(scan.angle_step * _MDEG_PER_RAD)
        r_mm = np.where(np.isfinite(scan.ranges), np.round(np.nan_to_num(scan.ranges) * 1000.0), 0)
        dist = nav350.Channel("DIST1", 1.0, 0.0, start, res, ts, r_mm.astype(np.uint32))
        if st.scan_format[0] == 2:
            ang = (start + res * np.arange(scan.n)) % 360_000
            angl = nav350.Channel("ANGL1", 1.0, 0.0, start, res, ts, ang.astype(np.uint32))
        if st.scan_format[1] and scan.rssi is not None:
            rs = np.clip(scan.rssi, 0, 65535).astype(np.uint32)
            rssi = nav350.Channel("RSSI1", 1.0, 0.0, start, res, ts, rs)
    return nav350.PoseDataAnswer(
        version=1, error_code=error, wait=wait, mask=mask, pose=pose, pose_opt=pose_opt,
        landmarks=landmarks, dist=dist, angl=angl, rssi=rssi, command=command,
    )


def wrong_mode_answer(command: str, wait: int, mask: int) -> nav350.PoseDataAnswer:
    return nav350.PoseDataAnswer(error_code=1, wait=wait, mask=mask, command=command)


def load_replay(path: str | Path) -> list[nav350.PoseDataAnswer]:
    """The pose/landmark answers of a ``.cola`` recording, in file order."""
    data = Path(path).read_bytes()
    framer = nav350.Framer()
    out: list[nav350.PoseDataAnswer] = []
    for tel in framer.feed(data):
        try:
            msg = nav350.decode(tel)
        except DecodeError:  # a damaged telegram in a recording is skipped, as a client would
            continue
        if isinstance(msg, nav350.PoseDataAnswer):
            out.append(msg)
    if not out:
        raise RecordingError(f"{Path(path).name}: no mNPOSGetData/mNLMDGetData answers to replay")
    return out


class NavEmulator:
    """A simulated NAV-350 TCP server. ``await start(host, port)`` → bound (host, port)."""

    def __init__(self, room: Room | Scene | None = None, trajectory: Trajectory | None = None,
                 model: SensorModel | None = None, seed: int = 0, *, people: int | People = 0,
                 dialect: Dialect | None = None, faults: Faults | None = None,
                 replay: Sequence[nav350.PoseDataAnswer] | None = None, stamp0_ms: int = 0,
                 initial_mode: int = nav350.MODE_STANDBY, mode_change_delay: float = 0.02,
                 cache_frames: int = 32, replay_start: int = 0) -> None:
        if replay is None and (room is None or trajectory is None):
            raise ValueError("NavEmulator needs a room and a trajectory, or a replay")
        self.sim = (
            FrameSimulator(room, trajectory, seed=seed, model=model, people=people,
                           stamp0_ms=stamp0_ms)
            if replay is None and room is not None and trajectory is not None else None
        )
        self.period = self.sim.model.scan_period if self.sim else 0.125
        self.replay = list(replay) if replay is not None else None
        #: the answer a connection's replay starts from (devices sharing one recording and one
        #: wire cache, each somewhere else along it)
        self.replay_start = replay_start
        self.dialect = dialect
        self.faults = faults or Faults()
        self.state = DeviceState(mode=initial_mode)
        self.mode_change_delay = mode_change_delay
        self._cache: OrderedDict[int, SimFrame] = OrderedDict()
        self._wire: OrderedDict[tuple[int, str, int, int, Dialect, tuple[int, ...]], bytes] = OrderedDict()
        self._cache_size = cache_frames
        self._server: asyncio.AbstractServer | None = None
        self._extra: list[asyncio.AbstractServer] = []
        self._tasks: set[asyncio.Task[None]] = set()
        self._t0 = 0.0
        self._conns = 0
        self.address: tuple[str, int] | None = None
        #: Frames served (all connections) and per-connection peers, for tests and metrics.
        self.answers_sent = 0
        self.connections_seen = 0
        #: mNPOSSetSpeed requests accepted and the latest one (the emulator does not use them
        #: for its own pose: the simulated trajectory is the truth).
        self.speeds_received = 0
        self.last_speed: nav350.SetSpeedRequest | None = None
        self._sessions: list[_Conn] = []

    # ------------------------------------------------------------------ lifecycle
    async def start(self, host: str = "127.0.0.1", port: int = 2111) -> tuple[str, int]:
        self._t0 = time.monotonic()
        self._server = await asyncio.start_server(self._serve, host, port)
        sock = self._server.sockets[0].getsockname()
        self.address = (str(sock[0]), int(sock[1]))
        log.info("NAV-350 emulator on %s:%d (dialect %s)", *self.address, self.dialect or "auto")
        return self.address

    async def add_port(self, host: str, port: int, dialect: Dialect | None) -> tuple[str, int]:
        """Listen on one more port of the same device (a NAV-350 serves 2111 and 2112, each
        with its own dialect setting). Call after :meth:`start`."""
        def serve(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
            self._spawn(r, w, dialect)

        srv = await asyncio.start_server(serve, host, port)
        self._extra.append(srv)
        sock = srv.sockets[0].getsockname()
        log.info("NAV-350 emulator also on %s:%d (dialect %s)", sock[0], sock[1], dialect or "auto")
        return str(sock[0]), int(sock[1])

    async def stop(self) -> None:
        for srv in self._extra:
            srv.close()
        if self._server is not None:
            self._server.close()
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)
        self._server = None
        self._extra.clear()

    async def serve_forever(self) -> None:
        assert self._server is not None
        await self._server.serve_forever()

    async def __aenter__(self) -> NavEmulator:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    def sessions(self) -> list[SessionSpan]:
        """Every connection served so far, oldest first (open ones have ``closed`` None)."""
        return [
            SessionSpan(c.index, c.peer, c.opened, c.closed, c.first_request, c.last_request,
                        c.requests)
            for c in self._sessions
        ]

    # ------------------------------------------------------------------ clock and frames
    def _now_k(self) -> float:
        return (time.monotonic() - self._t0) / self.period

    def latest_complete(self) -> int:
        """Index of the newest frame whose revolution is complete (-1 before the first)."""
        return math.floor(self._now_k() + 1e-9) - 1

    def frame(self, k: int) -> SimFrame:
        assert self.sim is not None
        f = self._cache.get(k)
        if f is None:
            f = self.sim.frame(k)
            self._cache[k] = f
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return f

    def truth_for_stamp(self, stamp_ms: int) -> Pose2D | None:
        """The true sensor pose at a frame's ``stamp_ms`` (None when replaying)."""
        if self.sim is None:
            return None
        return self.sim.truth(self.sim.index_for_stamp(stamp_ms))[0]

    def truth_end_for_stamp(self, stamp_ms: int) -> Pose2D | None:
        if self.sim is None:
            return None
        return self.sim.truth(self.sim.index_for_stamp(stamp_ms))[1]

    async def _wait_for_frame(self, wait: int) -> int:
        """wait 0: the newest complete frame now; wait 1: the next one to complete."""
        k_now = self._now_k()
        k = math.floor(k_now + 1e-9) - 1
        if wait or k < 0:
            k += 1
            await asyncio.sleep(max((k + 1 - k_now) * self.period, 0.0))
        return k

    def _answer_bytes(self, k: int, command: str, wait: int, mask: int, dialect: Dialect) -> bytes:
        st = self.state
        key = (k, command, wait, mask, dialect, (*st.scan_format, *st.pose_format, *st.landmark_format))
        b = self._wire.get(key)
        if b is None:
            if self.replay is not None:
                ans = self.replay[k]
                if command == "mNLMDGetData":
                    ans = replace(ans, command=command, pose=None, pose_opt=None)
                ans = replace(ans, wait=wait, mask=mask)
                # A device leaves out the channels the client's NAVScanDataFormat does not ask
                # for; a replay does too, so a client that skips RSSI gets no RSSI.
                mode, with_rssi = st.scan_format
                if not with_rssi:
                    ans = replace(ans, rssi=None)
                if mode != 2:
                    ans = replace(ans, angl=None)
                if mode == 0:
                    ans = replace(ans, dist=None)
            else:
                ans = answer_for_frame(self.frame(k), wait=wait, mask=mask, command=command, state=st)
            b = nav350.encode(ans, dialect)
            self._wire[key] = b
            while len(self._wire) > 4 * self._cache_size:
                self._wire.popitem(last=False)
        return b

    # ------------------------------------------------------------------ sessions
    def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._spawn(reader, writer, self.dialect)

    def _spawn(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
               dialect: Dialect | None) -> None:
        task = asyncio.ensure_future(self._session(reader, writer, dialect))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _session(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                       dialect: Dialect | None) -> None:
        peer = writer.get_extra_info("peername")
        self._conns += 1
        self.connections_seen += 1
        lim = self.faults.connections
        conn = _Conn(peer=str(peer), index=self._conns, faulty=lim is None or self._conns <= lim,
                     opened=time.monotonic(), replay_pos=self.replay_start)
        self._sessions.append(conn)
        framer = nav350.Framer(dialect=dialect)
        log.debug("client %s connected (#%d)", peer, conn.index)
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                for tel in framer.feed(data):
                    now = time.monotonic()
                    if conn.first_request is None:
                        conn.first_request = now
                    conn.last_request = now
                    conn.requests += 1
                    conn.dialect = tel.dialect
                    if not await self._handle(tel, conn, reader, writer):
                        return
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        except Exception:  # one broken session must not take the device down
            log.exception("emulator: session with %s failed", peer)
        finally:
            conn.closed = time.monotonic()
            writer.close()
            with contextlib.suppress(Exception):
                await writer.wait_closed()
            log.debug("client %s gone after %d answers", peer, conn.answers)

    async def _send(self, writer: asyncio.StreamWriter, data: bytes, delay: bool = True) -> None:
        if delay and self.faults.answer_delay > 0:
            await asyncio.sleep(self.faults.answer_delay)
        writer.write(data)
        await writer.drain()

    async def _handle(self, tel: nav350.Telegram, conn: _Conn, reader: asyncio.StreamReader,
                      writer: asyncio.StreamWriter) -> bool:
        """Answer one request; False closes the connection."""
        d: Dialect = tel.dialect

        async def say(msg: nav350.Message) -> None:
            await self._send(writer, nav350.encode(msg, d))

        try:
            msg = nav350.decode(tel)
        except DecodeError:
            await say(nav350.ErrorAnswer(5))  # invalid data
            return True
        match msg:
            case nav350.SetAccessModeRequest(level=lv, password=pw):
                ok = (lv == 3 and pw == nav350.PASSWORD_AUTHORIZED_CLIENT) or (
                    lv == 4 and pw == nav350.PASSWORD_SERVICE)
                conn.access = lv if ok else 0
                await say(nav350.SetAccessModeAnswer(1 if ok else 0))
            case nav350.ChangeStateRequest(mode=mode):
                await self._change_state(mode, conn, say)
            case nav350.WriteVariableRequest(name=name, values=vals):
                await self._write_variable(name, vals, conn, say)
            case nav350.ReadVariableRequest(name="SCdevicestate"):
                await say(nav350.DeviceStateAnswer(1))
            case nav350.ReadVariableRequest(name="DeviceIdent"):
                await say(nav350.DeviceIdentAnswer(DEVICE_NAME, DEVICE_VERSION))
            case nav350.ReadVariableRequest():
                await say(nav350.ErrorAnswer(3))  # unknown variable
            case nav350.GetPoseDataRequest(wait=w, mask=m) | nav350.GetLandmarkDataRequest(wait=w, mask=m):
                return await self._poll(msg, w, m, conn, reader, writer, d)
            case nav350.SetSpeedRequest():
                await self._set_speed(msg, say)
            case nav350.SetPoseRequest():
                name = nav350.msg_name(msg)
                await say(nav350.MethodAck(name))
                await say(nav350.UnknownTelegram("sAN", name, b"\x00" if d == "B" else b"0"))
            case nav350.EventRequest():
                await say(nav350.ErrorAnswer(1))
            case nav350.UnknownTelegram(cmd=cmd, name=name):
                await say(nav350.ErrorAnswer(_unknown_telegram_error(cmd, name)))
            case _:
                await say(nav350.ErrorAnswer(2))
        return True

    async def _change_state(self, mode: int, conn: _Conn, say: _Say) -> None:
        """mNEVAChangeState: the ack, the (delayed) mode change, its answer."""
        st = self.state
        if conn.access < 3:
            await say(nav350.ErrorAnswer(1))
            return
        await say(nav350.MethodAck("mNEVAChangeState"))
        if mode not in range(5):
            await say(nav350.ChangeStateAnswer(4, st.mode))  # value out of range
            return
        if self.mode_change_delay > 0:
            await asyncio.sleep(self.mode_change_delay)
        st.mode = mode
        await say(nav350.ChangeStateAnswer(0, mode))

    async def _write_variable(self, name: str, vals: Sequence[int], conn: _Conn, say: _Say) -> None:
        """sWN: store the formats and settings the client configures; acknowledge any name."""
        if conn.access < 3:
            await say(nav350.ErrorAnswer(1))
            return
        st = self.state
        if name == "NAVScanDataFormat":
            st.scan_format = (vals[0], vals[1])
        elif name == "NPOSPoseDataFormat":
            st.pose_format = (vals[0], vals[1])
        elif name == "NLMDLandmarkDataFormat":
            st.landmark_format = (vals[0], vals[1], vals[2])
        elif name == "NEVACurrLayer":
            st.layer = vals[0]
        elif name == "EIHstCola":
            st.host_cola = vals[0]
        elif name == "NLMDReflSize":
            st.refl_size = vals[0]
        await say(nav350.WriteAck(name))

    async def _set_speed(self, msg: nav350.SetSpeedRequest, say: _Say) -> None:
        # A synchronous method (no sMA): errorCode 0 in navigation mode, 1 (wrong
        # mode) otherwise. The client skips an sMA either way.
        if self.state.mode != nav350.MODE_NAVIGATION:
            await say(nav350.SetSpeedAnswer(1))
            return
        self.speeds_received += 1
        self.last_speed = msg
        await say(nav350.SetSpeedAnswer(0))

    async def _poll(self, msg: nav350.Message, wait: int, mask: int, conn: _Conn,
                    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, d: Dialect) -> bool:
        command = nav350.msg_name(msg)
        f = self.faults
        await self._send(writer, nav350.encode(nav350.MethodAck(command), d), delay=False)
        need = nav350.MODE_NAVIGATION if command == "mNPOSGetData" else nav350.MODE_LANDMARK
        if self.state.mode != need:
            await self._send(writer, nav350.encode(wrong_mode_answer(command, wait, mask), d))
            return True
        if (conn.faulty and not conn.stalled and f.stall_after is not None
                and conn.answers >= f.stall_after):
            conn.stalled = True
            if not await self._stall(reader):
                return False
        k = await self._wait_for_frame(wait)
        if self.replay is not None:
            # Each connection hears the recording from its start (``replay_start``), one answer
            # per scan tick.
            if conn.replay_pos >= len(self.replay):
                return False  # the recording is over
            k = conn.replay_pos
            conn.replay_pos += 1
        data = self._answer_bytes(k, command, wait, mask, d)
        conn.answers += 1
        if conn.faulty and f.corrupt_at is not None and conn.answers == f.corrupt_at:
            data = _corrupt(data, d)
        await self._send(writer, data)
        self.answers_sent += 1
        return not (conn.faulty and f.drop_after is not None and conn.answers >= f.drop_after)

    async def _stall(self, reader: asyncio.StreamReader) -> bool:
        """Stop answering: swallow requests until the client hangs up (False) or the stall
        ends (True: the pending poll is answered and the session goes on)."""
        async def swallow() -> None:
            while await reader.read(65536):
                pass

        try:
            await asyncio.wait_for(swallow(), self.faults.stall_seconds)
        except TimeoutError:
            return True
        except ConnectionError:
            return False
        return False


def _corrupt(data: bytes, d: Dialect) -> bytes:
    b = bytearray(data)
    mid = len(b) // 2
    if d == "B":
        b[mid] ^= 0x5A  # the XOR checksum no longer matches
    else:
        b[mid] = 0x03  # an ETX mid-frame: the telegram is cut short, the rest is garbage
    return bytes(b)
