"""``.cola`` recordings: the raw telegrams received from a sensor, exactly as on the wire.

A recording is the concatenation of the frames the device sent (CoLa A or CoLa B, detected
from the first bytes). :class:`RecordingWriter` writes one, :class:`RecordingSource` replays
it as the same :class:`~roompose.runtime.sensor.ReceivedFrame` objects the live client makes
(as fast as possible, or paced by the device timestamps), :func:`read_scans` is the
synchronous form for the CLI. Telegrams without a scan (acks, login answers) are skipped;
malformed ones are counted and skipped.

Odometry: the ``sMN mNPOSSetSpeed`` requests the client sent to the device are written into
the same file, framed as on the wire (``SensorClient(on_sent=…)``, ``roompose sim
--odometry``). Readers that predate them skip them like any other non-scan telegram, so old
and new files read alike; :func:`read_odometry` / :func:`read_scans_with_odometry` turn them
into :class:`~roompose.core.odometry.OdometrySample` twists (vehicle frame, device clock).
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from roompose.core.odometry import OdometrySample
from roompose.core.types import Scan
from roompose.errors import DecodeError, RecordingError
from roompose.nav350 import (
    COORD_BASE_VEHICLE,
    Framer,
    PoseDataAnswer,
    ScanDataTelegram,
    SetSpeedRequest,
    Telegram,
    decode,
    speed_si,
    to_scan,
)
from roompose.runtime.sensor import ReceivedFrame

CHUNK = 1 << 16
#: Odometry stamped up to this long after a scan is handed out with it: the client sends the
#: velocity of a scan's moment only after that scan's answer, so a scan's odometry follows it.
ODOMETRY_LOOKAHEAD_MS = 250
#: Longest pause replayed in paced mode: a recording that spans a reconnect should not hang.
MAX_PACED_GAP_S = 1.0


class RecordingWriter:
    """Append received telegrams (or raw bytes) to a ``.cola`` file."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._f: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(f"cannot write {self.path}: {exc.strerror}") from exc
        self.telegrams = 0
        self.bytes = 0

    def write(self, data: bytes) -> None:
        if self._f is None:
            raise RecordingError(f"{self.path} is closed")
        self._f.write(data)
        self.bytes += len(data)

    def write_telegram(self, tel: Telegram) -> None:
        self.write(tel.raw)
        self.telegrams += 1

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _open(path: str | os.PathLike[str]) -> BinaryIO:
    p = Path(path)
    try:
        return open(p, "rb")
    except FileNotFoundError:
        raise RecordingError(f"recording {p} does not exist") from None
    except IsADirectoryError:
        raise RecordingError(f"recording {p} is a directory") from None
    except OSError as exc:
        raise RecordingError(f"cannot read recording {p}: {exc.strerror}") from exc


class _Decoder:
    """Framer + decoder + SI conversion shared by the sync and async readers."""

    def __init__(self) -> None:
        self.framer = Framer()
        self.malformed = 0
        self.frames = 0
        #: Odometry (mNPOSSetSpeed) seen while scanning, when ``keep_odometry`` is set.
        self.odometry: list[OdometrySample] = []
        self.keep_odometry = False

    def scans(self, chunk: bytes) -> list[tuple[Scan, int, int]]:
        """(scan, wire size, errorCode) of every scan telegram completed by ``chunk``."""
        out: list[tuple[Scan, int, int]] = []
        for tel in self.framer.feed(chunk):
            try:
                msg = decode(tel)
                if isinstance(msg, SetSpeedRequest):
                    if self.keep_odometry and msg.coord_base == COORD_BASE_VEHICLE:
                        self.odometry.append(
                            OdometrySample(stamp_ms=msg.timestamp, twist=speed_si(msg))
                        )
                    continue
                if not isinstance(msg, PoseDataAnswer | ScanDataTelegram):
                    continue
                if isinstance(msg, PoseDataAnswer) and msg.dist is None:
                    continue  # an answer without a scan (mask 0, errorCode without data)
                scan = to_scan(msg)
            except DecodeError:
                self.malformed += 1
                continue
            ec = msg.error_code if isinstance(msg, PoseDataAnswer) else 0
            self.frames += 1
            out.append((scan, tel.size, ec))
        return out


