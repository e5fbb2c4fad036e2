"""Settings of the MQTT bridge (the ``mqtt:`` block of the service config, and per-sensor
``vda5050:`` identities).

Plain pydantic models so the service settings can nest them (``settings.mqtt: MqttSettings |
None``; absent = MQTT off). Unknown keys are rejected so a typo in a config file is an error.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Literal
from urllib.parse import unquote, urlsplit

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator, model_validator


def _default_client_id() -> str:
    # Unique per instance: two services with the same client id would kick each other off
    # the broker in a loop.
    return f"roompose-{os.getpid()}-{secrets.token_hex(3)}"


class Vda5050Identity(BaseModel):
    """How one sensor's vehicle is named on VDA 5050 topics and headers."""

    model_config = ConfigDict(extra="forbid")

    manufacturer: str = Field(
        default="roompose",
        min_length=1,
        description="VDA 5050 `manufacturer` of the vehicle (topic level and header field).",
    )
    serial_number: str | None = Field(
        default=None,
        min_length=1,
        description="VDA 5050 `serialNumber` of the vehicle (topic level and header field); "
        "default: the sensor id.",
    )
    interface_name: str | None = Field(
        default=None,
        description="Override of the interface name topic level for this vehicle "
        "(default: `mqtt.vda5050_interface`).",
    )
    major_version: str | None = Field(
        default=None,
        description="Override of the major version topic level (e.g. `v2`) for this vehicle "
        "(default: `mqtt.vda5050_major_version` for 2.1, `v3` for 3.0).",
    )
    version: Literal["2.1", "3.0"] = Field(
        default="2.1",
        description="VDA 5050 version this vehicle's fleet manager speaks: `2.1` (topics "
        "`…/v2/…`, `agvPosition`, `initPosition`) or `3.0` (topics `…/v3/…`, "
        "`mobileRobotPosition`, `initializePosition`). See docs/mqtt.md for the table.",
    )

    @field_validator("manufacturer", "serial_number", "interface_name")
    @classmethod
    def _topic_safe(cls, v: str | None) -> str | None:
        if v is not None and any(c in v for c in "/+#\x00"):
            raise ValueError("must not contain '/', '+', '#' or NUL (it is a topic level)")
        return v


class MqttPublishers(BaseModel):
    """Which publishers are on."""

    model_config = ConfigDict(extra="forbid")

    visualization: bool = Field(
        default=True, description="Publish VDA 5050 `…/visualization` (agvPosition) per sensor."
    )
    pose: bool = Field(
        default=True, description="Publish the full pose message on `roompose/{sensor}/pose`."
    )
    status: bool = Field(
        default=True,
        description="Publish retained `online` / `stale` / `offline` on "
        "`roompose/{sensor}/status` (with a last will `offline`).",
    )
    actions: bool = Field(
        default=True,
        description="Publish each `initPosition` outcome (accepted, rejected, failed, "
        "confirmed, overridden, unconfirmed) on `roompose/{sensor}/actions`.",
    )
    state: bool = Field(
        default=False,
        description="Publish a minimal VDA 5050 `…/state` (agvPosition + actionStates of "
        "initPosition). Off by default: the vehicle's own VDA 5050 adapter owns `state`.",
    )
    instant_actions: bool = Field(
        default=True,
        description="Subscribe to `…/instantActions` and apply `initPosition` / "
        "`initializePosition` and the map actions `downloadMap`, `enableMap`, `deleteMap`.",
    )
    connection: bool = Field(
        default=False,
        description="Publish VDA 5050 `…/connection` (retained ONLINE / OFFLINE, with a last "
        "will CONNECTIONBROKEN (2.1) / CONNECTION_BROKEN (3.0)). Off by default: only when "
        "roompose is the vehicle's adapter, otherwise the vehicle's own adapter owns it.",
    )


