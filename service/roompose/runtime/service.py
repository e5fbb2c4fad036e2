"""The service object: store, worker pool, sensor pipelines, surveys, MQTT — one TaskGroup.

:meth:`Service.start` is called by the FastAPI lifespan with the lifespan's TaskGroup; every
long-running task (sensor sessions, processing loops, the pose saver, the MQTT bridge) is
created in it. :meth:`Service.stop` cancels them in order (sensors first, so they go to
standby), then closes the workers and the store; nothing waits unbounded.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any

from roompose.errors import Conflict, InputError, NotFound
from roompose.odomsg import OdometryFeedResult, OdometryInput
from roompose.runtime.bus import PoseBus
from roompose.runtime.metrics import Metrics
from roompose.runtime.pipeline import (
    RESUME_SIGMA_THETA,
    RESUME_SIGMA_XY,
    ActiveRoom,
    FrameSource,
    SensorPipeline,
    finite_pose,
)
from roompose.runtime.surveys import SurveyManager
from roompose.runtime.workers import WorkerPool
from roompose.settings import SensorSettings, Settings
from roompose.store import RoomStore, split_room_ref

log = logging.getLogger("roompose.service")

DEMO_SENSOR = "demo"
DEMO_ROOM = "paper"
SourceFactory = Callable[[SensorSettings, Callable[[Any], None]], FrameSource]


def sensor_client_factory(cfg: SensorSettings, on_frame: Callable[[Any], None]) -> FrameSource:
    """A real NAV-350 session over TCP (:class:`roompose.runtime.sensor.SensorClient`)."""
    from roompose.runtime.sensor import SensorClient, SensorConfig

    sc = SensorConfig(
        host=cfg.host, port=cfg.port, dialect=cfg.dialect, use_device_pose=cfg.use_device_pose,
        name=cfg.id,
    )
    client: FrameSource = SensorClient(sc, on_frame)
    return client


class Service:
    def __init__(
        self,
        settings: Settings,
        *,
        source_factory: SourceFactory | None = sensor_client_factory,
    ) -> None:
        self.settings = settings
        self.source_factory = source_factory
        self.store = RoomStore(settings.database.url)
        self.bus = PoseBus()
        self.metrics = Metrics()
        self.pool = WorkerPool(
            settings.effective_workers(),
            call_deadline_s=settings.pipeline.worker_deadline_s,
            search_lane=settings.pipeline.search_lane,
        )
        self.pipelines: dict[str, SensorPipeline] = {}
        self.surveys: SurveyManager | None = None
        self.mqtt: Any = None
        self.emulators: list[Any] = []
        self.ws_clients = 0
        self.started_mono = time.monotonic()
        self.ready_event = asyncio.Event()
        self._tasks: list[asyncio.Task[Any]] = []
        self._mqtt_task: asyncio.Task[Any] | None = None
        self.metrics.attach(self.snapshot)

    # --- start / stop ---------------------------------------------------------------------

    async def start(self, tg: asyncio.TaskGroup) -> None:
        await self.store.open()
        try:
            await self.store.abandon_open_surveys()
            await self.pool.start()
            sensors = list(self.settings.sensors)
            demo_room: str | None = None
            if not sensors and self.settings.emulate:
                cfg, demo_room = await self._start_demo()
                sensors = [cfg]
            for cfg in sensors:
                self.pipelines[cfg.id] = SensorPipeline(
                    cfg,
                    pool=self.pool,
                    bus=self.bus,
                    metrics=self.metrics,
                    opts=self.settings.pipeline,
                    source_factory=self.source_factory,
                )
            self.surveys = SurveyManager(
                self.store,
                self.pipelines,
                self.settings.pipeline.survey_max_frames,
                builder_deadline_s=self.settings.pipeline.builder_deadline_s,
            )
            await self.store.release_sensors_except([c.id for c in sensors])
            for cfg in sensors:
                await self._restore(cfg, demo_room if cfg.id == DEMO_SENSOR else None)
            for p in self.pipelines.values():
                self._tasks.append(tg.create_task(p.process_forever(), name=f"process:{p.id}"))
                self._tasks.append(tg.create_task(p.run_source(), name=f"sensor:{p.id}"))
            self._tasks.append(tg.create_task(self._housekeeping(), name="housekeeping"))
            if self.settings.mqtt is not None:
                self._mqtt_task = tg.create_task(self._run_mqtt(), name="mqtt")
        except BaseException:
            await self._close_resources()
            raise
        self.ready_event.set()

    async def _start_demo(self) -> tuple[SensorSettings, str]:
        """The built-in emulated NAV-350 driving through the paper's hall, on loopback TCP."""
        from roompose.runtime.emulator import NavEmulator
        from roompose.sim import DriveTrajectory, builtin_doc, builtin_room

        room = builtin_room(DEMO_ROOM)
        emu = NavEmulator(room, DriveTrajectory.through_room(room), seed=7)
        host, port = await emu.start("127.0.0.1", 0)
        self.emulators.append(emu)
        stored = await self.store.ensure_room(
            builtin_doc(DEMO_ROOM), room_id=DEMO_ROOM, source="builtin"
        )
        ref = stored.ref
        cfg = SensorSettings(id=DEMO_SENSOR, host=host, port=port, dialect="auto", room=ref)
        return cfg, ref

    async def _restore(self, cfg: SensorSettings, forced_ref: str | None) -> None:
        """Activate the configured / stored room and resume from the last good pose."""
        rec = await self.store.sensor_record(cfg.id)
        ref = forced_ref or cfg.room
        room_id, version = (None, None)
        if ref:
            room_id, version = split_room_ref(ref)
        elif rec is not None and rec.room_id:
            room_id, version = rec.room_id, rec.room_version
        if room_id is None:
            return
        try:
            info, doc = await self.store.get_room(room_id, version)
        except NotFound:
            log.error("sensor %s: room %s is not stored; no room active", cfg.id, ref or room_id)
            return
        initial = None
        if rec is not None and rec.pose is not None and rec.pose_room == info.ref:
            initial = (*rec.pose, RESUME_SIGMA_XY, RESUME_SIGMA_THETA)
            log.info("sensor %s: resuming from the stored pose %s", cfg.id, rec.pose)
        await self.store.set_active_room(cfg.id, info.id, info.version)
        pipe = self.pipelines[cfg.id]
        await pipe.set_room(ActiveRoom(info.id, info.version, info.checksum, doc), initial=initial)
        if initial is not None:
            pipe.resumed_from = (initial[0], initial[1], initial[2])

    async def stop(self) -> None:
        """Cancel every task (sensors go to standby in their own cleanup), then close."""
        for p in self.pipelines.values():
            p.close()
        tasks = [*self._tasks, *([self._mqtt_task] if self._mqtt_task else [])]
        for t in tasks:
            t.cancel()
        if tasks:
            _done, pending = await asyncio.wait(tasks, timeout=10)
            for t in pending:
                # Cancel again: a task that swallowed the first cancellation would otherwise
                # keep the lifespan's TaskGroup (and so the process) alive for good.
                log.error("task %s did not stop within 10 s; cancelling it again", t.get_name())
                t.cancel()
            if pending:
                await asyncio.wait(pending, timeout=5)
        await self._save_poses()
        await self._close_resources()

    async def _close_resources(self) -> None:
        if self.surveys is not None:
            with contextlib.suppress(Exception):
                await self.surveys.close()
        for emu in self.emulators:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(emu.stop(), 5)
        with contextlib.suppress(Exception):
            await self.pool.close()
        with contextlib.suppress(Exception):
            await self.store.close()

    # --- background ----------------------------------------------------------------------

    async def _housekeeping(self) -> None:
        every = self.settings.pipeline.save_pose_every_s
        next_save = time.monotonic() + every
        next_probe = time.monotonic() + 1.0
        while True:
            await asyncio.sleep(0.2)
            if time.monotonic() >= next_probe:
                next_probe = time.monotonic() + 1.0
                await self.store.check()
            if self.surveys is not None:
                self.surveys.watch()
            if time.monotonic() >= next_save:
                next_save = time.monotonic() + every
                await self._save_poses()

    async def _save_poses(self) -> None:
        for p in self.pipelines.values():
            msg = p.last_good
            pose = finite_pose(msg)
            if pose is None or msg is None or getattr(p, "_saved_seq", None) == msg["seq"]:
                continue
            try:
                await self.store.save_pose(p.id, *pose, msg.get("room_id"), datetime.now(UTC))
                p._saved_seq = msg["seq"]  # type: ignore[attr-defined]
            except Exception:
                log.exception("sensor %s: could not save the last good pose", p.id)

    async def _run_mqtt(self) -> None:
        from roompose.mqtt.bridge import MqttBridge
        from roompose.runtime.mapdist import MapDistribution

        assert self.settings.mqtt is not None
        self.mqtt = MqttBridge(
            self.settings.mqtt,
            self.bus,
            {p.id: p.cfg.vda5050 for p in self.pipelines.values()},
            on_init_position=self._mqtt_init_position,
            room_id_for=self._room_ref,
            on_odometry=self.feed_odometry,
            maps=MapDistribution(self),
            sensor_health=self.sensor_health,
        )
        await self.mqtt.run()

    def sensor_health(self, sensor: str) -> str:
        """``online`` / ``stale`` (connected, no pose for ``stale_after_s``) / ``offline``
        (no device session). ``online`` until the sensor's first pose: nothing to retract."""
        p = self.pipelines.get(sensor)
        if p is None or p.latest is None:
            return "online"
        if not p.connected():
            return "offline"
        if time.monotonic() - p.latest_mono > self.settings.pipeline.stale_after_s:
            return "stale"
        return "online"

    def _room_ref(self, sensor: str) -> str | None:
        p = self.pipelines.get(sensor)
        return p.room.ref if p is not None and p.room is not None else None

    async def _mqtt_init_position(self, sensor: str, init: Any) -> None:
        x, y, theta = float(init.x), float(init.y), float(init.theta)
        # The limits of POST /sensors/{id}/initial-pose: MQTT is not a way around them.
        if not all(math.isfinite(v) for v in (x, y, theta)) or max(abs(x), abs(y)) > 1000:
            raise InputError("initPosition x and y must be finite and within ±1000 m")
        if abs(theta) > 100:
            raise InputError("initPosition theta must be within ±100 rad")
        map_id = getattr(init, "map_id", None) or getattr(init, "mapId", None)
        if map_id:
            p = self.pipelines.get(sensor)
            if p is not None and (p.room is None or map_id not in (p.room.ref, p.room.room_id)):
                mqtt = self.settings.mqtt
                if mqtt is not None and mqtt.init_position_rooms == "configured":
                    allowed = p.cfg.room
                    if not allowed or str(map_id) not in (allowed, split_room_ref(allowed)[0]):
                        raise InputError(
                            f"initPosition may not switch {sensor} to {map_id!r}: "
                            "mqtt.init_position_rooms is 'configured' "
                            f"(its configured room is {allowed or 'none'})"
                        )
                await self.activate_room(sensor, str(map_id))
        await self.set_initial_pose(sensor, x, y, theta)

    # --- operations used by the API and MQTT ---------------------------------------------

    def pipeline(self, sensor: str) -> SensorPipeline:
        p = self.pipelines.get(sensor)
        if p is None:
            raise NotFound(f"sensor {sensor!r} not found")
        return p

    async def activate_room(self, sensor: str, ref: str) -> str:
        p = self.pipeline(sensor)
        room_id, version = split_room_ref(ref)
        info, doc = await self.store.get_room(room_id, version)
        await self.store.set_active_room(sensor, info.id, info.version)
        await p.set_room(ActiveRoom(info.id, info.version, info.checksum, doc))
        return info.ref

    async def set_initial_pose(
        self, sensor: str, x: float, y: float, theta: float,
        sigma_xy: float = 0.25, sigma_theta: float = 0.1,
    ) -> None:
        p = self.pipeline(sensor)
        if p.room is None:
            raise Conflict(f"sensor {sensor!r} has no active room; activate one first")
        if not await p.set_initial_pose(x, y, theta, sigma_xy, sigma_theta):
            raise InputError(f"sensor {sensor!r} could not take the initial pose")

    def feed_odometry(self, sensor: str, samples: list[OdometryInput]) -> OdometryFeedResult:
        """The odometry port (REST and MQTT): samples into the sensor's buffer; never blocks.

        Raises NotFound for an unknown sensor; bad samples are counted rejections, not errors.
        """
        return self.pipeline(sensor).feed_odometry(samples)

    def snapshot(self) -> dict[str, Any]:
        return {
            "sensors": {sid: p.status() for sid, p in self.pipelines.items()},
            "ws_clients": self.ws_clients,
            "worker_restarts": self.pool.restarts,
            "mqtt": self.mqtt.status() if self.mqtt is not None else None,
        }

    def readiness(self) -> dict[str, Any]:
        checks: dict[str, Any] = {}
        ok: bool = self.ready_event.is_set()
        for sid, p in self.pipelines.items():
            r, why = p.ready()
            checks[sid] = {"ready": r, "reason": why}
            ok = ok and r
        store = {"ready": self.store.healthy, "reason": self.store.health_reason}
        ok = ok and self.store.healthy
        mqtt = None
        if self.settings.mqtt is not None:
            st = self.mqtt.status() if self.mqtt is not None else {"connected": False}
            mqtt = {"connected": bool(st.get("connected")), "last_error": st.get("last_error")}
            ok = ok and bool(mqtt["connected"])
        return {"ready": ok, "sensors": checks, "mqtt": mqtt, "store": store}
