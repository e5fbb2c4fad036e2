"""``roompose serve [--config FILE]``: the localization service (HTTP, WebSocket, MQTT).

With no config file and no sensors configured it runs the embedded demo: the built-in emulated
NAV-350 driving through the paper's hall (served on a loopback port and read through a real
sensor session), the hall's room pre-loaded, SQLite under ./data, HTTP on 127.0.0.1:8350.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import os

from roompose.errors import ConfigError
from roompose.settings import Settings, load_settings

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


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from roompose.api.app import create_app

    settings = resolve_settings(args.config, args.host, args.port)
    check_bind(settings)
    if not settings.sensors and not settings.emulate:
        log.warning("no sensors configured and emulate is off: serving rooms and surveys only")
    app = create_app(settings)
    log.info("roompose on http://%s:%d/", settings.http.host, settings.http.port)
    uvicorn.run(
        app,
        host=settings.http.host,
        port=settings.http.port,
        log_level=logging.getLevelName(logging.getLogger().level).lower(),
        ws="websockets-sansio",
        lifespan="on",
        timeout_graceful_shutdown=10,
    )
    return 0
