"""One sensor's pipeline: sensor task → ring → pinned worker → pose bus (+ REST state, history).

The sensor callback only pushes into the ring (never waits). The processing task takes one
frame at a time, so frames of a sensor are localized in order; a room switch or an initial
pose takes the same lock, so it lands *between* two frames.

A frame that has waited longer than ``pipeline.frame_deadline_s`` when its turn comes is
dropped and counted (``late``), not published: its pose would be older than anyone wants.
When it (or a frame the full ring dropped) came right after a localized frame it still goes
to the worker with the next one, to be fitted first (``bridge_late_frames``, ``LateRun``): a
dropped frame would otherwise leave the next predicted across two scan periods or more,
loose enough for the tracker's seeding search, so a busy worker's drops would make its next
frames several times dearer. A
sensor whose frames search or cost much (a pose-less estimate, two frames in a row that the
scan did not confirm, or ``LANE_SLOW_FRAMES`` that each took over ``LANE_SLOW_CPU_S`` of
worker CPU: :class:`LaneRuns`) goes to the worker pool's search lane with its localizer state, so the sensors pinned with
it do not wait behind its frames; ``LANE_RETURN_FRAMES`` cheap tracked frames in a row bring
it back to its tracking worker.

Odometry (REST / MQTT through ``Service.feed_odometry``) goes into the sensor's
:class:`~roompose.core.odometry.OdometryBuffer` here, on the event loop, and each frame ships
only the interpolated pose at its stamp to the worker (three floats): the buffer stays
whole across worker restarts and costs the worker round trip nothing.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
import statistics
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from typing import Any, NamedTuple, Protocol, runtime_checkable

from roompose.core.odometry import OdometryBuffer, OdometrySample
from roompose.core.types import Pose2D
from roompose.errors import DecodeError, InputError
from roompose.nav350 import SetSpeedRequest, Telegram
from roompose.odomsg import OdometryFeedResult, OdometryInput
from roompose.poses import (
    Mailbox,
    MailboxClosed,
    OdometryStatus,
    PoseBus,
    PoseMessage,
    SensorStatus,
    iso_utc,
    pose_message,
)
from roompose.runtime import workers as W
from roompose.runtime.metrics import Metrics
from roompose.runtime.retry import Backoff
from roompose.runtime.sensor import ReceivedFrame
from roompose.runtime.speedfeed import SpeedFeed
from roompose.settings import PipelineSettings, SensorSettings

log = logging.getLogger("roompose.pipeline")

#: A resumed pose is trusted this much (the vehicle may have been pushed while we were down).
#: Restart delay of a session task that crashed (a bug, not a lost connection).
SESSION_RESTART = Backoff(base_s=0.5, cap_s=10.0)
RESUME_SIGMA_XY = 0.5
RESUME_SIGMA_THETA = 0.35


class FrameSource(Protocol):
    """What the pipeline needs of :class:`roompose.runtime.sensor.SensorClient`."""

    async def run(self) -> None: ...

    def status(self) -> dict[str, Any]: ...


@runtime_checkable
class DecodeFeedback(Protocol):
    """A source that delivers answers undecoded and wants to hear of one that did not decode
    (it then judges the next ones itself: a device sending garbage is backed off)."""

    def frame_undecodable(self, reason: str) -> None: ...


@runtime_checkable
class SpeedSink(Protocol):
    """A source that forwards the vehicle's velocity to the device (``mNPOSSetSpeed``)."""

    def set_speed(self, req: SetSpeedRequest) -> None: ...


#: A frame costing more CPU than ``LANE_SLOW_FACTOR`` typical tracking frames in the worker,
#: and never less than this, is slow (a tracking frame is 0.2-0.4 ms on a quiet machine).
#: ``LANE_SLOW_FRAMES`` in a row send the sensor to the search lane. Two were too few: the
#: relocalization and the seeded fit right after an initial pose are both slow, so sensors
#: starting up went to the lane (4 moves per level), whose first sensor in a room builds that
#: room's fields there (a 0.5 s stall for it, 100 MB more memory).
LANE_SLOW_CPU_S = 0.003
LANE_SLOW_FRAMES = 3
#: Slow is relative to the machine: on one 4-7x slower than the floor's (tracking frames of
#: 1-3 ms) every starting sensor went to the lane, stalled there 1.6 s while the lane built
#: the room, and never came back (no tracked frame was under 3 ms).
LANE_SLOW_FACTOR = 10.0

