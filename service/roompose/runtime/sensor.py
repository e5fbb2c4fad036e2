"""The async NAV-350 session: connect, probe, log in, configure, poll forever, reconnect.

One :class:`SensorClient` owns one TCP connection at a time. ``run()`` never returns and
never raises except :class:`asyncio.CancelledError`: timeouts, EOF, resets, ``sFA`` answers
and broken frames all end the current session, and the next one starts after a jittered,
capped exponential backoff. Frames go to the ``on_frame`` callback as :class:`ReceivedFrame`.

Session (PROTOCOL.md)::

    sRN SCdevicestate               (probe; the other dialect is tried when no answer comes)
    sMN SetAccessMode 3 F4724744
    sMN mNEVAChangeState 1          (standby)
    sWN NEVACurrLayer 0
    sWN NLMDLandmarkDataFormat 0 1 1
    sWN NAVScanDataFormat 1 0        (DIST1 only; 1 1 with RSSI1 when remission=True)
    sWN NPOSPoseDataFormat 1 1
    sMN mNEVAChangeState 4          (or 3 = landmark detection when use_device_pose=False)
    sMN mNPOSGetData 1 2            (or mNLMDGetData 1 2), again after every answer
    sMN mNPOSSetSpeed vx vy ω ts 0  (between two polls, when the service has a new vehicle
                                     velocity from odometry; at most every speed_interval_s)
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

from roompose.core.types import Scan
from roompose.errors import DecodeError, DeviceError, FenceLost, ProtocolError, SensorTimeout
from roompose.nav350 import (
    MODE_LANDMARK,
    MODE_NAVIGATION,
    MODE_STANDBY,
    PASSWORD_AUTHORIZED_CLIENT,
    ChangeStateAnswer,
    ChangeStateRequest,
    Dialect,
    ErrorAnswer,
    Framer,
    GetLandmarkDataRequest,
    GetPoseDataRequest,
    Message,
    MethodAck,
    PoseDataAnswer,
    ReadVariableRequest,
    SetAccessModeAnswer,
    SetAccessModeRequest,
    SetSpeedAnswer,
    SetSpeedRequest,
    Telegram,
    WriteVariableRequest,
    decode,
    decode_scan,
    encode,
    has_scan_channel,
    msg_cmd,
    msg_name,
    pose_answer_error_code,
    split_header,
    to_scan,
)
from roompose.runtime.retry import Backoff

log = logging.getLogger(__name__)

#: Telegrams larger than this are decoded in a thread, so a big (or hostile) answer does not
#: hold the event loop that every other sensor and the API share. A 1440-point answer with
#: RSSI is about 9 KB in CoLa B and 12 KB in CoLa A (6 and 7 KB without RSSI).
DECODE_INLINE_BYTES = 64 * 1024
#: Consecutive answers that cannot be decoded before the session is dropped and retried with
#: the reconnect backoff: a device that only sends garbage must not be re-polled at full speed.
MAX_MALFORMED_IN_A_ROW = 3

SensorState = Literal["connecting", "configuring", "streaming", "backoff", "stopped"]
DialectSetting = Literal["auto", "A", "B"]


@dataclass(frozen=True, slots=True)
class SensorConfig:
    """Connection and session settings of one NAV-350."""

    host: str
    port: int = 2111
    dialect: DialectSetting = "auto"
    #: True: navigation mode 4 + ``mNPOSGetData`` (device pose included);
    #: False: landmark-detection mode 3 + ``mNLMDGetData`` (scans without the device pose).
    use_device_pose: bool = True
    request_timeout: float = 2.0
    #: Mode changes take seconds on a real device (erase/load layout, start the motor).
    mode_change_timeout: float = 10.0
    connect_timeout: float = 3.0
    probe_timeout: float = 1.0
    backoff_base: float = 0.5
    backoff_cap: float = 10.0
    access_level: int = 3
    password: int = PASSWORD_AUTHORIZED_CLIENT
    layer: int = 0
    poll_wait: int = 1
    poll_mask: int = 2
    standby_timeout: float = 1.0
    #: Least time between two ``mNPOSSetSpeed`` requests (8 Hz: one per scan at most).
    speed_interval_s: float = 0.125
    #: Ask for the RSSI1 channel too. The localizer never reads it; without it an answer is a
    #: third to 40 % smaller and cheaper to decode, on the event loop every sensor shares.
    remission: bool = False
    #: The sensor's id in the service, so log lines name the vehicle, not only the address.
    name: str | None = None
    #: Deliver scan answers undecoded (``ReceivedFrame.content`` the telegram): the session
    #: reads only their errorCode, and whoever consumes the frames decodes them (the service:
    #: its workers). Off, the session decodes every answer and skips malformed ones itself.
    deliver_telegrams: bool = False

    @property
    def label(self) -> str:
        where = f"{self.host}:{self.port}"
        return f"{self.name} ({where})" if self.name else where


@dataclass(frozen=True, slots=True)
class ReceivedFrame:
    """One scan as received: the SI :class:`Scan`, or the device's answer as framed (the
    service decodes it in a worker process, off the event loop every sensor shares); wall and
    monotonic receive time, wire size, the answer's errorCode."""

    content: Scan | Telegram
    received_at: float
    received_mono: float
    nbytes: int = 0
    error_code: int = 0

    @property
    def scan(self) -> Scan:
        """The SI scan; decoded here when the frame holds the telegram (raises
        :class:`DecodeError`), so a consumer on the event loop pays for it only when it asks."""
        c = self.content
        return c if isinstance(c, Scan) else decode_scan(c.payload, c.dialect)


