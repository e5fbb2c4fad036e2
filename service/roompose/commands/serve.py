"""``roompose serve [--config FILE]``: the localization service (HTTP, WebSocket, MQTT).

This is the composition root: :func:`compose` builds the service, its inputs (sensor
sessions, the demo emulator) and its outputs (MQTT) and runs them in one TaskGroup it owns;
the HTTP adapter enters it from its lifespan. Adding an input or output is one line here.

With no config file and no sensors configured it runs the embedded demo: the built-in emulated
NAV-350 driving through the paper's hall (served on a loopback port and read through a real
sensor session), the hall's room pre-loaded, SQLite under ./data, HTTP on 127.0.0.1:8350.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import ipaddress
import logging
import os
import socket
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

from roompose.errors import ConfigError, RoomposeError
from roompose.runtime.emulator import NavEmulator
from roompose.runtime.ports import Input, Output
from roompose.runtime.service import SeedRoom, Service, SourceFactory, sensor_client_factory
from roompose.settings import SensorSettings, Settings, load_settings

HELP = "run the localization service (HTTP, WebSocket, MQTT)"
log = logging.getLogger("roompose.serve")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        metavar="FILE",
        help="YAML or TOML settings file; ROOMPOSE_* environment variables override it",
    )
    p.add_argument("--host", help="override http.host")
    p.add_argument("--port", type=int, help="override http.port")


def resolve_settings(config: str | None, host: str | None = None, port: int | None = None) -> Settings:
    settings = load_settings(config)
    updates: dict[str, object] = {}
    if host is not None:
        updates["host"] = host
    if port is not None:
        if not 0 <= port <= 65535:
            raise ConfigError("--port must be 0..65535")
        updates["port"] = port
    if updates:
        settings = settings.model_copy(update={"http": settings.http.model_copy(update=updates)})
    # No config at all: the embedded demo, unless emulation was switched off explicitly.
    if config is None and not settings.sensors and "ROOMPOSE_EMULATE" not in {
        k.upper() for k in os.environ
    }:
        settings = settings.model_copy(update={"emulate": True})
    return settings


def check_bind(settings: Settings) -> None:
    """Without tokens the service trusts every caller: refuse to listen beyond loopback."""
    if not settings.auth.tokens and not is_loopback(settings.http.host):
        raise ConfigError(
            f"refusing to bind HTTP to {settings.http.host} without auth.tokens "
            "(anyone who can reach it could change rooms); set auth.tokens or bind 127.0.0.1"
        )


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


DEMO_SENSOR = "demo"
DEMO_ROOM = "paper"
#: Seconds the adapters get to stop before the service itself stops.
OUTPUT_STOP_S = 10.0


@dataclass
class Running:
    """The composed system while it runs: the service, its adapters, the demo emulators."""

    service: Service
    adapters: list[Input | Output] = field(default_factory=list)
    emulators: list[NavEmulator] = field(default_factory=list)


def adapters_for(settings: Settings, svc: Service) -> list[Input | Output]:
    """The configured adapters with tasks of their own: one line each (a ROS 2 output, an
    odometry input from a CAN bus would be the next lines; see docs/architecture.md)."""
    adapters: list[Input | Output] = []
    if settings.mqtt is not None:
        from roompose.mqtt.output import MqttOutput

        adapters.append(MqttOutput(settings.mqtt, svc))
    return adapters


async def _start_demo(stack: contextlib.AsyncExitStack) -> tuple[NavEmulator, SensorSettings, SeedRoom]:
    """The built-in emulated NAV-350 driving through the paper's hall, on loopback TCP."""
    from roompose.sim import DriveTrajectory, builtin_doc, builtin_room

    room = builtin_room(DEMO_ROOM)
    emu = NavEmulator(room, DriveTrajectory.through_room(room), seed=7)
    host, port = await emu.start("127.0.0.1", 0)

    async def stop() -> None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(emu.stop(), 5)

    stack.push_async_callback(stop)
    cfg = SensorSettings(id=DEMO_SENSOR, host=host, port=port, dialect="auto")
    return emu, cfg, SeedRoom(DEMO_SENSOR, DEMO_ROOM, builtin_doc(DEMO_ROOM))


