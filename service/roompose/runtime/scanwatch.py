"""The latest scan of a sensor in the room frame, kept only for sensors someone watches.

A frame tap on each pipeline remembers the last few scans, but only within
``WATCH_S`` of the last request for that sensor: a sensor nobody looks at costs one clock
read per frame. A request takes the scan before the latest pose, maps it into the room frame by its own
pose, de-skewed by the motion up to the latest pose (the pose at that scan's end), once per
pose however often it is asked.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from roompose.core.scanroom import scan_in_room
from roompose.core.types import FloatArray, Scan
from roompose.errors import DecodeError
from roompose.poses import PoseMessage
from roompose.runtime.pipeline import SensorPipeline
from roompose.runtime.sensor import ReceivedFrame

#: Seconds a sensor stays watched after its last scan request.
WATCH_S = 30.0
#: Scans kept per watched sensor: enough to cover the pose lagging its scan by a few frames.
KEEP_SCANS = 8


@dataclass(frozen=True, slots=True)
class RoomScan:
    """One localized scan: ``points`` (k, 2) in the room frame, metres."""

    sensor: str
    seq: int
    stamp: str
    sensor_ts_ms: int
    room_id: str
    status: str
    T_room_vehicle: tuple[float, float, float]
    T_room_sensor: tuple[float, float, float]
    points: FloatArray
    returns: int
    decimation: int
    seq_after: int  # the pose that followed (gave the motion during the scan)


class _Watch:
    def __init__(self) -> None:
        self.until = 0.0
        self.scans: collections.deque[Scan] = collections.deque(maxlen=KEEP_SCANS)
        self.cache: dict[int, RoomScan] = {}  # max_points -> last answer (same pose)


class ScanWatch:
    def __init__(self, pipelines: dict[str, SensorPipeline]) -> None:
        self.pipelines = pipelines
        self._watches: dict[str, _Watch] = {}

    def _watch(self, sensor: str) -> _Watch:
        w = self._watches.get(sensor)
        if w is None:
            w = self._watches[sensor] = _Watch()

            def tap(_sensor: str, frame: ReceivedFrame, w: _Watch = w) -> None:
                if time.monotonic() < w.until:
                    with contextlib.suppress(DecodeError):  # counted by the pipeline
                        w.scans.append(frame.scan)
                elif w.scans:
                    w.scans.clear()
                    w.cache.clear()

            self.pipelines[sensor].frame_taps.append(tap)
        w.until = time.monotonic() + WATCH_S
        return w

    def latest(self, sensor: str, max_points: int) -> RoomScan | None:
        """The scan before the sensor's latest pose, in the room frame by its own pose, or
        None (fewer than two positioned poses in one room yet, or the scan arrived before the
        sensor was watched). One frame behind on purpose: the pose that follows a scan is the
        pose at its end, so the motion during it is known, not extrapolated."""
        w = self._watch(sensor)
        p = self.pipelines[sensor]
        msg = p.current_pose()
        end = msg.position() if msg is not None else None
        if msg is None or end is None or msg.room_id is None:
            return None
        hit = w.cache.get(max_points)
        if hit is not None and hit.seq_after == msg.seq:
            return hit
        prev = _previous(p, msg)
        if prev is None:
            return None
        scan = next((s for s in reversed(w.scans) if s.stamp_ms == int(prev["sensor_ts_ms"])), None)
        if scan is None:
            return None
        pose = (float(prev["x"]), float(prev["y"]), float(prev["theta"]))
        pts, T_room_sensor, n, step = scan_in_room(
            scan, np.array(pose), np.asarray(p.mount, dtype=np.float64), max_points,
            T_room_vehicle_next=np.array(end),
            next_dt_s=(msg.sensor_ts_ms - scan.stamp_ms) / 1000.0,
        )
        out = RoomScan(
            sensor=sensor, seq=int(prev["seq"]), stamp=str(prev["stamp"]),
            sensor_ts_ms=scan.stamp_ms, room_id=msg.room_id, status=str(prev["status"]),
            T_room_vehicle=pose,
            T_room_sensor=(float(T_room_sensor[0]), float(T_room_sensor[1]), float(T_room_sensor[2])),
            points=pts, returns=n, decimation=step, seq_after=msg.seq,
        )
        w.cache[max_points] = out
        return out

    async def wait_latest(self, sensor: str, max_points: int, timeout_s: float) -> RoomScan | None:
        """:meth:`latest`, waiting up to ``timeout_s`` for a first pair (a sensor just watched
        has no scan kept yet; the next frame brings one)."""
        deadline = time.monotonic() + timeout_s
        while True:
            out = self.latest(sensor, max_points)
            if out is not None or time.monotonic() >= deadline:
                return out
            await asyncio.sleep(0.02)


def _previous(p: SensorPipeline, msg: PoseMessage) -> dict[str, Any] | None:
    """The positioned pose before ``msg`` in the pipeline's history, in the same room (the
    history rows are the serialised wire form, see ``SensorPipeline.history``)."""
    for seq, _stamp, raw in reversed(p.history):
        if seq >= msg.seq:
            continue
        prev: dict[str, Any] = json.loads(raw)
        if prev.get("x") is None or prev.get("theta") is None or prev.get("room_id") != msg.room_id:
            return None
        return prev
    return None