class MqttSettings(BaseModel):
    """Connection and topic settings of the MQTT bridge."""

    model_config = ConfigDict(extra="forbid")

    url: str = Field(
        default="mqtt://127.0.0.1:1883",
        description="Broker URL: `mqtt://host[:port]` (default port 1883) or "
        "`mqtts://host[:port]` (TLS, default port 8883). Credentials may be given as "
        "`mqtt://user:pass@host`.",
    )
    ca_file: Path | None = Field(
        default=None, description="CA bundle to verify the broker (mqtts)."
    )
    cert_file: Path | None = Field(
        default=None, description="Client certificate for mutual TLS (mqtts)."
    )
    key_file: Path | None = Field(
        default=None, description="Private key of the client certificate."
    )
    tls_insecure: bool = Field(
        default=False, description="Skip broker hostname verification (test setups only)."
    )
    username: str | None = Field(default=None, description="Broker user name.")
    password: SecretStr | None = Field(default=None, description="Broker password.")
    client_id: str = Field(
        default_factory=_default_client_id,
        description="MQTT client id; unique per service instance by default.",
    )
    keepalive: int = Field(default=30, ge=5, le=3600, description="MQTT keepalive in seconds.")
    timeout_s: float = Field(
        default=5.0,
        gt=0,
        le=120,
        description="Timeout of connecting and of each publish / subscribe (seconds); a "
        "connection that stalls longer is dropped and re-established.",
    )
    reconnect_min_s: float = Field(
        default=0.25,
        gt=0,
        le=60,
        description="First reconnect delay (seconds); doubles per failed attempt, times a random 0.5–1 jitter.",
    )
    reconnect_max_s: float = Field(
        default=4.0, gt=0, le=600, description="Largest reconnect delay (seconds)."
    )
    queue_size: int = Field(
        default=1024,
        ge=1,
        le=1_000_000,
        description="Bound of the outgoing queue (distinct topics waiting); beyond it the "
        "oldest pending message is dropped and counted.",
    )
    init_position_rooms: Literal["any", "configured"] = Field(
        default="any",
        description="`initPosition` with a `mapId` may switch to `any` stored room, or only to "
        "the sensor's `configured` room (`sensors[].room`); the broker's ACLs decide who may "
        "publish `instantActions` at all.",
    )
    init_position_rate: float = Field(
        default=10.0,
        gt=0,
        le=1000,
        description="`initPosition` actions per second and sensor (burst: twice that); more are "
        "answered FAILED without being applied.",
    )
    roompose_prefix: str = Field(
        default="roompose",
        min_length=1,
        description="Prefix of roompose's own topics (`{prefix}/{sensor}/pose`).",
    )
    vda5050_interface: str = Field(
        default="uagv", min_length=1, description="VDA 5050 interfaceName topic level."
    )
    vda5050_major_version: str = Field(
        default="v2", pattern=r"^v\d+$", description="VDA 5050 major version topic level."
    )
    vda5050_version: str = Field(
        default="2.1.0",
        description="VDA 5050 protocol version written into 2.1 message headers.",
    )
    vda5050_v3_version: str = Field(
        default="3.0.0",
        pattern=r"^3\.\d+\.\d+$",
        description="VDA 5050 protocol version written into 3.0 message headers.",
    )
    map_id_with_version: bool = Field(
        default=True,
        description="VDA 5050 2.1 `agvPosition.mapId` as the room reference `ID@VERSION` "
        "(true) or the room id alone (false: for a master control configured with `hall-a`; "
        "the version is in `state.maps`). 3.0 messages always carry the id alone.",
    )
    localized_max_std_m: float = Field(
        default=0.0,
        ge=0,
        le=10,
        description="0 (default): only a `tracking` pose, one this scan confirmed, is vouched "
        "for (`positionInitialized` / `localized` true). Above 0: a `coasting` pose (carried by "
        "prediction, not confirmed by its scan) is also vouched for while the position standard "
        "deviation along the covariance's major axis stays below this (metres).",
    )
    map_download_max_bytes: int = Field(
        default=16 * 1024 * 1024,
        ge=1024,
        le=1024 * 1024 * 1024,
        description="`downloadMap`: largest room document accepted (bytes); larger fails.",
    )
    map_download_timeout_s: float = Field(
        default=30.0,
        gt=0,
        le=600,
        description="`downloadMap`: time bound of the whole download (seconds).",
    )
    visualization_max_hz: float | None = Field(
        default=None,
        gt=0,
        le=100,
        description="Upper rate of `visualization` per sensor (Hz); default: every pose "
        "(the sensor rate).",
    )
    state_max_hz: float = Field(
        default=1.0,
        gt=0,
        le=100,
        description="Upper rate of the optional minimal `state` per sensor (Hz).",
    )
    publish: MqttPublishers = Field(
        default_factory=MqttPublishers, description="Which publishers are on."
    )

    @field_validator("url")
    @classmethod
    def _check_url(cls, v: str) -> str:
        parts = urlsplit(v)
        if parts.scheme not in ("mqtt", "mqtts"):
            raise ValueError("scheme must be mqtt:// or mqtts://")
        if not parts.hostname:
            raise ValueError("the URL names no host")
        try:
            _ = parts.port
        except ValueError as exc:
            raise ValueError(f"bad port: {exc}") from None
        if parts.path not in ("", "/"):
            raise ValueError("the URL must not have a path")
        return v

    @field_validator("roompose_prefix", "vda5050_interface")
    @classmethod
    def _topic_prefix(cls, v: str) -> str:
        if any(c in v for c in "+#\x00") or v.startswith("/") or v.endswith("/"):
            raise ValueError("must not contain '+', '#', NUL or start/end with '/'")
        return v

    @model_validator(mode="after")
    def _check_backoff(self) -> MqttSettings:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be >= reconnect_min_s")
        return self

    # --- derived -------------------------------------------------------------------------

    @property
    def tls(self) -> bool:
        return urlsplit(self.url).scheme == "mqtts"

    @property
    def host(self) -> str:
        return urlsplit(self.url).hostname or "127.0.0.1"

    @property
    def port(self) -> int:
        return urlsplit(self.url).port or (8883 if self.tls else 1883)

    def credentials(self) -> tuple[str | None, str | None]:
        """(username, password): explicit fields win over the URL's userinfo."""
        parts = urlsplit(self.url)
        user = (
            self.username
            if self.username is not None
            else (unquote(parts.username) if parts.username else None)
        )
        if self.password is not None:
            pw: str | None = self.password.get_secret_value()
        else:
            pw = unquote(parts.password) if parts.password else None
        return user, pw

    def redacted_url(self) -> str:
        """The URL without credentials, for logs and status."""
        scheme = "mqtts" if self.tls else "mqtt"
        return f"{scheme}://{self.host}:{self.port}"


def resolve_identity(sensor_id: str, identity: Vda5050Identity | None) -> Vda5050Identity:
    """The sensor's identity with the serial number defaulted to the sensor id."""
    ident = identity or Vda5050Identity()
    if ident.serial_number is None:
        ident = ident.model_copy(update={"serial_number": sensor_id})
    return ident


__all__ = ["MqttPublishers", "MqttSettings", "Vda5050Identity", "resolve_identity"]