@contextlib.asynccontextmanager
async def compose(
    settings: Settings, *, source_factory: SourceFactory | None = sensor_client_factory
) -> AsyncIterator[Running]:
    """Start the service with its inputs and outputs in one TaskGroup; stop them on exit
    (the adapters first, then the service: sensors to standby, workers and store closed)."""
    async with contextlib.AsyncExitStack() as stack:
        emulators: list[NavEmulator] = []
        seeds: list[SeedRoom] = []
        if not settings.sensors and settings.emulate:
            emu, cfg, seed = await _start_demo(stack)
            emulators.append(emu)
            seeds.append(seed)
            settings = settings.model_copy(update={"sensors": [cfg]})
        svc = Service(settings, source_factory=source_factory, seed_rooms=seeds)
        async with asyncio.TaskGroup() as tg:
            await svc.start(tg)
            adapters = adapters_for(settings, svc)
            tasks: list[asyncio.Task[None]] = []
            try:
                for a in adapters:
                    svc.add_adapter(a)
                    await a.start()
                    tasks.append(tg.create_task(a.run(), name=f"adapter:{a.name}"))
                yield Running(svc, adapters, emulators)
            finally:
                for t in tasks:
                    t.cancel()
                if tasks:
                    await asyncio.wait(tasks, timeout=OUTPUT_STOP_S)
                await svc.stop()


class StartupError(RoomposeError):
    """The service cannot start (port taken, database unreachable): exit code 1, one line."""


def bind_http(host: str, port: int) -> socket.socket:
    """Bind the HTTP socket before anything starts.

    Uvicorn binds only after the app's lifespan has started the sensors, and a failed bind
    then waits on that shutdown with its signal handlers installed, so a taken port hung the
    process for good. Binding first makes it a one-line error before any task exists.
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise StartupError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
    family, kind, proto, _, addr = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(addr)
        sock.listen(2048)
    except OSError as exc:
        sock.close()
        raise StartupError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    sock.set_inheritable(True)
    return sock


def check_store(url: str) -> None:
    """Open and close the store once, so an unreachable or too-new database is one line.

    Inside the lifespan the same failure surfaces as uvicorn's multi-line exception-group
    traceback and exit code 3.
    """
    from roompose.store import RoomStore

    async def probe() -> None:
        store = RoomStore(url)
        await store.open()
        await store.close()

    try:
        asyncio.run(probe())
    except RoomposeError as exc:
        raise StartupError(f"database: {exc}") from None
    except Exception as exc:  # driver errors (refused, auth, unknown database) vary by backend
        raise StartupError(f"database {_safe_url(url)} unusable: {_one_line(exc)}") from None


def _safe_url(url: str) -> str:
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return "(unparsable url)"


def _one_line(exc: BaseException) -> str:
    while isinstance(exc, BaseExceptionGroup) and exc.exceptions:
        exc = exc.exceptions[0]
    text = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text}"


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from roompose.api.app import create_app
    from roompose.api.protocol import header_deadline_protocol

    settings = resolve_settings(args.config, args.host, args.port)
    check_bind(settings)
    sock = bind_http(settings.http.host, settings.http.port)
    try:
        check_store(settings.database.url)
    except StartupError:
        sock.close()
        raise
    if not settings.sensors and not settings.emulate:
        log.warning("no sensors configured and emulate is off: serving rooms and surveys only")
    port = sock.getsockname()[1]
    if settings.cluster is not None and settings.cluster.advertise_url is None:
        # Port 0 is known only now; other instances forward commands to this address.
        url = f"http://{settings.http.host}:{port}"
        settings = settings.model_copy(
            update={"cluster": settings.cluster.model_copy(update={"advertise_url": url})}
        )
    app = create_app(settings, running=lambda: compose(settings))
    log.info("roompose on http://%s:%d/", settings.http.host, port)
    config = uvicorn.Config(
        app,
        host=settings.http.host,
        port=port,
        log_level=logging.getLevelName(logging.getLogger().level).lower(),
        ws="websockets-sansio",
        http=header_deadline_protocol(settings.http.header_timeout_s),
        lifespan="on",
        timeout_graceful_shutdown=10,
    )
    server = uvicorn.Server(config)
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
    if not server.started:
        # The lifespan failed (uvicorn has logged why); exit 1 as documented, not uvicorn's 3.
        raise StartupError("the service did not start; see the log above")
    return 0
