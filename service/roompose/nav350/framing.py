"""Incremental CoLa A / CoLa B framing: bytes in any chunking, complete telegrams out.

CoLa A: ``STX (0x02) + ASCII payload + ETX (0x03)``, no length, no checksum.
CoLa B: ``02 02 02 02 + uint32 BE payload length + payload + XOR(payload)``.

The framer never raises from :meth:`Framer.feed` unless built with ``strict=True``: a stream
from a device must survive garbage, so bad frames are dropped, counted and remembered in
:attr:`Framer.errors`. Buffering is bounded by the size limits: an over-long CoLa A frame is
discarded as soon as it passes ``max_a`` bytes, a CoLa B length field above ``max_b`` is
rejected before any of its payload is buffered.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from roompose.errors import FramingError

Dialect = Literal["A", "B"]

STX = 0x02
ETX = 0x03
B_MAGIC = b"\x02\x02\x02\x02"
B_HEADER = 8  # magic + length
_S = ord("s")

DEFAULT_MAX_A = 35_000
DEFAULT_MAX_B = 1 << 20


@dataclass(frozen=True, slots=True)
class Telegram:
    """One framed telegram: ``payload`` without framing bytes, ``raw`` exactly as on the wire."""

    dialect: Dialect
    payload: bytes
    raw: bytes

    @property
    def size(self) -> int:
        return len(self.raw)


def xor_checksum(payload: bytes) -> int:
    """CoLa B checksum: XOR of every payload byte."""
    if not payload:
        return 0
    return int(np.bitwise_xor.reduce(np.frombuffer(payload, dtype=np.uint8)))


def frame_a(payload: bytes) -> bytes:
    return b"\x02" + payload + b"\x03"


def frame_b(payload: bytes) -> bytes:
    return B_MAGIC + len(payload).to_bytes(4, "big") + payload + bytes((xor_checksum(payload),))


def frame(payload: bytes, dialect: Dialect) -> bytes:
    return frame_a(payload) if dialect == "A" else frame_b(payload)


class Framer:
    """Incremental framer for one byte stream.

    ``dialect=None`` detects the dialect from the first frame start: four STX bytes mean
    CoLa B, STX + ``s`` (every command type starts with it) means CoLa A; any other STX is
    noise and skipped. Once detected the dialect stays fixed.

    Counters: ``frames``, ``bytes_in``, ``skipped_bytes`` (garbage outside frames),
    ``resyncs`` (times the framer had to hunt for a new frame start after garbage or a bad
    frame), ``bad_checksum``, ``oversized``, ``bad_length``.
    """

    def __init__(
        self,
        dialect: Dialect | None = None,
        max_a: int = DEFAULT_MAX_A,
        max_b: int = DEFAULT_MAX_B,
        *,
        strict: bool = False,
        keep_errors: int = 16,
    ) -> None:
        self.dialect: Dialect | None = dialect
        self.max_a = max_a
        self.max_b = max_b
        self.strict = strict
        self._buf = bytearray()
        # CoLa A: how much of the buffer (after STX) is known to contain no ETX/STX.
        self._scanned = 0
        # CoLa A: bytes of an oversized frame still being thrown away until its ETX.
        self._discarding = False
        self.errors: deque[FramingError] = deque(maxlen=keep_errors)
        self.frames = 0
        self.bytes_in = 0
        self.skipped_bytes = 0
        self.resyncs = 0
        self.bad_checksum = 0
        self.oversized = 0
        self.bad_length = 0
        self._in_garbage = False

    # ------------------------------------------------------------------ public
    @property
    def buffered(self) -> int:
        """Bytes held for an incomplete telegram."""
        return len(self._buf)

    def counters(self) -> dict[str, int]:
        return {
            "frames": self.frames,
            "bytes_in": self.bytes_in,
            "skipped_bytes": self.skipped_bytes,
            "resyncs": self.resyncs,
            "bad_checksum": self.bad_checksum,
            "oversized": self.oversized,
            "bad_length": self.bad_length,
        }

    def reset(self) -> None:
        """Drop any partial telegram (e.g. after a reconnect); counters and dialect stay."""
        self._buf.clear()
        self._scanned = 0
        self._discarding = False
        self._in_garbage = False

    def feed(self, data: bytes) -> list[Telegram]:
        """Append ``data`` and return every telegram completed by it, in order."""
        self.bytes_in += len(data)
        self._buf += data
        out: list[Telegram] = []
        while True:
            if self.dialect is None and not self._detect():
                break
            t = self._next_a() if self.dialect == "A" else self._next_b()
            if t is None:
                break
            self.frames += 1
            out.append(t)
        return out

    # ----------------------------------------------------------------- helpers
    def _skip(self, n: int) -> None:
        if n <= 0:
            return
        if not self._in_garbage:
            self.resyncs += 1
            self._in_garbage = True
        self.skipped_bytes += n
        del self._buf[:n]

    def _error(self, err: FramingError) -> None:
        self.errors.append(err)
        self.resyncs += 1
        if self.strict:
            raise err

    def _detect(self) -> bool:
        buf = self._buf
        while True:
            i = buf.find(STX)
            if i < 0:
                self._skip(len(buf))
                return False
            self._skip(i)
            if len(buf) < 2:
                return False
            if buf[1] == _S:  # every CoLa A telegram starts with its command type 's..'
                self.dialect = "A"
                return True
            if buf[1] == STX:
                if len(buf) < 4:
                    return False
                if buf[:4] == B_MAGIC:
                    self.dialect = "B"
                    return True
            # A stray STX (noise before the first telegram): skip it and look again.
            self._skip(1)

    # Flat on purpose (over 60 lines): the byte-level CoLa A state machine runs per received
    # chunk; its states share the buffer and cursor, which helpers would pass back and forth.
    def _next_a(self) -> Telegram | None:
        buf = self._buf
        while True:
            if self._discarding:
                j = buf.find(ETX)
                if j < 0:
                    k = buf.rfind(STX)
                    if k >= 0:  # a fresh frame started inside the junk
                        self.skipped_bytes += k
                        del buf[:k]
                        self._discarding = False
                        self._scanned = 0
                        continue
                    self.skipped_bytes += len(buf)
                    buf.clear()
                    return None
                self.skipped_bytes += j + 1
                del buf[: j + 1]
                self._discarding = False
                self._scanned = 0
                continue
            if not buf:
                return None
            if buf[0] != STX:
                i = buf.find(STX)
                self._skip(len(buf) if i < 0 else i)
                if i < 0:
                    return None
            self._in_garbage = False
            start = max(1, self._scanned)
            e = buf.find(ETX, start)
            s = buf.find(STX, start, e if e >= 0 else len(buf))
            if s >= 0:
                # A new STX before this frame's ETX: the partial frame was cut; restart there.
                self._error(FramingError(f"CoLa A frame interrupted by STX after {s - 1} bytes"))
                self.skipped_bytes += s
                del buf[:s]
                self._scanned = 0
                continue
            if e < 0:
                if len(buf) - 1 > self.max_a:
                    self.oversized += 1
                    self.skipped_bytes += len(buf)
                    buf.clear()
                    self._discarding = True
                    self._scanned = 0
                    self._error(FramingError(
                        f"CoLa A frame exceeds {self.max_a} bytes without ETX"))
                    continue
                self._scanned = len(buf)
                return None
            self._scanned = 0
            if e - 1 > self.max_a:
                self.oversized += 1
                self.skipped_bytes += e + 1
                del buf[: e + 1]
                self._error(FramingError(f"CoLa A frame exceeds {self.max_a} bytes without ETX"))
                continue
            raw = bytes(buf[: e + 1])
            del buf[: e + 1]
            return Telegram("A", raw[1:-1], raw)

    def _next_b(self) -> Telegram | None:
        buf = self._buf
        while True:
            if buf[:4] != B_MAGIC:
                i = buf.find(B_MAGIC)
                if i < 0:
                    # Keep a trailing partial magic (up to 3 STX bytes).
                    keep = 0
                    while keep < 3 and keep < len(buf) and buf[-1 - keep] == STX:
                        keep += 1
                    self._skip(len(buf) - keep)
                    return None
                self._skip(i)
                continue
            self._in_garbage = False
            if len(buf) < B_HEADER:
                return None
            n = int.from_bytes(buf[4:8], "big")
            if n == 0:
                self.bad_length += 1
                self.skipped_bytes += B_HEADER
                del buf[:B_HEADER]
                self._error(FramingError("CoLa B frame with zero payload length"))
                continue
            if n > self.max_b:
                self.oversized += 1
                # Drop only the magic: whatever follows is re-examined as possible frames.
                self.skipped_bytes += 4
                del buf[:4]
                self._error(FramingError(f"CoLa B payload length {n} exceeds limit {self.max_b}"))
                continue
            total = B_HEADER + n + 1
            if len(buf) < total:
                return None
            payload = bytes(buf[B_HEADER : B_HEADER + n])
            got = buf[total - 1]
            want = xor_checksum(payload)
            if got != want:
                self.bad_checksum += 1
                # The length may be what is wrong; rescan from the next byte so that a good
                # frame hidden inside the bogus span is still found.
                self.skipped_bytes += 1
                del buf[:1]
                self._error(FramingError(
                    f"CoLa B checksum mismatch: computed 0x{want:02X}, received 0x{got:02X}"))
                continue
            raw = bytes(buf[:total])
            del buf[:total]
            return Telegram("B", payload, raw)


def frame_one(data: bytes, dialect: Dialect | None = None, **limits: int) -> Telegram:
    """Frame exactly one telegram from ``data`` or raise :class:`FramingError`.

    For tests and tools: garbage, a bad frame, an incomplete frame or trailing bytes all raise.
    """
    f = Framer(dialect, strict=True, **limits)
    out = f.feed(data)
    if f.skipped_bytes:
        raise FramingError(f"{f.skipped_bytes} bytes outside any frame")
    if not out:
        raise FramingError(f"incomplete telegram ({f.buffered} bytes buffered)")
    if len(out) > 1 or f.buffered:
        raise FramingError("trailing bytes after the telegram")
    return out[0]