#: Cheap tracked frames in a row that bring a sensor back from the lane (1 s at 8 Hz): a
#: sensor in the wrong room has a cheap frame now and then, and each trip back cost the
#: sensors pinned with it two slow frames before it left again.
LANE_RETURN_FRAMES = 8
#: A frame that brings a sensor back must cost what the others' frames cost: at most this
#: many median tracking frames (never less than ``LANE_SLOW_CPU_S``), not just "not slow".
#: A wrong-room sensor tracks its look-alike at 8-16 ms a frame where the median is 1.2 ms,
#: under the tenfold of a slow frame: it came back after eight of them, and its next
#: relocalization (190 ms) on its tracking worker held up the 15 sensors pinned with it.
#: A sensor that has recovered tracks like the others (9 % of the service drive's frames
#: cost 3-7x the median: a joint fit, a check elsewhere; they only delay the return).
LANE_RETURN_FACTOR = 3.0
#: A sensor that goes back to the lane within this many frames of coming out of it (8 s at
#: 8 Hz) bounced: each bounce doubles the cheap frames its next return takes, up to
#: ``LANE_RETURN_FRAMES`` x 2^``LANE_MAX_BOUNCES`` (32 s). In the wrong room a sensor tracks
#: a look-alike for a second now and then: it came back four times in 20 s of the service
#: bench, and each time its next relocalization on the tracking worker (150-270 ms of CPU)
#: held up the sensors pinned with it. A sensor that stays out this long is settled: its
#: bounces are forgotten.
LANE_SETTLE_FRAMES = 64
LANE_MAX_BOUNCES = 5

#: Unpublished frames fitted at most before the next one (``Localize.bridge``): 0.5 s at
#: 8 Hz, the ring's default depth. On the service bench's drive a frame costs 3-4 ms of CPU on
#: average when each is fitted, a frame after a gap of 2, 3, 4 or 8 periods 13, 17, 22 and
#: 23 ms (docs/service.md): up to here the frames in between are the cheaper way across.
MAX_BRIDGE = 4
#: The statuses after which a sensor's unpublished frames are bridged: it has a track whose
#: prediction the frames keep tight. After `relocalizing` or `lost` its frames search whatever
#: their gap, so fitting them too would only multiply its searches (a kidnapped sensor, 80 ms
#: a frame in the service bench).
BRIDGE_AFTER = frozenset({"initializing", "tracking", "coasting"})


class FrameTiming(NamedTuple):
    """One localized frame's times, to tell queueing from compute and compute from a busy
    machine (the benchmarks read them)."""

    seq: int
    #: waited in the ring and for the sensor's lock (s)
    queued_s: float
    #: the worker call, sent to answered (s)
    roundtrip_s: float
    #: the worker's wall time on it (s)
    compute_s: float
    #: frame received to pose published (s)
    latency_s: float
    #: the worker's thread CPU on it, the bridged frames' included (s)
    cpu_s: float
    #: it ran in the search lane, not on the sensor's tracking worker
    in_lane: bool


@dataclass(frozen=True, slots=True)
class LaneRuns:
    """What the search-lane rule remembers of a sensor's last frames: frames in a row that
    were neither ``tracking`` nor ``initializing``, that were slow (:attr:`FrameCost.slow_cpu_s`),
    and that were tracked at a typical frame's cost (:attr:`FrameCost.typical_cpu_s`)."""

    untracked: int = 0
    slow: int = 0
    #: tracked frames in a row at a typical frame's cost (what brings a sensor back)
    cheap_tracked: int = 0
    #: the last estimate had no pose
    no_pose: bool = False
    #: frames since the sensor last moved between the lane and its worker (None: never)
    since_move: int | None = None
    #: returns from the lane in a row that went back to it unsettled (``LANE_SETTLE_FRAMES``)
    bounces: int = 0
    #: the sensor has tracked cheaply since its room or initial pose was set
    had_track: bool = False

    def after(self, status: str, has_pose: bool, cpu_s: float,
              slow_cpu_s: float = LANE_SLOW_CPU_S, typical_cpu_s: float = LANE_SLOW_CPU_S) -> LaneRuns:
        """The runs after a frame with this estimate status, pose and worker CPU time; a
        frame over ``slow_cpu_s`` (:attr:`FrameCost.slow_cpu_s`) is slow, one at most
        ``typical_cpu_s`` (:attr:`FrameCost.typical_cpu_s`) costs what the others' do."""
        slow = cpu_s > slow_cpu_s
        untracked = status not in ("tracking", "initializing")
        tracked = status == "tracking"
        return replace(
            self,
            untracked=self.untracked + 1 if untracked else 0,
            slow=self.slow + 1 if slow else 0,
            cheap_tracked=self.cheap_tracked + 1 if tracked and cpu_s <= typical_cpu_s else 0,
            no_pose=not has_pose,
            since_move=None if self.since_move is None else self.since_move + 1,
            had_track=self.had_track or (tracked and not slow),
        )

    def moved(self, to_lane: bool) -> LaneRuns:
        """The runs once the sensor has moved to the lane (``to_lane``) or back from it."""
        bounces = self.bounces
        if to_lane and self.since_move is not None:  # out of the lane before: did it settle?
            bounces = 0 if self.since_move >= LANE_SETTLE_FRAMES else min(bounces + 1, LANE_MAX_BOUNCES)
        return replace(self, since_move=0, bounces=bounces)

    @property
    def to_lane(self) -> bool:
        """The next frame should run in the lane. A pose-less estimate means a global search
        next. A sensor that relocalizes frame after frame (a kidnap, the wrong room) searches
        on every frame, also when each search comes back with a look-alike pose; one
        unconfirmed frame is usually followed by a cheap tracking fit (a recovery), so it
        takes two in a row (``initializing``, a fresh initial pose, tracks next). A sensor
        whose frames cost many times a tracking frame goes too, whatever its status (the
        wrong room's look-alike tracked at 6 ms a frame in the service bench); a slow frame or
        two (a joint fit, the first frames after an initial pose) do not move it. One slow
        unconfirmed frame does, once the sensor has tracked: it searched, and the search
        after it would run where the others track too (a wrong-room sensor's look-alike
        breaking: two 170-250 ms relocalizations in a row on its tracking worker). Before it
        has tracked, a slow unconfirmed frame is a sensor starting up (the first frame after an
        initial pose relocalizes), and every starting sensor would go."""
        searched = self.untracked >= 1 and self.slow >= 1  # the last frame: unconfirmed and slow
        return self.no_pose or self.untracked >= 2 or self.slow >= LANE_SLOW_FRAMES \
            or (searched and self.had_track)

    @property
    def back_from_lane(self) -> bool:
        """The next frame should run on the sensor's tracking worker again: ``LANE_RETURN_FRAMES``
        tracked frames in a row at a typical frame's cost, twice as many for every bounce."""
        return self.cheap_tracked >= LANE_RETURN_FRAMES << self.bounces