class _Closed(ConnectionError):
    """The device closed the connection (EOF)."""


class _MalformedAnswer(ProtocolError):
    """The expected answer arrived but could not be decoded."""


@dataclass
class _Conn:
    reader: asyncio.StreamReader
    writer: asyncio.StreamWriter
    framer: Framer
    dialect: Dialect
    #: framed telegrams not yet consumed, with the wall/monotonic time their last byte arrived
    pending: deque[tuple[Telegram, float, float]] = field(default_factory=deque)
    resyncs_seen: int = 0
    rx_wall: float = 0.0
    rx_mono: float = 0.0


def _new_counters() -> dict[str, Any]:
    return {
        "frames": 0,
        "bytes": 0,
        "resyncs": 0,
        "malformed": 0,
        "timeouts": 0,
        "reconnects": 0,
        "unexpected": 0,
        "callback_errors": 0,
        "sfa": {},
        "error_codes": {},
        # mNPOSSetSpeed: sent and answered 0, refused (errorCode / sFA / no answer),
        # superseded by a newer velocity before it could be sent.
        "speed_sent": 0,
        "speed_refused": 0,
        "speed_superseded": 0,
    }


class SensorClient:
    """The NAV-350 session task. Run ``await client.run()`` inside a TaskGroup; cancel it to stop.

    ``on_telegram`` (optional) sees every framed telegram received, raw bytes included —
    the recorder uses it to write a ``.cola`` file exactly as on the wire. ``on_sent``
    (optional) sees the frame of every ``mNPOSSetSpeed`` sent, so a recording keeps the
    odometry the device was given.
    """

    def __init__(
        self,
        config: SensorConfig,
        on_frame: Callable[[ReceivedFrame], None],
        *,
        on_telegram: Callable[[Telegram], None] | None = None,
        on_sent: Callable[[bytes], None] | None = None,
        rng: random.Random | None = None,
        may_send: Callable[[], bool] | None = None,
    ) -> None:
        self.config = config
        #: Fencing (several instances): checked before every connect and every request, so a
        #: session whose lease may have passed to another instance never reaches the device.
        self.may_send = may_send
        self.on_frame = on_frame
        self.on_telegram = on_telegram
        self.on_sent = on_sent
        #: The newest velocity to forward (None: nothing new since the last send).
        self._speed: SetSpeedRequest | None = None
        self._speed_sent_mono = -1e9
        self.state: SensorState = "stopped"
        self.counters: dict[str, Any] = _new_counters()
        self.dialect: Dialect | None = None if config.dialect == "auto" else config.dialect
        self.last_error: str | None = None
        self.last_error_at: float | None = None
        self.last_frame_at: float | None = None
        self.connected_since: float | None = None
        self._rng = rng or random.Random()
        self._conn: _Conn | None = None
        self._configured = False
        #: With ``deliver_telegrams``: decode the answers here until one decodes, because a
        #: consumer reported one it could not (``frame_undecodable``). A device sending
        #: garbage then meets the malformed-answer rule (backoff after a few in a row) instead
        #: of being re-polled at full speed while its answers are judged elsewhere. Kept over
        #: reconnects: the next session of such a device starts by checking.
        self._verify = False

    # ------------------------------------------------------------------ public
    def frame_undecodable(self, reason: str) -> None:
        """A consumer could not decode a delivered answer: counted as malformed, and the
        session checks the next answers itself until one decodes."""
        self.counters["malformed"] += 1
        self.last_error = f"malformed answer: {reason}"
        self.last_error_at = time.time()
        self._verify = True

    def status(self) -> dict[str, Any]:
        c = dict(self.counters)
        c["sfa"] = dict(self.counters["sfa"])
        c["error_codes"] = dict(self.counters["error_codes"])
        return {
            "host": self.config.host,
            "port": self.config.port,
            "state": self.state,
            "dialect": self.dialect,
            "mode": MODE_NAVIGATION if self.config.use_device_pose else MODE_LANDMARK,
            "connected": self._conn is not None,
            "connected_since": self.connected_since,
            "last_frame_at": self.last_frame_at,
            "last_error": self.last_error,
            # When: a reason from before the current streaming session is history, not state.
            "last_error_at": self.last_error_at,
            "counters": c,
        }

    def set_speed(self, req: SetSpeedRequest) -> None:
        """Forward the vehicle's velocity to the device before the next poll (never blocks).

        Only the newest velocity matters to the device, so an unsent older one is replaced.
        """
        if self._speed is not None:
            self.counters["speed_superseded"] += 1
        self._speed = req

    async def run(self) -> None:
        """Stream forever; returns only by cancellation (after trying to go to standby)."""
        attempt = 0
        try:
            while True:
                self.state = "connecting"
                frames_before = self.counters["frames"]
                try:
                    await self._session()
                except asyncio.CancelledError:
                    raise
                except FenceLost as exc:
                    # Local and usually brief (a late lease renewal): no backoff ladder, just
                    # wait until the lease is confirmed again, then reconnect at once.
                    self._fail(str(exc))
                    self._close()
                    self.state = "backoff"
                    while self.may_send is not None and not self.may_send():
                        await asyncio.sleep(0.1)
                    continue
                except TimeoutError:
                    self._fail(f"no connection within {self.config.connect_timeout:g} s")
                except (SensorTimeout, DeviceError, _Closed) as exc:
                    self._fail(str(exc))
                except (OSError, ProtocolError) as exc:
                    self._fail(f"{type(exc).__name__}: {exc}")
                except Exception as exc:  # a bug must not kill the sensor task
                    log.exception("sensor %s: unexpected error", self.config.label)
                    self._fail(f"{type(exc).__name__}: {exc}")
                # Not in a finally: on cancellation the open link is still needed for standby.
                self._close()
                if self.counters["frames"] > frames_before:
                    attempt = 0  # the link worked: start the backoff ladder again
                self.counters["reconnects"] += 1
                self.state = "backoff"
                await asyncio.sleep(self._backoff(attempt))
                attempt += 1
        except asyncio.CancelledError:
            await self._standby_on_cancel()
            self.state = "stopped"
            raise

    # ----------------------------------------------------------------- session
    def _backoff(self, attempt: int) -> float:
        c = self.config
        return Backoff(c.backoff_base, c.backoff_cap).delay(attempt, self._rng)

    def _fail(self, reason: str) -> None:
        self.last_error = reason
        self.last_error_at = time.time()
        log.warning("sensor %s: %s", self.config.label, reason)

    def _close(self) -> None:
        conn, self._conn = self._conn, None
        self._configured = False
        self.connected_since = None
        if conn is not None:
            conn.writer.close()

    def _check_fence(self) -> None:
        if self.may_send is not None and not self.may_send():
            raise FenceLost("lease not held (another instance may own it): not sending")

    async def _session(self) -> None:
        c = self.config
        self._check_fence()
        # asyncio.timeout, not wait_for: Python 3.11's wait_for drops a cancellation that
        # arrives as the connection completes, and the session then ran on after shutdown.
        async with asyncio.timeout(c.connect_timeout):
            reader, writer = await asyncio.open_connection(c.host, c.port)
        self.connected_since = time.time()
        self.state = "configuring"
        self._conn = conn = _Conn(reader, writer, Framer(self.dialect), self.dialect or "A")
        await self._probe(conn)
        await self._configure(conn)
        await self._stream(conn)

    async def _probe(self, conn: _Conn) -> None:
        c = self.config
        order: list[Dialect] = [self.dialect] if c.dialect != "auto" and self.dialect else []
        if not order:
            first: Dialect = self.dialect or "A"
            order = [first, "B" if first == "A" else "A"]
        for d in order:
            conn.dialect = d
            conn.framer = Framer(None if c.dialect == "auto" else d)
            conn.pending.clear()
            try:
                await self._request(
                    conn, ReadVariableRequest("SCdevicestate"), c.probe_timeout, probe=True
                )
            except SensorTimeout:
                continue
            except DeviceError:
                pass  # an sFA still proves the device reads this dialect
            detected = conn.framer.dialect or d
            conn.dialect = detected
            self.dialect = detected
            return
        raise SensorTimeout(f"no answer to sRN SCdevicestate in CoLa {' or '.join(order)}")

    async def _configure(self, conn: _Conn) -> None:
        c = self.config
        self.state = "configuring"
        ans = await self._request(
            conn, SetAccessModeRequest(c.access_level, c.password), c.request_timeout
        )
        if not (isinstance(ans, SetAccessModeAnswer) and ans.success == 1):
            raise DeviceError(f"login to access level {c.access_level} refused")
        await self._change_state(conn, MODE_STANDBY)
        writes = [
            WriteVariableRequest("NEVACurrLayer", (c.layer,)),
            WriteVariableRequest("NLMDLandmarkDataFormat", (0, 1, 1)),
            WriteVariableRequest("NAVScanDataFormat", (1, 1 if c.remission else 0)),
            WriteVariableRequest("NPOSPoseDataFormat", (1, 1)),
        ]
        for w in writes:
            try:
                await self._request(conn, w, c.request_timeout)
            except DeviceError as exc:
                # Older firmware lacks some format variables; the defaults still stream.
                log.warning("sensor %s: %s rejected (%s)", c.label, w.name, exc)
        await self._enter_mode(conn)

    async def _enter_mode(self, conn: _Conn) -> None:
        mode = MODE_NAVIGATION if self.config.use_device_pose else MODE_LANDMARK
        await self._change_state(conn, mode)
        self._configured = True

    async def _change_state(self, conn: _Conn, mode: int) -> None:
        ans = await self._request(conn, ChangeStateRequest(mode), self.config.mode_change_timeout)
        if not isinstance(ans, ChangeStateAnswer) or ans.error_code != 0:
            code = ans.error_code if isinstance(ans, ChangeStateAnswer) else None
            raise DeviceError(f"mNEVAChangeState {mode} failed (errorCode {code})", code)

    async def _stream(self, conn: _Conn) -> None:
        c = self.config
        req: Message = (
            GetPoseDataRequest(c.poll_wait, c.poll_mask)
            if c.use_device_pose
            else GetLandmarkDataRequest(c.poll_wait, c.poll_mask)
        )
        wrong_mode = 0
        malformed = 0
        while True:
            if self._speed is not None and (
                time.monotonic() - self._speed_sent_mono >= c.speed_interval_s
            ):
                await self._send_speed(conn)
            try:
                ans, tel = await self._request_t(
                    conn, req, c.request_timeout, raw=c.deliver_telegrams and not self._verify
                )
                ec, has_scan = self._answer_head(ans, tel)
            except (_MalformedAnswer, DecodeError) as exc:
                if isinstance(exc, DecodeError):
                    self.counters["malformed"] += 1
                malformed = self._bad_answer(malformed, str(exc))  # a few in a row end the session
                continue
            if ec:
                codes = self.counters["error_codes"]
                codes[ec] = codes.get(ec, 0) + 1
            if ec == 1:
                wrong_mode = await self._reenter_mode(conn, wrong_mode + 1)
                continue
            wrong_mode = 0
            if not has_scan:
                # No scan (e.g. errorCode 4 without channels): do not spin on a fast device.
                await asyncio.sleep(0.02)
                continue
            try:
                content: Scan | Telegram = tel
                if ans is not None:
                    assert isinstance(ans, PoseDataAnswer)  # _answer_head checked it
                    content = to_scan(ans)
            except DecodeError as exc:
                self.counters["malformed"] += 1
                malformed = self._bad_answer(malformed, str(exc))
                continue
            malformed = 0
            if ans is not None:  # decoded here: the device sends answers that decode again
                self._verify = False
            self._deliver(ReceivedFrame(content, conn.rx_wall, conn.rx_mono, tel.size, ec))

    @staticmethod
    def _answer_head(ans: Message | None, tel: Telegram) -> tuple[int, bool]:
        """(errorCode, whether a scan is there) of a poll's answer: from the decoded answer,
        or read off the telegram when it is delivered undecoded (``DecodeError`` if bad)."""
        if ans is None:
            return pose_answer_error_code(tel.payload, tel.dialect), has_scan_channel(tel.payload)
        if not isinstance(ans, PoseDataAnswer):
            raise ProtocolError(f"unexpected answer {type(ans).__name__} to a poll")
        return ans.error_code, ans.dist is not None

    def _bad_answer(self, in_a_row: int, why: str) -> int:
        """Count a malformed answer (``in_a_row`` before it); returns the new streak, and ends
        the session when it reaches ``MAX_MALFORMED_IN_A_ROW``."""
        in_a_row += 1
        self.last_error = f"malformed answer: {why}"
        self.last_error_at = time.time()
        if in_a_row >= MAX_MALFORMED_IN_A_ROW:
            raise ProtocolError(f"{in_a_row} malformed answers in a row (last: {why}); reconnecting")
        return in_a_row

    async def _reenter_mode(self, conn: _Conn, in_a_row: int) -> int:
        """ErrorCode 1, wrong operating mode (the device was switched or restarted its mode):
        enter the mode again on this connection; give up after a few tries in a row."""
        if in_a_row > 3:
            raise DeviceError("device keeps answering errorCode 1 (wrong mode)", 1)
        self.state = "configuring"
        await self._enter_mode(conn)
        return in_a_row

    def _deliver(self, frame: ReceivedFrame) -> None:
        """Hand one frame to the consumer; a consumer's failure is counted, never fatal."""
        self.state = "streaming"
        self.counters["frames"] += 1
        self.last_frame_at = frame.received_at
        try:
            self.on_frame(frame)
        except Exception:
            self.counters["callback_errors"] += 1
            log.exception("sensor %s: frame consumer failed", self.config.label)

    async def _send_speed(self, conn: _Conn) -> None:
        """One ``mNPOSSetSpeed``; a refusal is counted, it never ends the session."""
        speed, self._speed = self._speed, None
        assert speed is not None
        self._speed_sent_mono = time.monotonic()
        try:
            ans = await self._request(conn, speed, self.config.request_timeout)
        except (DeviceError, SensorTimeout, _MalformedAnswer) as exc:
            self.counters["speed_refused"] += 1
            log.debug("sensor %s: mNPOSSetSpeed refused: %s", self.config.host, exc)
            return
        if isinstance(ans, SetSpeedAnswer) and ans.error_code == 0:
            self.counters["speed_sent"] += 1
        else:
            self.counters["speed_refused"] += 1

    # ------------------------------------------------------------------- I/O
    async def _send(self, conn: _Conn, msg: Message) -> None:
        self._check_fence()
        data = encode(msg, conn.dialect)
        conn.writer.write(data)
        if self.on_sent is not None and isinstance(msg, SetSpeedRequest):
            self.on_sent(data)
        await conn.writer.drain()

    async def _next_telegram(self, conn: _Conn) -> Telegram:
        while not conn.pending:
            data = await conn.reader.read(65536)
            if not data:
                raise _Closed("device closed the connection")
            wall, mono = time.time(), time.monotonic()
            self.counters["bytes"] += len(data)
            conn.pending.extend((t, wall, mono) for t in conn.framer.feed(data))
            r = conn.framer.resyncs
            if r != conn.resyncs_seen:
                self.counters["resyncs"] += r - conn.resyncs_seen
                conn.resyncs_seen = r
        t, conn.rx_wall, conn.rx_mono = conn.pending.popleft()
        if self.on_telegram is not None:
            self.on_telegram(t)
        return t

    async def _request(
        self, conn: _Conn, msg: Message, timeout: float, *, probe: bool = False
    ) -> Message:
        ans = (await self._request_t(conn, msg, timeout, probe=probe))[0]
        assert ans is not None  # only a raw request leaves its answer undecoded
        return ans

    async def _request_t(
        self, conn: _Conn, msg: Message, timeout: float, *, probe: bool = False,
        raw: bool = False,
    ) -> tuple[Message | None, Telegram]:
        """Send ``msg`` and wait for its answer, skipping ``sMA`` acks and stray telegrams.
        ``raw``: the answer is returned undecoded (None, its telegram)."""
        name = msg_name(msg)
        want_cmd = {"sMN": "sAN", "sWN": "sWA", "sRN": "sRA", "sEN": "sEA"}[msg_cmd(msg)]
        await self._send(conn, msg)
        try:
            async with asyncio.timeout(timeout):
                while True:
                    tel = await self._next_telegram(conn)
                    if raw and self._is_answer_to(tel, want_cmd, name):
                        return None, tel
                    try:
                        ans = (
                            await asyncio.to_thread(decode, tel)
                            if tel.size > DECODE_INLINE_BYTES
                            else decode(tel)
                        )
                    except DecodeError as exc:
                        self.counters["malformed"] += 1
                        log.debug("sensor %s: malformed telegram: %s", self.config.label, exc)
                        if self._is_answer_to(tel, want_cmd, name):
                            raise _MalformedAnswer(str(exc)) from exc
                        continue
                    if isinstance(ans, ErrorAnswer):
                        sfa = self.counters["sfa"]
                        sfa[ans.code] = sfa.get(ans.code, 0) + 1
                        raise DeviceError(
                            f"sFA {ans.code:#x} ({ans.meaning}) to {msg_cmd(msg)} {name}",
                            ans.code,
                        )
                    if msg_cmd(ans) == want_cmd and msg_name(ans) == name:
                        return ans, tel
                    if isinstance(ans, MethodAck) and ans.name == name:
                        continue
                    self.counters["unexpected"] += 1
        except TimeoutError:
            if not probe:  # a silent probe in the wrong dialect is expected, not a fault
                self.counters["timeouts"] += 1
            raise SensorTimeout(
                f"no answer to {msg_cmd(msg)} {name} within {timeout:g} s"
            ) from None

    @staticmethod
    def _is_answer_to(tel: Telegram, cmd: str, name: str) -> bool:
        try:
            c, n, _ = split_header(tel.payload, tel.dialect)
        except DecodeError:
            return False
        return c == cmd and n == name

    async def _standby_on_cancel(self) -> None:
        conn = self._conn
        if conn is None or not self._configured:
            self._close()
            return
        try:
            async with asyncio.timeout(self.config.standby_timeout):
                await self._request(conn, ChangeStateRequest(MODE_STANDBY), 1e9)
        except (Exception, asyncio.CancelledError):  # best effort on the way out
            pass
        finally:
            self._close()


async def run_until(client: SensorClient, seconds: float | None) -> None:
    """Run ``client`` for ``seconds`` (forever when None), then cancel it cleanly."""
    task = asyncio.create_task(client.run())
    try:
        if seconds is None:
            await task
        else:
            await asyncio.sleep(seconds)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