def read_scans(path: str | os.PathLike[str]) -> Iterator[Scan]:
    """Every scan of a recording, in order. Raises :class:`RecordingError` when it holds none."""
    dec = _Decoder()
    with _open(path) as f:
        while chunk := f.read(CHUNK):
            for scan, _, _ in dec.scans(chunk):
                yield scan
    if dec.frames == 0:
        raise RecordingError(f"recording {Path(path)} holds no scan frames")


def read_odometry(path: str | os.PathLike[str]) -> list[OdometrySample]:
    """The odometry (``mNPOSSetSpeed`` twists, vehicle frame) recorded in a file, in file order.

    Empty for recordings without odometry (every recording made before it existed).
    """
    dec = _Decoder()
    dec.keep_odometry = True
    with _open(path) as f:
        while chunk := f.read(CHUNK):
            dec.scans(chunk)
    return dec.odometry


def read_scans_with_odometry(
    path: str | os.PathLike[str],
) -> Iterator[tuple[Scan, tuple[OdometrySample, ...]]]:
    """Every scan with the recorded odometry that became available up to it, in stamp order.

    Each sample is handed out once, with the first scan whose stamp is at most
    :data:`ODOMETRY_LOOKAHEAD_MS` before the sample's; feed them to an ``OdometryBuffer``
    before localizing the scan. Raises :class:`RecordingError` when the file holds no scans.
    """
    samples = sorted(read_odometry(path), key=lambda s: s.stamp_ms)
    i = 0
    for scan in read_scans(path):
        j = i
        while j < len(samples) and samples[j].stamp_ms <= scan.stamp_ms + ODOMETRY_LOOKAHEAD_MS:
            j += 1
        yield scan, tuple(samples[i:j])
        i = j


class RecordingSource:
    """Async iterator of :class:`ReceivedFrame` from a ``.cola`` file.

    ``paced=True`` sleeps between frames by the difference of their device timestamps
    (uint32 ms clock, wrap-around handled; gaps capped at :data:`MAX_PACED_GAP_S`).
    ``received_at``/``received_mono`` are the replay's own clock readings.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        paced: bool = False,
        *,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = Path(path)
        self.paced = paced
        # Injectable clock: paced replay is tested without wall-clock timing.
        self._sleep = sleep
        self._monotonic = monotonic
        self._dec = _Decoder()
        self._f = _open(self.path)  # fail early on a missing file

    @property
    def frames(self) -> int:
        return self._dec.frames

    @property
    def malformed(self) -> int:
        return self._dec.malformed

    def counters(self) -> dict[str, int]:
        return {"frames": self.frames, "malformed": self.malformed, **self._dec.framer.counters()}

    def __aiter__(self) -> AsyncIterator[ReceivedFrame]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[ReceivedFrame]:
        last_ts: int | None = None
        next_mono = self._monotonic()
        try:
            while True:
                chunk = await asyncio.to_thread(self._f.read, CHUNK)
                if not chunk:
                    break
                for scan, size, ec in self._dec.scans(chunk):
                    if self.paced:
                        if last_ts is not None:
                            dt = ((scan.stamp_ms - last_ts) & 0xFFFFFFFF) / 1000.0
                            next_mono += min(dt, MAX_PACED_GAP_S)
                            delay = next_mono - self._monotonic()
                            if delay > 0:
                                await self._sleep(delay)
                        else:
                            next_mono = self._monotonic()
                        last_ts = scan.stamp_ms
                    else:
                        await asyncio.sleep(0)  # let other tasks run during a fast replay
                    yield ReceivedFrame(scan, time.time(), self._monotonic(), size, ec)
        finally:
            self._f.close()
        if self._dec.frames == 0:
            raise RecordingError(f"recording {self.path} holds no scan frames")

    def close(self) -> None:
        self._f.close()