class FrameCost:
    """The worker CPU of a typical ``tracking`` frame on this machine: the median over the last
    ``window`` such frames of every sensor that shares it (the service passes one to all its
    pipelines). A sensor whose frames cost many times that slows the sensors pinned with it."""

    #: the median is recomputed every this many frames once the window has as many
    _EVERY = 16

    def __init__(self, window: int = 256) -> None:
        self._cpu_s: deque[float] = deque(maxlen=window)
        self._median_s: float | None = None
        self._since = 0

    def add(self, cpu_s: float) -> None:
        """One tracking frame's worker CPU (s); a negative or non-finite one is ignored."""
        if not 0.0 <= cpu_s < float("inf"):
            return
        self._cpu_s.append(cpu_s)
        self._since += 1
        if len(self._cpu_s) <= self._EVERY or self._since >= self._EVERY:
            self._median_s = statistics.median_high(self._cpu_s)
            self._since = 0

    @property
    def typical_s(self) -> float | None:
        """The median tracking frame's CPU (s); None before the first."""
        return self._median_s

    def _typical_times(self, factor: float) -> float:
        """``factor`` typical frames, at least ``LANE_SLOW_CPU_S``; the floor alone before any
        frame was tracked."""
        if self._median_s is None:
            return LANE_SLOW_CPU_S
        return max(LANE_SLOW_CPU_S, factor * self._median_s)

    @property
    def slow_cpu_s(self) -> float:
        """Above this a frame is slow: ``LANE_SLOW_FACTOR`` typical frames (``_typical_times``)."""
        return self._typical_times(LANE_SLOW_FACTOR)

    @property
    def typical_cpu_s(self) -> float:
        """Up to this a tracked frame costs what the others' do: ``LANE_RETURN_FACTOR``
        typical frames (``_typical_times``)."""
        return self._typical_times(LANE_RETURN_FACTOR)


#: Rejection reasons of the pipeline itself (the buffer names its own).
REASON_NO_CLOCK = "sensor_clock_unknown"
REASON_STAMP_RANGE = "stamp_out_of_range"


@dataclass
class OdometryCounters:
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    #: frames localized with an odometry pose at their stamp
    frames_with_odometry: int = 0
    #: frames localized while odometry was arriving but did not cover their stamp
    frames_without_odometry: int = 0
    #: frames with odometry that the localizer ignored: it had contradicted the scan for long
    frames_odometry_ignored: int = 0
    last_stamp_ms: int | None = None
    speeds_forwarded: int = 0

    def snapshot(self) -> OdometryStatus:
        return OdometryStatus(
            accepted=self.accepted,
            rejected=dict(self.rejected),
            frames_with_odometry=self.frames_with_odometry,
            frames_without_odometry=self.frames_without_odometry,
            frames_odometry_ignored=self.frames_odometry_ignored,
            last_stamp_ms=self.last_stamp_ms,
            speeds_forwarded=self.speeds_forwarded,
        )


@dataclass(slots=True)
class ActiveRoom:
    room_id: str
    version: int
    checksum: str
    doc: dict[str, Any]

    @property
    def ref(self) -> str:
        return f"{self.room_id}@{self.version}"


