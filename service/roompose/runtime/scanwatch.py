"""The latest scan of a sensor in the room frame, kept only for sensors someone watches.

A frame tap on each pipeline remembers the last few scans, but only within
``WATCH_S`` of the last request for that sensor: a sensor nobody looks at costs one clock
read per frame. A request pairs the sensor's latest pose with the scan it was computed from
(same ``sensor_ts_ms``) and maps that scan into the room frame once per pose.
"""

from __future__ import annotations

import asyncio
import collections
import json
import time
from dataclasses import dataclass, replace

import numpy as np

from roompose.core.scanroom import scan_in_room
from roompose.core.types import FloatArray, Scan
from roompose.poses import PoseMessage
from roompose.runtime.pipeline import Frame, SensorPipeline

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

            def tap(_sensor: str, frame: Frame, w: _Watch = w) -> None:
                if time.monotonic() < w.until:
                    w.scans.append(frame.scan)
                elif w.scans:
                    w.scans.clear()
                    w.cache.clear()

            self.pipelines[sensor].frame_taps.append(tap)
        w.until = time.monotonic() + WATCH_S
        return w

    def latest(self, sensor: str, max_points: int) -> RoomScan | None:
        """The sensor's latest pose with its scan in the room frame, or None (no pose with a
        position yet, or its scan arrived before the sensor was watched)."""
        w = self._watch(sensor)
        p = self.pipelines[sensor]
        msg = p.current_pose()
        pos = msg.position() if msg is not None else None
        if msg is None or pos is None or msg.room_id is None:
            return None
        hit = w.cache.get(max_points)
        if hit is not None and hit.seq == msg.seq:
            return hit if hit.status == msg.status else _restatus(hit, msg.status)
        scan = next((s for s in reversed(w.scans) if s.stamp_ms == msg.sensor_ts_ms), None)
        if scan is None:
            return None
        pose = np.array(pos, dtype=np.float64)
        mount = np.asarray(p.mount, dtype=np.float64)
        prev, dt_s = _previous_pose(p, msg)
        pts, T_room_sensor, n, step = scan_in_room(
            scan, pose, mount, max_points, prev_T_room_vehicle=prev, prev_dt_s=dt_s
        )
        out = RoomScan(
            sensor=sensor, seq=msg.seq, stamp=msg.stamp, sensor_ts_ms=msg.sensor_ts_ms,
            room_id=msg.room_id, status=msg.status, T_room_vehicle=pos,
            T_room_sensor=(float(T_room_sensor[0]), float(T_room_sensor[1]), float(T_room_sensor[2])),
            points=pts, returns=n, decimation=step,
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


def _previous_pose(p: SensorPipeline, msg: PoseMessage) -> tuple[FloatArray | None, float]:
    """The pose before ``msg`` in the pipeline's history, in the same room, and the seconds
    between the two scans (device clock): what the scan's motion is estimated from."""
    for seq, _stamp, raw in reversed(p.history):
        if seq >= msg.seq:
            continue
        # History rows are the serialised wire form (see SensorPipeline.history).
        prev = json.loads(raw)
        if prev.get("x") is None or prev.get("room_id") != msg.room_id:
            return None, 0.0
        dt_s = (msg.sensor_ts_ms - int(prev["sensor_ts_ms"])) / 1000.0
        return np.array([prev["x"], prev["y"], prev["theta"]], dtype=np.float64), dt_s
    return None, 0.0


def _restatus(r: RoomScan, status: str) -> RoomScan:
    # The same pose turned stale: answer with its current status, not the cached one.
    return replace(r, status=status)
