"""The service object: store, worker pool, sensor pipelines, surveys — and the control port.

:meth:`Service.start` is called by the composition (``roompose serve``) with the TaskGroup it
owns; every long-running task of the service (sensor sessions, processing loops, the pose
saver) is created in it. :meth:`Service.stop` cancels them (sensors go to standby), then
closes the workers and the store; nothing waits unbounded.

The service knows no adapter: inputs call its :class:`~roompose.runtime.ports.ControlPort`
methods; adapters with tasks of their own (outputs, some inputs) are registered with
:meth:`Service.add_adapter` and asked for their status
generically by :meth:`readiness` and :meth:`snapshot`.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from roompose.cluster.routing import Forward, Refuse, route_command
from roompose.errors import Conflict, InputError, NotFound
from roompose.odomsg import OdometryFeedResult, OdometryInput
from roompose.poses import PoseBus
from roompose.runtime.metrics import Metrics, Snapshot
from roompose.runtime.pipeline import (
    RESUME_SIGMA_THETA,
    RESUME_SIGMA_XY,
    ActiveRoom,
    FrameCost,
    FrameSource,
    SensorPipeline,
)
from roompose.runtime.ports import Output, SensorHealth
from roompose.runtime.surveys import SurveyManager
from roompose.runtime.workers import WorkerPool
from roompose.settings import SensorSettings, SessionSettings, Settings
from roompose.store import RoomStore, split_room_ref

if TYPE_CHECKING:
    from roompose.cluster.node import ClusterNode
    from roompose.runtime.sensor import SensorConfig

log = logging.getLogger("roompose.service")

SourceFactory = Callable[[SensorSettings, Callable[[Any], None]], FrameSource]
#: Awaited when this instance gives a sensor up (several instances): see Service.on_release.
ReleaseHook = Callable[[str], Awaitable[None]]
#: The longest a lease release waits for the outputs (the lease loop has renewals to make).
RELEASE_HOOK_S = 1.0


def sensor_config(cfg: SensorSettings) -> SensorConfig:
    """The session settings of ``cfg`` (its ``session`` block, or the defaults) as the NAV-350
    client takes them; every place that opens a sensor session builds it here."""
    from roompose.runtime.sensor import SensorConfig

    ss = cfg.session or SessionSettings()
    return SensorConfig(
        host=cfg.host, port=cfg.port, dialect=cfg.dialect, use_device_pose=cfg.use_device_pose,
        name=cfg.id,
        request_timeout=ss.request_timeout_s,
        mode_change_timeout=ss.mode_change_timeout_s,
        connect_timeout=ss.connect_timeout_s,
        probe_timeout=ss.probe_timeout_s,
        backoff_base=ss.backoff_base_s,
        backoff_cap=ss.backoff_cap_s,
        standby_timeout=ss.standby_timeout_s,
        speed_interval_s=ss.speed_interval_s,
        remission=ss.remission,
        # The workers decode the answers: the event loop only frames them and reads errorCode.
        deliver_telegrams=True,
    )


def sensor_client_factory(cfg: SensorSettings, on_frame: Callable[[Any], None]) -> FrameSource:
    """A real NAV-350 session over TCP (:class:`roompose.runtime.sensor.SensorClient`)."""
    from roompose.runtime.sensor import SensorClient

    client: FrameSource = SensorClient(sensor_config(cfg), on_frame)
    return client


def _freeze_startup() -> None:
    """What start-up built (modules, settings, rooms, pipelines) lives as long as the service.
    Frozen out of the collector's reach, a full collection no longer walks it: over the 126 000
    objects the imports and one localizer leave, one took 27 ms, a stall of the event loop every
    sensor shares. The garbage of start-up is collected first, so none of it is frozen for good."""
    gc.collect()
    gc.freeze()


@dataclass(frozen=True, slots=True)
class SeedRoom:
    """A room document stored (if absent) at start and forced active for ``sensor``
    (the built-in demo's hall)."""

    sensor: str
    room_id: str
    document: dict[str, Any]
    source: str = "builtin"


class Service:
    def __init__(
        self,
        settings: Settings,
        *,
        source_factory: SourceFactory | None = sensor_client_factory,
        seed_rooms: Sequence[SeedRoom] = (),
    ) -> None:
        self.settings = settings
        self.source_factory = source_factory
        self.seed_rooms = tuple(seed_rooms)
        self.store = RoomStore(settings.database.url)
        self.bus = PoseBus()
        self.metrics = Metrics()
        self.pool = WorkerPool(
            settings.effective_workers(),
            method=settings.localizer.method,
            options=settings.localizer.options,
            call_deadline_s=settings.pipeline.worker_deadline_s,
            search_lane=settings.pipeline.search_lane,
            search_kernel=settings.pipeline.search_kernel,
        )
        self.pipelines: dict[str, SensorPipeline] = {}
        #: what a tracking frame costs on this machine's workers: every pipeline's lane rule
        self.frame_cost = FrameCost()
        self.surveys: SurveyManager | None = None
        #: the outputs the composition runs beside the service, by name (readiness, metrics)
        self.adapters: dict[str, Output] = {}
        self.ws_clients = 0
        self.started_mono = time.monotonic()
        self.ready_event = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        #: the ``seq`` of each sensor's last good pose already saved to the store
        self._saved_seq: dict[str, int] = {}
        #: Several instances on one PostgreSQL (settings.cluster): sessions run while leased.
        self.cluster: ClusterNode | None = None
        self.release_hooks: list[ReleaseHook] = []
        self.metrics.attach(self.snapshot)

    def add_adapter(self, adapter: Output) -> None:
        """Register an adapter so readiness and metrics include it (the composition runs it)."""
        if adapter.name in self.adapters:
            raise ValueError(f"an adapter named {adapter.name!r} is registered already")
        self.adapters[adapter.name] = adapter

    # --- start / stop ---------------------------------------------------------------------

    async def start(self, tg: asyncio.TaskGroup) -> None:
        await self.store.open()
        try:
            if self.settings.cluster is None:
                # With several instances an open survey may be another instance's.
                await self.store.abandon_open_surveys()
            await self.pool.start()
            sensors = list(self.settings.sensors)
            forced: dict[str, str] = {}
            for seed in self.seed_rooms:
                stored = await self.store.ensure_room(
                    seed.document, room_id=seed.room_id, source=seed.source
                )
                forced[seed.sensor] = stored.ref
            # a seeded sensor's configured room is the seeded version (mqtt.init_position_rooms);
            # every sensor carries its effective session settings to its client
            sensors = [
                c.model_copy(update={
                    "session": self.settings.session_of(c),
                    **({"room": forced[c.id]} if c.id in forced else {}),
                })
                for c in sensors
            ]
            for cfg in sensors:
                self.pipelines[cfg.id] = SensorPipeline(
                    cfg,
                    pool=self.pool,
                    bus=self.bus,
                    metrics=self.metrics,
                    opts=self.settings.pipeline,
                    source_factory=self.source_factory,
                    frame_cost=self.frame_cost,
                )
            self.surveys = SurveyManager(
                self.store,
                self.pipelines,
                self.settings.pipeline.survey_max_frames,
                builder_deadline_s=self.settings.pipeline.builder_deadline_s,
            )
            await self.store.release_sensors_except([c.id for c in sensors])
            for cfg in sensors:
                await self._restore(cfg, forced.get(cfg.id))
            if self.settings.cluster is not None:
                from roompose.cluster.node import ClusterNode

                c, h = self.settings.cluster, self.settings.http
                self.cluster = ClusterNode(self, c, c.advertise_url or f"http://{h.host}:{h.port}")
            for p in self.pipelines.values():
                self._tasks.append(tg.create_task(p.process_forever(), name=f"process:{p.id}"))
                if self.cluster is None:
                    self._tasks.append(tg.create_task(p.run_source(), name=f"sensor:{p.id}"))
            if self.cluster is not None:
                await self.cluster.start(tg)
            self._tasks.append(tg.create_task(self._housekeeping(), name="housekeeping"))
        except BaseException:
            await self._close_resources()
            raise
        _freeze_startup()
        self.ready_event.set()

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
        if self.cluster is not None:
            await self.cluster.stop()
        for p in self.pipelines.values():
            p.close()
        tasks = list(self._tasks)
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
            if self.cluster is not None and not self.cluster.ownership.owns(p.id):
                continue  # the owner saves it; a shared copy here may be older
            msg = p.last_good
            pose = None if msg is None else msg.position()
            if pose is None or msg is None or self._saved_seq.get(p.id) == msg.seq:
                continue
            try:
                await self.store.save_pose(p.id, *pose, msg.room_id, datetime.now(UTC))
                self._saved_seq[p.id] = msg.seq
            except Exception:
                log.exception("sensor %s: could not save the last good pose", p.id)

    def owns(self, sensor: str) -> bool:
        """Whether this instance polls ``sensor`` (always, without a cluster): outputs speak
        only for the sensors they own."""
        return self.cluster is None or self.cluster.ownership.owns(sensor)

    def on_release(self, hook: ReleaseHook) -> None:
        """``hook(sensor)`` is awaited (bounded by :data:`RELEASE_HOOK_S`) each time this
        instance gives a sensor up, after its session stopped and before its lease is
        released: an output says the sensor is gone here before the next owner says it is
        back."""
        self.release_hooks.append(hook)

    async def released(self, sensor: str) -> None:
        """Run the release hooks of ``sensor`` (the cluster calls it); never raises."""
        if not self.release_hooks:
            return
        try:
            async with asyncio.timeout(RELEASE_HOOK_S):
                await asyncio.gather(*(h(sensor) for h in self.release_hooks),
                                     return_exceptions=True)
        except TimeoutError:
            log.warning("sensor %s: outputs took over %g s to let it go", sensor, RELEASE_HOOK_S)

    def sensor_health(self, sensor: str) -> SensorHealth:
        """``online`` / ``stale`` (connected, no pose for ``stale_after_s``) / ``offline``
        (no device session). ``online`` until the sensor's first pose: nothing to retract."""
        p = self.pipelines.get(sensor)
        if p is None or p.latest is None:
            return "online"
        remote = self.cluster is not None and not self.cluster.ownership.owns(sensor)
        if not remote and not p.connected():
            return "offline"
        if time.monotonic() - p.latest_mono > self.settings.pipeline.stale_after_s:
            return "stale"
        return "online"

    # --- the control port (runtime.ports.ControlPort), used by every input --------------

    def pipeline(self, sensor: str) -> SensorPipeline:
        p = self.pipelines.get(sensor)
        if p is None:
            raise NotFound(f"sensor {sensor!r} not found")
        return p

    def command_route(self, sensor: str, *, forwarded: bool = False) -> Forward | None:
        """Where a command that changes ``sensor``'s track runs: ``None`` here (this instance
        polls it, or there is no cluster), else the owner to forward it to.

        Raises NotFound for an unknown sensor, Conflict when no instance can take it now (no
        live owner, or a forwarded command that reached a non-owner: one hop only).
        """
        self.pipeline(sensor)
        if self.cluster is None:
            return None
        own = self.cluster.ownership
        owner = self.cluster.owner_of(sensor)
        route = route_command(
            sensor, me=self.cluster.me, owns=own.owns(sensor), owner=owner,
            owner_url=own.url_of(owner) if owner else None, forwarded=forwarded,
        )
        if isinstance(route, Refuse):
            raise Conflict(route.reason)
        return route if isinstance(route, Forward) else None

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

    def active_room(self, sensor: str) -> str | None:
        p = self.pipelines.get(sensor)
        return p.room.ref if p is not None and p.room is not None else None

    def snapshot(self) -> Snapshot:
        return Snapshot(
            sensors={sid: p.status() for sid, p in self.pipelines.items()},
            ws_clients=self.ws_clients,
            worker_restarts=self.pool.restarts,
            adapters={name: a.status() for name, a in self.adapters.items()},
        )

    def readiness(self) -> dict[str, Any]:
        checks: dict[str, Any] = {}
        ok: bool = self.ready_event.is_set()
        for sid, p in self.pipelines.items():
            if self.cluster is not None and not self.cluster.ownership.owns(sid):
                continue  # another instance polls it
            r, why = p.ready()
            checks[sid] = {"ready": r, "reason": why}
            ok = ok and r
        store = {"ready": self.store.healthy, "reason": self.store.health_reason}
        ok = ok and self.store.healthy
        body: dict[str, Any] = {"ready": ok, "sensors": checks, "store": store}
        if self.cluster is not None:
            body["cluster"] = self.cluster.status()
        for name, out in self.adapters.items():
            st = out.status()
            body[name] = {"connected": st.connected, "last_error": st.last_error}
            ok = ok and st.connected
        body["ready"] = ok
        return body