@dataclass
class PipelineCounters:
    frames: int = 0
    localized: int = 0
    no_room: int = 0
    errors: int = 0
    #: frames dropped because they waited past ``frame_deadline_s``
    late: int = 0
    #: frames not published (late, or dropped by the full ring) but fitted before the next
    #: one, as its bridge (``Localize.bridge``)
    bridged: int = 0
    #: answers the worker could not decode (malformed, or no scan in them)
    undecodable: int = 0
    by_status: dict[str, int] = field(default_factory=dict)


class _ClockMap:
    """Device clock (ms) → wall clock: the smallest recent (received − device) offset.

    The minimum over a window is the least-delayed telegram, i.e. the best estimate of the
    fixed offset; a scan's start is that offset plus its device stamp.
    """

    def __init__(self, window: int = 64) -> None:
        self._offs: deque[float] = deque(maxlen=window)

    def wall(self, stamp_ms: int, received_at: float, duration_s: float) -> float:
        self._offs.append(received_at - duration_s - stamp_ms / 1000.0)
        return stamp_ms / 1000.0 + min(self._offs)

    def offset_s(self) -> float | None:
        """Wall time minus device time (s); None before the first frame."""
        return min(self._offs) if self._offs else None

    def reset(self) -> None:
        self._offs.clear()


@dataclass
class LateRun:
    """The frames that follow the last frame sent to the worker and will not be published
    (late, or dropped by the full ring): the next frame's ``Localize.bridge``. Only a run that
    starts right after that frame and is at most ``MAX_BRIDGE`` long: beyond that the first
    of them would be predicted across a gap and search anyway, so they would only add work."""

    enabled: bool = True
    #: arrival number (the ring's key) of the last frame sent to the worker
    last_sent: int = 0
    frames: list[tuple[int, ReceivedFrame]] = field(default_factory=list)

    def missed(self, n: int, frame: ReceivedFrame) -> None:
        """Frame ``n`` will not be published: it joins the run, or ends it."""
        last = self.frames[-1][0] if self.frames else self.last_sent
        if self.enabled and n == last + 1 and len(self.frames) < MAX_BRIDGE:
            self.frames.append((n, frame))
        else:
            self.frames.clear()

    def sent(self, n: int) -> list[ReceivedFrame]:
        """Frame ``n`` goes to the worker: the run to fit before it, oldest first (empty
        unless the run ends right before ``n``)."""
        run, self.frames = self.frames, []
        self.last_sent = n
        return [f for _k, f in run] if run and run[-1][0] == n - 1 else []

    def clear(self) -> None:
        self.frames.clear()

    def after(self, status: str, has_pose: bool, allowed: bool) -> None:
        """The last published estimate's status and whether it had a pose: a run is kept only
        after a pose with a status in ``BRIDGE_AFTER`` (and only with ``allowed``, the
        setting); frames missed while that frame was in the worker are let go with it, so no
        run is fitted after a searching frame. Without a pose there is no track whatever the
        status (a sensor that sees nothing yet is ``initializing``): its next frame is a
        global search, and so would each bridged one be."""
        self.enabled = allowed and has_pose and status in BRIDGE_AFTER
        if not self.enabled:
            self.frames.clear()


def _wire(frame: ReceivedFrame) -> W.ScanWire | W.ScanAnswer:
    """What the worker gets of a frame: a device's answer as framed (the worker decodes it), a
    decoded scan (replays, other sources) as arrays."""
    content = frame.content
    if isinstance(content, Telegram):
        return W.ScanAnswer(content.payload, content.dialect)
    return W.ScanWire.of(content)


