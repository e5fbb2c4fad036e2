"""The MQTT bridge: pose bus → VDA 5050 visualization / roompose topics; instantActions →
``initPosition`` callback.

Publishing never blocks the pose pipeline: the bus subscription only fills a bounded
latest-value-per-topic outbox, and a separate sender drains it while connected. A broker
that is down or refuses us costs dropped messages (counted), never a stalled pipeline.

MQTT allows one last will per connection, but every sensor has its own retained
``roompose/{sensor}/status`` (and, with ``publish.connection``, its VDA 5050 ``connection``).
The primary connection (all publishing and subscribing) carries the first will; each further
will gets a small will-holder connection that only keeps it armed and says online / offline.

With several instances (``owns`` given: ``cluster:``) a sensor's messages come only from the
instance that polls it: poses, state, actions, status and connection of the others are not
sent, their instantActions and odometry are left to the owner, and the wills move with the
sensor. No will rides on the primary connection; each owned sensor's wills get holder
connections when the sensor is taken (saying ``online`` / ``ONLINE`` at once) and lose them
when it is given up (saying ``offline`` / ``OFFLINE`` first, through :meth:`MqttBridge.release`
before the lease goes). A holder also answers a broken or offline message on its own topic
(the late will of a frozen former owner) with its online one again.

VDA 5050 2.1 and 3.0 are chosen per sensor (``vda5050.version``); the per-vehicle state and
the payloads of each version live in ``roompose.mqtt.vda``, the map actions run in
``roompose.mqtt.mapactions``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import ssl
import time
from collections.abc import Awaitable, Callable, Coroutine, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import aiomqtt

from roompose.errors import RoomposeError
from roompose.mqtt import actions as A
from roompose.mqtt import payloads as P
from roompose.mqtt.config import MqttSettings, Vda5050Identity, resolve_identity
from roompose.mqtt.initresults import InitResult, InitWatch
from roompose.mqtt.mapactions import MapActionRunner, MapHandler
from roompose.mqtt.vda import VdaVehicle
from roompose.odomsg import OdometryFeedResult, OdometryInput, describe_error, parse_odometry_json
from roompose.poses import Mailbox, PoseBus, Subscription
from roompose.runtime.retry import Backoff

log = logging.getLogger("roompose.mqtt")

InitPositionHandler = Callable[[str, P.InitPosition], Awaitable[None]]
RoomIdFor = Callable[[str], "str | None"]
#: Whether this instance polls the sensor (several instances on one database).
Owns = Callable[[str], bool]
OdometryHandler = Callable[[str, list[OdometryInput]], OdometryFeedResult]
#: ``online`` (fresh poses), ``stale`` (connected, no recent pose) or ``offline`` (no session).
SensorHealth = Callable[[str], str]
#: How often sensor health is checked for the status topic (seconds).
HEALTH_POLL_S = 0.25

#: Repeated identical connection errors are logged at most this often (seconds).
LOG_REPEAT_S = 30.0
#: The map list in ``state`` is refreshed from the room store this often (seconds), so rooms
#: uploaded over REST show up without a map action.
MAPS_REFRESH_S = 5.0


@dataclass(slots=True)
class _Out:
    payload: bytes | dict[str, Any]
    qos: int = 0
    retain: bool = False
    #: VDA 5050 messages get their per-topic headerId when actually sent
    vda: bool = False
    #: 3.0 visualization: ``referenceStateHeaderId`` = the last headerId sent on this topic
    ref_state_topic: str | None = None
    #: the topic when the outbox key is not the topic (a message that must not be superseded)
    topic: str | None = None
    #: the sensor it speaks for: not sent once another instance owns it
    sensor: str | None = None


def _describe(exc: BaseException) -> str:
    """One-line, human reason for a connection failure."""
    text = str(exc) or type(exc).__name__
    rc = getattr(exc, "rc", None)
    low = text.lower()
    if rc in (4, 5, 134, 135) or "not authori" in low or "bad user" in low:
        return f"the broker refused the credentials ({text}); check mqtt.username / mqtt.password"
    if isinstance(exc, aiomqtt.MqttError) and ("refused" in low or "errno" in low):
        return f"broker unreachable ({text})"
    if "disconnect" in low:
        return f"lost the connection to the broker ({text})"
    if "timed out" in low:
        return f"broker did not answer ({text})"
    return text


T = TypeVar("T")


def _cancels() -> int:
    task = asyncio.current_task()
    return 0 if task is None else task.cancelling()


def _raise_if_dropped(before: int) -> None:
    """Raise the cancellation of this task that an awaited call dropped (see :func:`_mqtt`)."""
    if _cancels() > before:
        raise asyncio.CancelledError


async def _mqtt(call: Awaitable[T]) -> T:
    """``await call`` (an aiomqtt publish or subscribe) without losing a cancellation.

    aiomqtt waits for the broker with ``asyncio.wait_for``, and Python 3.11's returns the
    result instead of raising when the cancellation comes in the loop iteration the result
    does (CPython gh-86296, rewritten in 3.12). A sender cancelled as its PUBACK came in went
    back to waiting on the outbox, and its link, the MQTT output and so the service's
    TaskGroup waited on it for good: an instance given SIGTERM never exited. The dropped
    request still shows in :meth:`asyncio.Task.cancelling`, so it is raised here.
    """
    before = _cancels()
    result = await call
    _raise_if_dropped(before)
    return result


class MqttBridge:
    """One MQTT client per service instance, publishing every sensor's poses.

    ``sensors`` maps sensor id → VDA 5050 identity (None = defaults: serial number = sensor id).
    ``on_init_position(sensor, init)`` is awaited for each ``initPosition`` action; raising
    (anything) marks the action FAILED. ``mapId`` is the pose message's ``room_id``;
    ``room_id_for(sensor)`` (the active room reference) fills in when a message has none.
    ``on_odometry(sensor, samples)`` (the service's odometry port) takes the samples of each
    ``roompose/{sensor}/odometry`` message; a malformed one is counted and logged.
    """

    def __init__(
        self,
        settings: MqttSettings,
        bus: PoseBus,
        sensors: Mapping[str, Vda5050Identity | None],
        on_init_position: InitPositionHandler | None = None,
        room_id_for: RoomIdFor | None = None,
        *,
        on_odometry: OdometryHandler | None = None,
        maps: MapHandler | None = None,
        sensor_health: SensorHealth | None = None,
        owns: Owns | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.settings = settings
        self.bus = bus
        self._address_sensors(sensors)
        self.map_runner = MapActionRunner(maps, self._after_map_action)
        self.on_init_position = on_init_position
        self.room_id_for = room_id_for
        self.on_odometry = on_odometry
        self.sensor_health = sensor_health
        self._owns = owns
        #: with ``owns``: the will holder of each owned sensor's will, by will
        self._holders: dict[tuple[str, str], asyncio.Task[None]] = {}
        self.not_owned = 0
        self._health: dict[str, str] = {}
        self.init_watch = InitWatch()
        self._clock = clock
        #: latest value per topic, oldest first; a newer message supersedes an unsent one
        self._outbox: Mailbox[str, _Out] = Mailbox(settings.queue_size)
        self._header_ids: dict[str, int] = {}
        self._last_vis: dict[str, float] = {}
        self._last_state: dict[str, float] = {}
        self._kept = 0
        self._tasks: set[asyncio.Task[None]] = set()
        self._connected = False
        self._holders_connected: dict[str, bool] = {}
        self._init_bucket: dict[str, tuple[float, float]] = {}
        self._logged: dict[str, tuple[str, float]] = {}
        self._sub: Subscription | None = None
        self._zero_counters()

    def _address_sensors(self, sensors: Mapping[str, Vda5050Identity | None]) -> None:
        """Each sensor's VDA 5050 identity and topics, and the reverse maps from a subscribed
        topic back to its sensor."""
        settings = self.settings
        self.identities: dict[str, Vda5050Identity] = {
            s: resolve_identity(s, ident) for s, ident in sensors.items()
        }
        self.vehicles: dict[str, VdaVehicle] = {
            s: VdaVehicle(settings, s, ident) for s, ident in self.identities.items()
        }
        self.topics: dict[str, P.SensorTopics] = {s: v.topics for s, v in self.vehicles.items()}
        self._actions_topic: dict[str, str] = {t.instant_actions: s for s, t in self.topics.items()}
        # One will per connection: (sensor, "status" | "connection") in connection order.
        self._wills: list[tuple[str, str]] = [
            (s, kind)
            for kind, on in (("status", settings.publish.status), ("connection", settings.publish.connection))
            if on
            for s in self.topics
        ]
        self._odometry_topic: dict[str, str] = {
            f"{settings.roompose_prefix}/{s}/odometry": s for s in self.identities
        }

    def _zero_counters(self) -> None:
        """The counters :meth:`status` reports, and when an error was last logged."""
        self._action_results = 0
        self.odometry_messages = 0
        self.odometry_malformed = 0
        self._odometry_error_logged = -math.inf
        self.last_error: str | None = None
        self.last_error_at: float | None = None
        self.published = 0
        self.publish_errors = 0
        self.connects = 0
        self.connect_failures = 0
        self.reconnects = 0
        self.throttled = 0
        self.malformed = 0
        self.init_positions = 0
        self.init_failures = 0
        self.rate_limited = 0
        self.received = 0
        self.payload_errors = 0
        self._payload_error_logged = -math.inf

    # --- public ------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """Connection state and counters, for ``/readyz`` and ``/metrics``."""
        return {
            "enabled": True,
            "connected": self._connected,
            "broker": self.settings.redacted_url(),
            "client_id": self.settings.client_id,
            "last_error": self.last_error,
            "last_error_at": self.last_error_at,
            "published": self.published,
            "dropped": self._outbox.dropped,
            # poses superseded on the bus before the bridge read them (it fell behind)
            "bus_skipped": self._sub.replaced if self._sub is not None else 0,
            "queued": len(self._outbox),
            "throttled": self.throttled,
            "publish_errors": self.publish_errors,
            "payload_errors": self.payload_errors,
            "connects": self.connects,
            "connect_failures": self.connect_failures,
            "reconnects": self.reconnects,
            "received": self.received,
            "malformed": self.malformed,
            "init_positions": self.init_positions,
            "init_rate_limited": self.rate_limited,
            "init_failures": self.init_failures,
            "odometry_messages": self.odometry_messages,
            "odometry_malformed": self.odometry_malformed,
            "will_holders_connected": dict(self._holders_connected),
            # with several instances: messages of sensors another instance polls, not sent
            "not_owned": self.not_owned,
            "map_actions": self.map_runner.actions,
            "map_failures": self.map_runner.failures,
        }

    async def run(self) -> None:
        """Run until cancelled. Never raises otherwise (errors are logged and in status())."""
        sub = self.bus.subscribe()
        self._sub = sub
        # With several instances the wills follow ownership (_follow_ownership).
        wills = list(self._wills) if self._owns is None else []
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._consume(sub))
                tg.create_task(self._link(wills[0] if wills else None, primary=True))
                for w in wills[1:]:
                    tg.create_task(self._link(w, primary=False))
                if self._owns is not None:
                    tg.create_task(self._follow_ownership())
                if self.map_runner.enabled and self.settings.publish.state:
                    tg.create_task(self._refresh_maps_forever())
                if self.sensor_health is not None:
                    tg.create_task(self._watch_health())
        finally:
            sub.close()
            for t in list(self._tasks):
                t.cancel()
            # Each says offline for its will on the way out (bounded by its publish timeout).
            await asyncio.gather(*(self._drop_holder(w) for w in list(self._holders)))
            self._connected = False

    # --- ownership (several instances) ------------------------------------------------

    def _owned(self, sensor: str) -> bool:
        return self._owns is None or self._owns(sensor)

    async def _follow_ownership(self) -> None:
        """Will holders for exactly the sensors this instance owns (checked every
        ``HEALTH_POLL_S``; giving one up normally goes through :meth:`release` first)."""
        while True:
            for will in self._wills:
                owned = self._owned(will[0])
                if owned and will not in self._holders:
                    self._health.pop(will[0], None)  # report it afresh as the new owner
                    self._holders[will] = asyncio.create_task(self._link(will, primary=False))
                elif not owned and will in self._holders:
                    await self._drop_holder(will)
            await asyncio.sleep(HEALTH_POLL_S)

    async def _drop_holder(self, will: tuple[str, str]) -> None:
        task = self._holders.pop(will, None)
        if task is None:
            return
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        holder = will[0] if will[1] == "status" else ":".join(will)
        self._holders_connected.pop(holder, None)

    async def release(self, sensor: str) -> None:
        """This instance gives ``sensor`` up (its lease is released right after): retained
        ``offline`` / ``OFFLINE`` from its holders, whose clean disconnect disarms the wills,
        so the next owner's ``ONLINE`` comes after, not before."""
        if self._owns is None:
            return
        await asyncio.gather(*(self._drop_holder(w) for w in self._wills if w[0] == sensor))

    # --- pose bus → outbox ------------------------------------------------------------

    async def _consume(self, sub: Subscription) -> None:
        async for msg in sub:
            try:
                # the MQTT payloads are built from the wire form, as the pose topic sends it
                self._enqueue_pose(msg.to_json())
            except Exception:  # a bad message must not stop the bridge (nor flood the log)
                self.payload_errors += 1
                now = time.monotonic()
                if now - self._payload_error_logged > LOG_REPEAT_S:
                    self._payload_error_logged = now
                    log.exception("MQTT: could not build payloads for a pose message (skipped)")

    def _identity(self, sensor: str) -> tuple[Vda5050Identity, P.SensorTopics]:
        if sensor not in self.identities:
            # A sensor the bridge was not told about still gets default topics.
            ident = resolve_identity(sensor, None)
            self.identities[sensor] = ident
            self.vehicles[sensor] = VdaVehicle(self.settings, sensor, ident)
            self.topics[sensor] = self.vehicles[sensor].topics
        return self.identities[sensor], self.topics[sensor]

    def _map_id(self, sensor: str) -> str | None:
        if self.room_id_for is None:
            return None
        try:
            return self.room_id_for(sensor)
        except Exception:
            return None

    def _enqueue_pose(self, msg: dict[str, Any]) -> None:
        sensor = str(msg.get("sensor"))
        if not self._owned(sensor):
            # A pose another instance made (shared for REST and the WebSocket): its own
            # bridge publishes it.
            self.not_owned += 1
            return
        _ident, topics = self._identity(sensor)
        vehicle = self.vehicles[sensor]
        pub = self.settings.publish
        now_mono = time.monotonic()
        error_changed = vehicle.note_pose(msg)
        decided = self.init_watch.on_pose(msg, now=self._clock())
        if decided is not None:
            self._init_result(decided)
        if pub.pose:
            self._outbox.put(topics.pose, _Out(P.pose_payload(msg), sensor=sensor))
        if pub.visualization:
            hz = self.settings.visualization_max_hz
            # Rate-limit on the device clock when there is one: its stamps are evenly spaced,
            # arrival times are not. A clock that jumps back (device restart) resets it.
            ts = msg.get("sensor_ts_ms")
            t = ts / 1000.0 if isinstance(ts, int) and not isinstance(ts, bool) else now_mono
            last = self._last_vis.get(sensor)
            # 5 % slack so a sensor at exactly the configured rate is not halved by jitter
            if hz is not None and last is not None and 0.0 <= t - last < 0.95 / hz:
                self.throttled += 1
            else:
                self._last_vis[sensor] = t
                vis = vehicle.visualization(
                    msg,
                    now=self._clock(),
                    # the pose is in the frame of the room it was computed in; the active
                    # room may already have changed under it
                    map_id=None if msg.get("room_id") else self._map_id(sensor),
                )
                ref = topics.state if vehicle.v3 else None
                self._outbox.put(topics.visualization,
                                 _Out(vis, vda=True, ref_state_topic=ref, sensor=sensor))
        if pub.state:
            last = self._last_state.get(sensor)
            # a localization error that comes or goes is reported at once, not at the next tick
            if error_changed or last is None or now_mono - last >= 0.95 / self.settings.state_max_hz:
                self._enqueue_state(sensor)

    def _enqueue_state(self, sensor: str, *, keep: bool = False) -> None:
        """Queue a state; ``keep``: one that a newer state must not supersede (an action step
        the fleet manager has to see, e.g. downloadMap's INITIALIZING → RUNNING → FINISHED)."""
        _ident, topics = self._identity(sensor)
        vehicle = self.vehicles[sensor]
        self._last_state[sensor] = time.monotonic()
        st = vehicle.state(
            now=self._clock(),
            map_id=None if (vehicle.last_pose or {}).get("room_id") else self._map_id(sensor),
        )
        if keep:
            self._kept += 1
            self._outbox.put(f"{topics.state}\x00{self._kept}",
                             _Out(st, vda=True, topic=topics.state, sensor=sensor))
        else:
            self._outbox.put(topics.state, _Out(st, vda=True, sensor=sensor))

    # --- connections ------------------------------------------------------------------

    def _will_message(self, will: tuple[str, str], online: bool | None) -> tuple[str, bytes]:
        """(topic, payload) of a will: online / offline, or (``online`` None) the will itself."""
        sensor, kind = will
        if kind == "status":
            # (re)connecting says the sensor's current health, not a blanket online
            health = self._health.get(sensor, "online").encode()
            return self.topics[sensor].status, health if online else P.STATUS_OFFLINE
        vehicle = self.vehicles[sensor]
        topic = self.topics[sensor].connection
        state = (
            vehicle.connection_broken if online is None else ("ONLINE" if online else "OFFLINE")
        )
        # headerId per topic like every VDA message; the will's is taken when it is armed
        hid = self._header_ids.get(topic, -1) + 1
        self._header_ids[topic] = hid
        return topic, P.dumps(vehicle.connection(state, header_id=hid, now=self._clock()))

    def _client(self, will_spec: tuple[str, str] | None, suffix: str) -> aiomqtt.Client:
        s = self.settings
        user, password = s.credentials()
        will = None
        if will_spec is not None:
            topic, payload = self._will_message(will_spec, None)
            will = aiomqtt.Will(topic, payload, qos=1, retain=True)
        tls_params = None
        if s.tls:
            tls_params = aiomqtt.TLSParameters(
                ca_certs=str(s.ca_file) if s.ca_file else None,
                certfile=str(s.cert_file) if s.cert_file else None,
                keyfile=str(s.key_file) if s.key_file else None,
                cert_reqs=ssl.CERT_REQUIRED,
            )
        return aiomqtt.Client(
            s.host,
            s.port,
            username=user,
            password=password,
            identifier=s.client_id + suffix,
            keepalive=s.keepalive,
            will=will,
            clean_session=True,
            timeout=s.timeout_s,
            tls_params=tls_params,
            tls_insecure=s.tls_insecure if s.tls else None,
            logger=logging.getLogger("roompose.mqtt.paho"),
        )

    def _note_error(self, where: str, exc: BaseException, retry_in: float) -> None:
        reason = _describe(exc)
        self.last_error = reason
        self.last_error_at = self._clock()
        prev = self._logged.get(where)
        now = time.monotonic()
        if prev is None or prev[0] != reason or now - prev[1] > LOG_REPEAT_S:
            self._logged[where] = (reason, now)
            log.warning(
                "MQTT %s %s: %s; retrying in %.1f s",
                where,
                self.settings.redacted_url(),
                reason,
                retry_in,
            )

    async def _link(self, will: tuple[str, str] | None, *, primary: bool) -> None:
        """One connection with its reconnect loop (jittered exponential backoff)."""
        s = self.settings
        # status() names holders by sensor (status will) or sensor:connection
        holder = None if will is None else (will[0] if will[1] == "status" else ":".join(will))
        where = "connection to" if primary else f"will holder of {holder} at"
        suffix = "" if primary or will is None else f"-w{self._wills.index(will)}"
        attempt = 0
        ever = False
        while True:
            connected_at: float | None = None
            before = _cancels()
            try:
                async with self._client(will, suffix) as client:
                    _raise_if_dropped(before)  # the connect waits with wait_for too
                    connected_at = time.monotonic()
                    if primary:
                        self.connects += 1
                        if ever:
                            self.reconnects += 1
                        self._connected = True
                        log.info("MQTT connected to %s as %s", s.redacted_url(), s.client_id)
                    elif holder is not None:
                        self._holders_connected[holder] = True
                    ever = True
                    try:
                        await self._session(client, will, primary=primary)
                    except asyncio.CancelledError:
                        await self._say_offline(client, will)
                        raise
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                # Only a connection that lived a while restarts the backoff from the bottom: a
                # broker that accepts and drops us at once must not be hammered.
                if connected_at is not None and time.monotonic() - connected_at > s.reconnect_max_s:
                    attempt = 0
                delay = Backoff(s.reconnect_min_s, s.reconnect_max_s).delay(attempt)
                attempt += 1
                self._note_error(where, exc, delay)
                if primary:
                    self._connected = False
                    if connected_at is None:
                        self.connect_failures += 1
                elif holder is not None:
                    self._holders_connected[holder] = False
                await asyncio.sleep(delay)
            finally:
                if primary:
                    self._connected = False

    async def _say_offline(self, client: aiomqtt.Client, will: tuple[str, str] | None) -> None:
        """Clean shutdown: retained offline for the will this connection carries."""
        if will is None:
            return
        # Each connection speaks only for the will it carries.
        topic, payload = self._will_message(will, False)
        with contextlib.suppress(Exception):
            await client.publish(topic, payload, qos=1, retain=True, timeout=2.0)

    async def _session(
        self, client: aiomqtt.Client, will: tuple[str, str] | None, *, primary: bool
    ) -> None:
        """Everything done while connected; returns or raises when the connection ends."""
        if will is not None:
            topic, payload = self._will_message(will, True)
            await _mqtt(client.publish(topic, payload, qos=1, retain=True))
        if not primary:
            await self._hold(client, will)
        if self.settings.publish.instant_actions:
            for topic in self._actions_topic:
                await _mqtt(client.subscribe(topic, qos=1))
        if self.on_odometry is not None:
            for topic in self._odometry_topic:
                # a stream: a lost sample is superseded
                await _mqtt(client.subscribe(topic, qos=0))
        reader = asyncio.create_task(self._read(client))
        sender = asyncio.create_task(self._send(client))
        try:
            done, _ = await asyncio.wait({reader, sender}, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                t.result()
            raise aiomqtt.MqttError("disconnected")
        finally:
            for t in (reader, sender):
                t.cancel()
            await asyncio.gather(reader, sender, return_exceptions=True)

    async def _hold(self, client: aiomqtt.Client, will: tuple[str, str] | None) -> None:
        """A holder keeps its will armed until the connection ends (the iterator ends on
        disconnect). With several instances it also watches its own topic: the will of a
        former owner that froze (fired once the broker gives up on it) or its ``offline`` on
        waking would otherwise stand over this owner's online message; say it again."""
        watch = self._owns is not None and will is not None
        if watch and will is not None:
            await _mqtt(client.subscribe(self._will_topic(will), qos=1))
        async for m in client.messages:
            if watch and will is not None and self._says_down(will, m.payload):
                topic, payload = self._will_message(will, True)
                await _mqtt(client.publish(topic, payload, qos=1, retain=True))
                log.info("MQTT: %s said down while this instance owns %s: online again",
                         topic, will[0])
        raise aiomqtt.MqttError("disconnected")

    def _will_topic(self, will: tuple[str, str]) -> str:
        t = self.topics[will[0]]
        return t.status if will[1] == "status" else t.connection

    def _says_down(self, will: tuple[str, str], raw: Any) -> bool:
        """Whether a message on a will's topic says the sensor is gone when it is not (only
        down states: answering anything else could ping-pong with another publisher)."""
        data = raw if isinstance(raw, bytes) else str(raw).encode()
        if will[1] == "status":
            return data == P.STATUS_OFFLINE and self._health.get(will[0], "online") != "offline"
        try:
            state = json.loads(data).get("connectionState")
        except (ValueError, AttributeError):
            return False
        return state is not None and state != "ONLINE"

    async def _send(self, client: aiomqtt.Client) -> None:
        while True:
            key, out = await self._outbox.get()
            if out.sensor is not None and not self._owned(out.sensor):
                self.not_owned += 1  # queued before the sensor moved: the new owner speaks
                continue
            topic = out.topic or key
            payload = out.payload
            if isinstance(payload, dict):
                hid = self._header_ids.get(topic, -1) + 1
                extra: dict[str, Any] = {"headerId": hid}
                if out.ref_state_topic is not None:
                    extra["referenceStateHeaderId"] = max(
                        0, self._header_ids.get(out.ref_state_topic, 0)
                    )
                payload = P.dumps({**payload, **extra})
            else:
                hid = None
            try:
                await _mqtt(client.publish(topic, payload, qos=out.qos, retain=out.retain))
            except Exception:
                self.publish_errors += 1
                self._outbox.put_back(key, out)
                raise
            if hid is not None:
                self._header_ids[topic] = hid
            self.published += 1

    # --- instantActions ---------------------------------------------------------------

    async def _read(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            self.received += 1
            topic = str(message.topic)
            odom_sensor = self._odometry_topic.get(topic)
            if odom_sensor is not None:
                if self._owned(odom_sensor):
                    self._odometry(odom_sensor, message.payload)
                continue
            sensor = self._actions_topic.get(topic)
            if sensor is None:
                continue
            if not self._owned(sensor):
                self.not_owned += 1  # every instance subscribes; the owner acts and answers
                continue
            raw = message.payload
            data = raw if isinstance(raw, bytes | str) else b""
            try:
                parsed = A.parse_actions(data)
            except P.MalformedMessage as exc:
                self.malformed += 1
                log.warning("MQTT: malformed instantActions for %s skipped: %s", sensor, exc)
                continue
            vehicle = self.vehicles[sensor]
            for action in parsed.actions:
                if isinstance(action, A.Rejected):
                    self.malformed += 1
                    log.warning(
                        "MQTT: %s %s for %s rejected: %s",
                        action.action_type or "action",
                        action.action_id or "?",
                        sensor,
                        action.reason,
                    )
                    kind = action.action_type
                    if kind in A.INIT_TYPES:
                        kind = vehicle.init_type
                    self._record_action(
                        sensor, P.ActionState(action.action_id, "FAILED", action.reason, kind)
                    )
                    if kind == vehicle.init_type:
                        self._init_result(InitResult(
                            sensor, action.action_id, kind, "rejected", action.reason))
                    continue
                if isinstance(action, A.StateAction):
                    self._state_action(vehicle, action)
                    continue
                if isinstance(action, A.MapAction):
                    coro: Coroutine[Any, Any, None] = self.map_runner.run(vehicle, action)
                elif (limited := self._rate_limited(sensor)) is not None:
                    self._record_action(sensor, P.ActionState(
                        action.action_id, "FAILED", limited, vehicle.init_type))
                    continue
                elif action.map_id:
                    coro = self._apply_after_maps(sensor, action)
                else:
                    coro = self._apply(sensor, action)
                task = asyncio.create_task(coro)
                self._tasks.add(task)
                task.add_done_callback(self._tasks.discard)

    #: initPosition tasks in flight at once, over all sensors (each may load a room).
    MAX_INIT_TASKS = 64

    def _rate_limited(self, sensor: str) -> str | None:
        """Token bucket per sensor (``init_position_rate``, burst twice that) and a cap on
        tasks in flight: 3 000 initPositions in 0.2 s stalled the sensor for 2.3 s."""
        rate = self.settings.init_position_rate
        now = time.monotonic()
        tokens, last = self._init_bucket.get(sensor, (2 * rate, now))
        tokens = min(2 * rate, tokens + (now - last) * rate)
        if tokens < 1 or len(self._tasks) >= self.MAX_INIT_TASKS:
            self._init_bucket[sensor] = (tokens, now)
            self.rate_limited += 1
            return f"rate limited (at most {rate:g} initPosition/s per sensor)"
        self._init_bucket[sensor] = (tokens - 1, now)
        return None

    async def _apply_after_maps(self, sensor: str, init: P.InitPosition) -> None:
        # It names a map: let the map actions received before it (download, enable) finish.
        async with self.map_runner.lock(sensor):
            await self._apply(sensor, init)

    async def _apply(self, sensor: str, init: P.InitPosition) -> None:
        self.init_positions += 1
        log.info(
            "MQTT: initPosition %s for %s: x=%.3f y=%.3f theta=%.4f map=%s",
            init.action_id or "?",
            sensor,
            init.x,
            init.y,
            init.theta,
            init.map_id,
        )
        kind = self.vehicles[sensor].init_type
        try:
            if self.on_init_position is not None:
                await self.on_init_position(sensor, init)
        except Exception as exc:
            self.init_failures += 1
            reason = str(exc) if isinstance(exc, RoomposeError) else f"{type(exc).__name__}: {exc}"
            log.warning("MQTT: initPosition for %s failed: %s", sensor, reason)
            self._record_action(sensor, P.ActionState(init.action_id, "FAILED", reason, kind))
            self._init_result(InitResult(sensor, init.action_id, kind, "failed", reason))
            return
        now = self._clock()
        self.init_watch.accepted(sensor, init.action_id, kind, init.x, init.y, init.theta,
                                 now=now, now_iso=P.iso_utc_ms(now))
        self._init_result(InitResult(sensor, init.action_id, kind, "accepted", "",
                                     init.x, init.y, init.theta))
        if init.last_node_id:
            self.vehicles[sensor].last_node = init.last_node_id
        # an initPosition with a mapId may have switched the active map: the FINISHED state
        # shows the new map ENABLED
        await self.map_runner.refresh(self.vehicles[sensor])
        self._record_action(sensor, P.ActionState(init.action_id, "FINISHED", "", kind))

    def _init_result(self, res: InitResult) -> None:
        """``{prefix}/{sensor}/actions``: every outcome, none superseded by the next."""
        if not self.settings.publish.actions:
            return
        self._action_results += 1
        topic = f"{self.settings.roompose_prefix}/{res.sensor}/actions"
        payload = P.dumps(res.as_dict(P.iso_utc_ms(self._clock())))
        self._outbox.put(f"{topic}\x00{self._action_results}",
                         _Out(payload, qos=1, topic=topic, sensor=res.sensor))

    async def _watch_health(self) -> None:
        """A sensor that stops delivering poses: retained ``stale`` / ``offline`` status, and
        the last pose once more as ``stale`` so visualization says positionInitialized false
        (before, the last message stayed initialized and the status ``online``)."""
        assert self.sensor_health is not None
        while True:
            for sensor in list(self.vehicles):
                if not self._owned(sensor):
                    continue
                health = self.sensor_health(sensor)
                if health == self._health.get(sensor, "online"):
                    continue
                self._health[sensor] = health
                if self.settings.publish.status:
                    self._outbox.put(self.topics[sensor].status,
                                     _Out(health.encode(), qos=1, retain=True, sensor=sensor))
                last = self.vehicles[sensor].last_pose
                if health != "online" and last is not None:
                    self._last_vis.pop(sensor, None)  # not throttled: it is the news
                    self._enqueue_pose({**last, "status": "stale", "reason": f"sensor {health}"})
            await asyncio.sleep(HEALTH_POLL_S)

    def _odometry(self, sensor: str, raw: Any) -> None:
        """One odometry message to the port; never raises (a bad payload is counted)."""
        self.odometry_messages += 1
        data = raw if isinstance(raw, bytes | str) else b""
        try:
            samples = parse_odometry_json(data)
        except ValueError as exc:
            self.odometry_malformed += 1
            self._log_odometry("malformed odometry for %s skipped: %s", sensor, describe_error(exc))
            return
        if self.on_odometry is None:
            return
        try:
            res = self.on_odometry(sensor, samples)
        except Exception as exc:
            self.odometry_malformed += 1
            self._log_odometry("odometry for %s failed: %s", sensor, str(exc))
            return
        if res.rejected:
            self._log_odometry("odometry for %s: rejected %s", sensor, str(res.rejected))

    def _log_odometry(self, fmt: str, sensor: str, what: str) -> None:
        # Odometry streams at tens of Hz: one warning per LOG_REPEAT_S, the rest in counters.
        now = time.monotonic()
        if now - self._odometry_error_logged > LOG_REPEAT_S:
            self._odometry_error_logged = now
            log.warning("MQTT: " + fmt, sensor, what)

    def _record_action(self, sensor: str, st: P.ActionState) -> None:
        self.vehicles[sensor].record(st)
        if self.settings.publish.state:
            self._enqueue_state(sensor, keep=True)

    def _state_action(self, vehicle: VdaVehicle, action: A.StateAction) -> None:
        # Only where roompose is the adapter: otherwise they are the vehicle adapter's.
        if not self.settings.publish.state:
            return
        if action.action_type == "clearInstantActions":
            vehicle.clear_finished()
        # FINISHED with the state that carries it: "the state has been communicated"
        self._record_action(
            vehicle.sensor, P.ActionState(action.action_id, "FINISHED", "", action.action_type)
        )

    # --- maps -------------------------------------------------------------------------

    async def _after_map_action(self, vehicle: VdaVehicle, state: P.ActionState) -> None:
        """Called by the map runner at every step (the map list is fresh): report it."""
        self._record_action(vehicle.sensor, state)

    async def _refresh_maps_forever(self) -> None:
        while True:
            for vehicle in list(self.vehicles.values()):
                await self.map_runner.refresh(vehicle)
            await asyncio.sleep(MAPS_REFRESH_S)


__all__ = ["InitPositionHandler", "MqttBridge", "OdometryHandler"]