class SensorPipeline:
    def __init__(
        self,
        cfg: SensorSettings,
        *,
        pool: W.WorkerPool,
        bus: PoseBus,
        metrics: Metrics,
        opts: PipelineSettings,
        source_factory: Callable[[SensorSettings, Callable[[Any], None]], FrameSource] | None,
        frame_cost: FrameCost | None = None,
    ) -> None:
        self.cfg, self.id, self.pool, self.bus, self.metrics, self.opts = cfg, cfg.id, pool, bus, metrics, opts
        #: frames by arrival number: bounded, drop-oldest (counted), never blocks the sensor
        self.ring: Mailbox[int, ReceivedFrame] = Mailbox(opts.ring_size)
        #: Bounded history as (stamp, serialised message): a JSON line is ~4x smaller than the
        #: dict, so a full history costs little memory and is served without re-encoding.
        self.history: deque[tuple[int, str, bytes]] = deque(maxlen=opts.history)
        #: Names this run's ``seq`` numbering in history cursors: ``seq`` restarts with the
        #: service, so a cursor from an earlier run must not be read as a position in this one.
        self.epoch = secrets.token_hex(4)
        #: the recent frames' times
        self.timings: deque[FrameTiming] = deque(maxlen=opts.history)
        self.latest: PoseMessage | None = None
        #: ``latest`` as JSON, encoded once per pose (the same bytes go into the history).
        self.latest_json: bytes | None = None
        self.latest_mono = 0.0
        self.last_good: PoseMessage | None = None
        self.room: ActiveRoom | None = None
        self.counters = PipelineCounters()
        self.seq = 0
        self.resumed_from: tuple[float, float, float] | None = None
        self.frame_taps: list[Callable[[str, ReceivedFrame], None]] = []
        #: The instance polling this sensor (several instances on one database); None alone.
        self.owner: str | None = None
        self._lock = asyncio.Lock()
        self._clock = _ClockMap()
        self.odometry = OdometryBuffer()
        #: the last localized scan's stamp: where the next frame's odometry window starts
        self._last_stamp_ms: int | None = None
        self._late = LateRun(opts.bridge_late_frames)  # the next frame's bridge
        self.odom_counters = OdometryCounters()
        self._speed_feed = SpeedFeed()
        self._generation = -1
        #: what the search-lane rule remembers of the last frames (see _route)
        self.lane_runs = LaneRuns()
        #: what a tracking frame costs on this machine, shared by the service's pipelines
        self.frame_cost = frame_cost if frame_cost is not None else FrameCost()
        self.mount = (cfg.mounting.x, cfg.mounting.y, cfg.mounting.theta)
        self._lat_obs = metrics.latency.labels(cfg.id)
        self._compute_obs = metrics.compute.labels(cfg.id)
        self._status_obs: dict[str, Any] = {}
        self.source: FrameSource | None = (
            source_factory(cfg, self.on_frame) if source_factory is not None else None
        )

    # --- input ------------------------------------------------------------------------

    def on_frame(self, frame: ReceivedFrame) -> None:
        """Sensor callback (event-loop thread). Never blocks."""
        self.counters.frames += 1
        for tap in self.frame_taps:
            try:
                tap(self.id, frame)
            except Exception:  # a broken tap (survey recorder) must not stop tracking
                log.exception("frame tap failed for %s", self.id)
        n = self.counters.frames
        if (dropped := self.ring.put(n, frame)) is not None:
            # The ring holds the run of arrival numbers up to n and drops its oldest.
            self._late.missed(n - len(self.ring), dropped)

    def feed_odometry(self, samples: list[OdometryInput]) -> OdometryFeedResult:
        """Odometry samples into the buffer (event-loop thread, never blocks); counted."""
        results: list[str | None] = []
        for inp in samples:
            reason = self._feed_one(inp)
            results.append(reason)
            if reason is None:
                self.odom_counters.accepted += 1
            else:
                rej = self.odom_counters.rejected
                rej[reason] = rej.get(reason, 0) + 1
        rejected: dict[str, int] = {}
        for r in results:
            if r is not None:
                rejected[r] = rejected.get(r, 0) + 1
        return OdometryFeedResult(self.id, results.count(None), rejected, tuple(results))

    def _feed_one(self, inp: OdometryInput) -> str | None:
        stamp = inp.stamp_ms
        if stamp is None:
            off = self._clock.offset_s()
            if off is None or inp.stamp_unix_s is None:
                return REASON_NO_CLOCK  # an ISO time needs the offset measured from frames
            stamp = round((inp.stamp_unix_s - off) * 1000.0)
            if not 0 <= stamp <= 0xFFFFFFFF:
                return REASON_STAMP_RANGE
        pose = Pose2D(*inp.pose) if inp.pose is not None else None
        sample = OdometrySample(stamp_ms=stamp, pose=pose, twist=inp.twist)
        reason = self.odometry.add(sample)
        if reason is None:
            self.odom_counters.last_stamp_ms = stamp
            self._forward_speed(sample)
        return reason

    def _forward_speed(self, sample: OdometrySample) -> None:
        """The vehicle's newest velocity to the device (the client rate-limits and keeps only
        the newest one)."""
        if not self.cfg.use_device_pose or not isinstance(self.source, SpeedSink):
            return  # landmark mode (3) does not localize on the device: nothing to feed
        req = self._speed_feed.request_for(sample.stamp_ms, sample.pose, sample.twist)
        if req is not None:
            self.source.set_speed(req)
            self.odom_counters.speeds_forwarded += 1

    # --- control ------------------------------------------------------------------------

    async def _ensure_loaded(self) -> bool:
        room = self.room
        if room is None:
            return False
        gen = self.pool.generation[self.pool.worker_of(self.id)]
        if gen != self._generation:
            await self._load(room)
        return True

    async def _load(self, room: ActiveRoom) -> None:
        """A fresh localizer on the sensor's tracking worker (it leaves the search lane)."""
        self.pool.forget(self.id)
        # Not sent to the lane although a fresh localizer's first frame searches the whole
        # room unless an initial pose follows: at the service bench's start every sensor's
        # first frame came before its initial pose, and 128 sensors moving to the lane and
        # back (256 moves, the lane's global searches in front of each move back) outlasted
        # the warm-up. Such a sensor moves after that first frame, pose-less or unconfirmed.
        self.lane_runs = LaneRuns()
        await self.pool.call(self.id, W.LoadRoom(self.id, room.checksum, room.doc, self.mount))
        self._generation = self.pool.generation[self.pool.worker_of(self.id)]

    async def set_room(self, room: ActiveRoom | None, *, initial: tuple[float, ...] | None = None) -> None:
        """Switch room between two frames; the track restarts (or from ``initial``)."""
        async with self._lock:
            if room is None:
                await self.pool.call(self.id, W.Unload(self.id))
                self.pool.forget(self.id)
            else:
                await self._load(room)
            self.room = room
            self.last_good = None
            self._late.clear()
            if room is not None and initial is not None:
                await self._initial_locked(*initial)

    async def set_initial_pose(
        self, x: float, y: float, theta: float, sigma_xy: float = 0.25, sigma_theta: float = 0.1
    ) -> bool:
        async with self._lock:
            if self.room is None:
                return False
            return await self._initial_locked(x, y, theta, sigma_xy, sigma_theta)

    async def _initial_locked(
        self, x: float, y: float, theta: float, sigma_xy: float = 0.25, sigma_theta: float = 0.1
    ) -> bool:
        await self._ensure_loaded()
        # The first frame after an initial pose fits around it, a tracking worker's work: a
        # sensor that searched in the lane (lost, or pose-less since its room was loaded) goes
        # back at once instead of after LANE_RETURN_FRAMES tracked there.
        if self.pool.searching(self.id) and self.room is not None \
                and not await self._move_lane(False):
            await self._ensure_loaded()
        # A vehicle pose: the localizer applies the mounting transform itself.
        self.lane_runs = LaneRuns()
        self._late.clear()  # scans from before the pose was set must not follow it
        return bool(
            await self.pool.call(
                self.id, W.InitialPose(self.id, x, y, theta, sigma_xy, sigma_theta)
            )
        )

    # --- processing ----------------------------------------------------------------------

    async def process_forever(self) -> None:
        while True:
            try:
                n, frame = await self.ring.get()
            except MailboxClosed:
                return
            if time.monotonic() - frame.received_mono > self.opts.frame_deadline_s:
                self.counters.late += 1
                self.metrics.late.labels(self.id).inc()
                self._late.missed(n, frame)
                continue
            try:
                async with self._lock:
                    await self._process(n, frame)
            except W.WorkerGone:
                self.counters.errors += 1  # reloaded on the next frame (generation bumped)
            except asyncio.CancelledError:
                raise
            except Exception:
                self.counters.errors += 1
                log.exception("sensor %s: frame failed", self.id)

    async def _route(self) -> None:
        """The search lane for a frame that will search, the tracking worker otherwise."""
        pool = self.pool
        if pool.lane is None or self.room is None:
            return
        there = pool.searching(self.id)
        go = self.lane_runs.to_lane if not there else not self.lane_runs.back_from_lane
        if go == there:
            return
        if self._generation != pool.generation[pool.worker_of(self.id)]:
            self._generation = -1  # the state is not there to follow: reload where it is now
            return
        if await self._move_lane(go):
            self.lane_runs = self.lane_runs.moved(go)

    async def _move_lane(self, to_lane: bool) -> bool:
        """Move the sensor with its state to the lane (``to_lane``) or back; False when the
        state did not follow (the next frame reloads the room where the sensor is now)."""
        assert self.room is not None
        if not await self.pool.move_lane(self.id, to_lane, self.room.doc):
            self._generation = -1
            return False
        self._generation = self.pool.generation[self.pool.worker_of(self.id)]
        return True

    async def _process(self, n: int, frame: ReceivedFrame) -> None:
        if not await self._ensure_loaded():
            self.counters.no_room += 1
            self._judge_here(frame)
            return
        await self._route()
        if not await self._ensure_loaded():
            return
        bridge = tuple(_wire(f) for f in self._late.sent(n))
        # The scan's stamp is known once the worker has decoded it: the odometry goes along as
        # the samples from the previous frame's stamp on (any later stamp falls inside).
        window = self.odometry.window(self._last_stamp_ms) if len(self.odometry) else None
        in_lane = self.pool.searching(self.id)
        t0 = time.monotonic()
        res = await self.pool.call(self.id, W.Localize(self.id, _wire(frame), window, bridge))
        t1 = time.monotonic()
        if isinstance(res, W.Undecodable):
            self._undecodable(res.reason)
            return
        if not isinstance(res, W.LocalizeReply):
            # the worker lost the room (restart); reload on the next frame
            self._generation = -1
            return
        self._last_stamp_ms = res.stamp_ms
        self._late.after(res.estimate.status, res.estimate.pose is not None,
                         self.opts.bridge_late_frames)
        if res.bridged:
            self.counters.bridged += res.bridged
            self.metrics.bridged.labels(self.id).inc(res.bridged)
        if res.odometry:
            self.odom_counters.frames_with_odometry += 1
        elif self.odom_counters.accepted:
            self.odom_counters.frames_without_odometry += 1
        est = res.estimate
        if res.odometry and est.extras.get("odometry_distrusted"):
            self.odom_counters.frames_odometry_ignored += 1
        # The frame itself counts first: a sensor's first tracked frames (the seeded fit) are
        # the machine's first measure, and must not be judged by a floor for another machine.
        if est.status == "tracking":
            self.frame_cost.add(res.cpu_s)
        self.lane_runs = self.lane_runs.after(est.status, est.pose is not None, res.cpu_s,
                                              self.frame_cost.slow_cpu_s,
                                              self.frame_cost.typical_cpu_s)
        latency_s = self._publish(frame, res)
        self.timings.append(FrameTiming(self.seq, t0 - frame.received_mono, t1 - t0, res.compute_s,
                                        latency_s, res.cpu_s + res.bridge_cpu_s, in_lane))

    def _undecodable(self, reason: str) -> None:
        self.counters.undecodable += 1
        log.debug("sensor %s: undecodable answer: %s", self.id, reason)
        if isinstance(self.source, DecodeFeedback):
            self.source.frame_undecodable(reason)

    def _judge_here(self, frame: ReceivedFrame) -> None:
        """A frame no worker will decode (no room yet) is decoded here, so that a device
        sending garbage is still told apart (and backed off) before it has a room."""
        if isinstance(frame.content, Telegram):
            try:
                frame.scan  # noqa: B018 - the decode is the check
            except DecodeError as exc:
                self._undecodable(str(exc))

    def _publish(self, frame: ReceivedFrame, res: W.LocalizeReply) -> float:
        est = res.estimate
        self.seq += 1
        stamp = self._clock.wall(res.stamp_ms, frame.received_at, res.duration_s)
        latency_s = time.monotonic() - frame.received_mono
        assert self.room is not None
        msg = pose_message(
            est,
            sensor=self.id,
            seq=self.seq,
            stamp=stamp,
            room_id=self.room.ref,
            latency_ms=latency_s * 1000.0,
            device=res.device_pose,
        )
        self.latest = msg
        self.latest_mono = time.monotonic()
        self.latest_json = msg.to_wire()
        self.history.append((self.seq, msg.stamp, self.latest_json))
        if est.status == "tracking" and est.pose is not None:
            self.last_good = msg
        self.counters.localized += 1
        self.counters.by_status[est.status] = self.counters.by_status.get(est.status, 0) + 1
        self._lat_obs.observe(latency_s)
        self._compute_obs.observe(res.compute_s)
        obs = self._status_obs.get(est.status)
        if obs is None:
            obs = self._status_obs[est.status] = self.metrics.poses.labels(self.id, est.status)
        obs.inc()
        self.bus.publish(msg)
        return latency_s

    def adopt_remote(self, msg: PoseMessage, age_s: float) -> None:
        """Take a pose another instance published for this sensor as the latest, so REST and
        the WebSocket answer for it here too; ``age_s`` old on arrival. Not put into the
        history: its cursors number this instance's own poses (the owner serves its history).
        """
        self.latest = msg
        self.latest_mono = time.monotonic() - max(0.0, age_s)
        # GET /poses joins these bytes: without them a remote sensor was missing there (or
        # showed the pose this instance made when it last owned the sensor).
        self.latest_json = msg.to_wire()
        if msg.status == "tracking":
            self.last_good = msg
        self.bus.publish(msg)

    # --- views ---------------------------------------------------------------------------

    def current_pose(self) -> PoseMessage | None:
        """The latest pose; marked ``stale`` once it is older than ``stale_after_s``."""
        if self.latest is None:
            return None
        if time.monotonic() - self.latest_mono > self.opts.stale_after_s:
            return self.latest.with_status("stale")
        return self.latest

    def current_pose_json(self) -> bytes | None:
        """:meth:`current_pose` as JSON; the bytes encoded when the pose was made unless it is
        stale by now."""
        if self.latest is None or self.latest_json is None:
            return None
        if time.monotonic() - self.latest_mono > self.opts.stale_after_s:
            return self.latest.with_status("stale").to_wire()
        return self.latest_json

    def poses_page(
        self, *, since: datetime | None = None, after: str | None = None, limit: int = 100
    ) -> HistoryPage:
        """One page of the history, oldest first, and the cursor of the next page.

        ``after`` (a cursor from an earlier page) continues exactly after that page, by
        ``seq``; ``since`` starts after an instant; neither gives the newest ``limit``. A
        page is at most ``limit`` long, so a poller that follows ``next`` sees every
        retained pose once; ``gap`` says that poses it had not seen were already evicted.
        """
        items = list(self.history)
        gap = False
        if after is not None:
            epoch, last = parse_cursor(after)
            if epoch != self.epoch:
                # A cursor from before a restart: everything retained now is new to the caller.
                chosen = items[:limit]
                gap = True
            else:
                chosen = [it for it in items if it[0] > last][:limit]
                gap = bool(items) and items[0][0] > last + 1
        elif since is not None:
            if since.tzinfo is None:
                since = since.replace(tzinfo=UTC)  # the API speaks UTC
            try:
                iso = iso_utc(since)
            except OverflowError:
                # 0001-01-01T00:00+14:00 (or 9999-12-31T23:59-14:00) has no UTC datetime: it is
                # before (after) every stamp, so the answer is everything (nothing).
                iso = "" if since.year == 1 else "~"
            chosen = [it for it in items if it[1] > iso][:limit]
        else:
            chosen = items[-limit:] if limit > 0 else []
        if chosen:
            nxt = f"{self.epoch}.{chosen[-1][0]}"
        elif after is not None and not gap:
            nxt = after  # nothing new yet: ask again with the same cursor
        elif after is not None or not items:
            nxt = f"{self.epoch}.0"  # every pose of this run is still to come
        else:
            nxt = f"{self.epoch}.{items[-1][0]}"  # all retained poses are at or before `since`
        body = b"[" + b",".join(b for _q, _s, b in chosen) + b"]"
        return HistoryPage(body=body, count=len(chosen), next=nxt, gap=gap)

    def poses_since(self, since: datetime | None, limit: int) -> bytes:
        """The first ``limit`` poses after ``since`` (the newest without it), oldest first."""
        return self.poses_page(since=since, limit=limit).body

    def history_messages(self) -> list[dict[str, Any]]:
        return [json.loads(b) for _q, _s, b in self.history]

    def source_status(self) -> dict[str, Any]:
        if self.source is None:
            return {"state": "none", "connected": False}
        try:
            st = dict(self.source.status())
        except Exception as exc:
            return {"state": "error", "connected": False, "error": str(exc)}
        return st

    def connected(self) -> bool:
        st = self.source_status()
        if "connected" in st:
            return bool(st["connected"])
        return str(st.get("state", "")).lower() in ("connected", "streaming", "measuring", "polling")

    def status(self) -> SensorStatus:
        src = self.source_status()
        latest = self.current_pose()
        return SensorStatus(
            id=self.id,
            host=self.cfg.host,
            port=self.cfg.port,
            dialect=self.cfg.dialect,
            connected=self.connected(),
            connection=src,
            mode=src.get("mode"),
            frames=self.counters.frames,
            localized=self.counters.localized,
            drops=self.ring.dropped,
            late=self.counters.late,
            bridged=self.counters.bridged,
            undecodable=self.counters.undecodable,
            errors=self.counters.errors,
            reconnects=int((src.get("counters") or {}).get("reconnects", 0) or 0),
            active_room=self.room.ref if self.room else None,
            owner=self.owner,
            resumed_from=self.resumed_from or None,
            status=latest.status if latest else None,
            poses_by_status=dict(self.counters.by_status),
            odometry=self.odom_counters.snapshot(),
            last_pose_age_s=(
                None if latest is None else round(time.monotonic() - self.latest_mono, 3)
            ),
        )

    def ready(self) -> tuple[bool, str]:
        if not self.connected():
            return False, "sensor not connected"
        if self.room is None:
            return False, "no room active"
        if self.latest is None or time.monotonic() - self.latest_mono > self.opts.stale_after_s:
            return False, "no recent pose"
        return True, "ok"

    # --- lifecycle -----------------------------------------------------------------------

    async def run_source(self) -> None:
        """Run the sensor session until cancelled; a crash is logged and retried."""
        if self.source is None:
            await asyncio.Event().wait()
            return
        attempt = 0
        while True:
            try:
                await self.source.run()
                return
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("sensor %s: session task failed; restarting", self.id)
                await asyncio.sleep(SESSION_RESTART.delay(attempt))
                attempt += 1

    def close(self) -> None:
        self.ring.close()


@dataclass(frozen=True, slots=True)
class HistoryPage:
    """A page of pose history: the JSON array, its length, the next cursor, a lost-data flag."""

    body: bytes
    count: int
    next: str
    gap: bool


def parse_cursor(text: str) -> tuple[str, int]:
    """``EPOCH.SEQ`` → (epoch, seq); anything else is the caller's error."""
    epoch, dot, seq = text.partition(".")
    if not dot or not epoch or not seq.isdigit() or len(seq) > 18:
        raise InputError(f"after: {text!r} is not a cursor from a previous page")
    return epoch, int(seq)
