"""Service settings: a YAML/TOML file and/or ``ROOMPOSE_…`` environment variables.

Environment variables override the file (``ROOMPOSE_HTTP__PORT=8351``; ``__`` nests). Unknown
keys are an error that names the key, so a typo never silently turns a feature off.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
    YamlConfigSettingsSource,
)

from roompose.cluster.config import ClusterSettings
from roompose.core.align.block_scores import KERNELS_ENV
from roompose.errors import ConfigError
from roompose.mqtt.config import MqttSettings, Vda5050Identity

DEFAULT_DB_URL = "sqlite+aiosqlite:///data/roompose.db"
_SENSOR_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class HttpSettings(_Strict):
    host: str = Field(default="127.0.0.1", description="Address the HTTP server binds to.")
    port: int = Field(default=8350, ge=0, le=65535, description="TCP port of the HTTP server.")
    cors_origins: list[str] = Field(
        default_factory=list,
        description="Origins allowed by CORS (e.g. `https://ops.example.com`); empty = CORS off.",
    )
    allowed_hosts: list[str] = Field(
        default_factory=list,
        description="Extra names clients may use in `Host` without tokens (besides `http.host` "
        "and the loopback names); other names get 421 (DNS-rebinding guard).",
    )
    header_timeout_s: float = Field(
        default=10.0,
        gt=0,
        le=600,
        description="A request must complete its headers within this many seconds of the "
        "connection opening (slow-header connections are closed).",
    )
    max_upload_bytes: int = Field(
        default=16 * 1024 * 1024,
        ge=1024,
        description="Largest request body accepted (room uploads); larger requests get 413.",
    )


class DatabaseSettings(_Strict):
    url: str = Field(
        default=DEFAULT_DB_URL,
        description="SQLAlchemy async URL: `sqlite+aiosqlite:///path.db` (default, WAL) or "
        "`postgresql+asyncpg://user:pass@host/db`.",
    )

    @field_validator("url")
    @classmethod
    def _check_url(cls, v: str) -> str:
        if not (v.startswith("sqlite+aiosqlite://") or v.startswith("postgresql+asyncpg://")):
            raise ValueError("must start with sqlite+aiosqlite:// or postgresql+asyncpg://")
        return v


class AuthSettings(_Strict):
    tokens: dict[str, Literal["viewer", "operator"]] = Field(
        default_factory=dict,
        description="Bearer tokens and their role: `viewer` reads, `operator` also mutates. "
        "Empty = no authentication (keep the service on loopback then).",
    )


class MountingSettings(_Strict):
    x: float = Field(default=0.0, description="Sensor origin x in the vehicle frame (m).")
    y: float = Field(default=0.0, description="Sensor origin y in the vehicle frame (m).")
    theta: float = Field(
        default=0.0, description="Sensor 0-index beam heading in the vehicle frame (rad)."
    )


class SessionSettings(_Strict):
    """Timeouts and pacing of the NAV-350 session (``runtime.sensor.SensorConfig``)."""

    request_timeout_s: float = Field(
        default=2.0, gt=0, le=60, description="An answer to a request must come within this."
    )
    mode_change_timeout_s: float = Field(
        default=10.0, gt=0, le=300,
        description="Answer time of a mode change (a real device loads its layout, starts "
        "the motor).",
    )
    connect_timeout_s: float = Field(default=3.0, gt=0, le=60, description="TCP connect timeout.")
    probe_timeout_s: float = Field(
        default=1.0, gt=0, le=60, description="Answer time of the dialect probe (`auto`)."
    )
    backoff_base_s: float = Field(
        default=0.5, gt=0, le=60, description="First reconnect delay (doubles, jittered)."
    )
    backoff_cap_s: float = Field(default=10.0, gt=0, le=600, description="Longest reconnect delay.")
    standby_timeout_s: float = Field(
        default=1.0, gt=0, le=60, description="Time given to the standby request on shutdown."
    )
    speed_interval_s: float = Field(
        default=0.125, ge=0, le=10,
        description="Least time between two `mNPOSSetSpeed` requests (odometry forwarding).",
    )
    remission: bool = Field(
        default=False,
        description="Ask the device for the RSSI1 channel too (`sWN NAVScanDataFormat 1 1`). "
        "No part of the localizer reads it, and it is a third (CoLa B) to 40 % (CoLa A) of "
        "every answer's bytes, so the service asks for distances only unless this is set.",
    )


#: Localizer options that are per-sensor settings, not localizer options.
_SENSOR_OWNED_OPTIONS = {"mount": "sensors[].mounting", "sensor_id": "sensors[].id"}


class LocalizerSettings(_Strict):
    """The localizer every worker builds: ``make_localizer(room, method, **options)``."""

    method: Literal["default", "bruteforce", "montecarlo", "sgd"] = Field(
        default="default", description="`default`, or one of the paper's methods."
    )
    options: dict[str, Any] = Field(
        default_factory=dict,
        description="The method's own options (for `default`: the flat names or group blocks "
        "of `LocalizerOptions`, docs/localizer.md); unknown names are an error at start-up.",
    )

    @model_validator(mode="after")
    def _check_options(self) -> LocalizerSettings:
        for key, where in _SENSOR_OWNED_OPTIONS.items():
            if key in self.options:
                raise ValueError(f"{key!r} is a per-sensor setting ({where}), not a localizer option")
        if not self.options:
            return self
        try:
            _dry_run(self.method, self.options)
        except (ConfigError, ValueError, TypeError) as exc:
            raise ValueError(str(exc)) from None
        return self


def _dry_run(method: str, options: dict[str, Any]) -> None:
    """Build the configured localizer once so bad options fail at start, not in a worker."""
    if method == "default":
        from roompose.core.localizer_options import LocalizerOptions

        LocalizerOptions.from_mapping(options)
        return
    from roompose.core.methods import make_localizer
    from roompose.core.room import parse_room

    # the paper's methods check their options before building anything for the room; a
    # 2 m square keeps the rest cheap
    tiny = {"format": "roompose.room/1", "name": "check",
            "walls": [[[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]]}
    make_localizer(parse_room(tiny), method, **options)


class SensorSettings(_Strict):
    id: str = Field(description="Sensor id (one per vehicle), used in URLs and topics.")
    host: str = Field(description="Address of the NAV-350 (or an emulator / replayer).")
    port: int = Field(default=2111, ge=1, le=65535, description="TCP port (2111 CoLa A, 2112 B).")
    dialect: Literal["auto", "A", "B"] = Field(
        default="auto", description="CoLa dialect: `auto` detects it from the first answer."
    )
    room: str | None = Field(
        default=None, description="Stored room id to activate at start (overrides the stored one)."
    )
    vda5050: Vda5050Identity | None = Field(
        default=None, description="VDA 5050 identity of the vehicle (MQTT topics)."
    )
    mounting: MountingSettings = Field(
        default_factory=MountingSettings,
        description="Sensor pose in the vehicle frame; poses are reported for the vehicle.",
    )
    use_device_pose: bool = Field(
        default=True,
        description="Run the NAV-350 in navigation mode (4) and poll mNPOSGetData, so its own "
        "reflector pose is reported as `device`; false = landmark-detection mode (3), scans only.",
    )
    session: SessionSettings | None = Field(
        default=None, description="This sensor's session timeouts; absent = the top-level `session`."
    )

    @field_validator("id")
    @classmethod
    def _check_id(cls, v: str) -> str:
        if not _SENSOR_ID.match(v):
            raise ValueError("1-64 characters of letters, digits, '_', '.', '-'")
        return v


class PipelineSettings(_Strict):
    workers: int = Field(
        default=0, ge=0, le=64, description="Localizer worker processes; 0 = one per CPU core."
    )
    ring_size: int = Field(
        default=4,
        ge=1,
        le=1024,
        description="Frames buffered per sensor before the oldest is dropped (and counted).",
    )
    history: int = Field(
        default=1000, ge=1, le=1_000_000, description="Pose messages kept per sensor for history."
    )
    stale_after_s: float = Field(
        default=1.0, gt=0, description="A latest pose older than this is reported `stale`."
    )
    save_pose_every_s: float = Field(
        default=2.0, gt=0, description="How often the last good pose per sensor is persisted."
    )
    survey_max_frames: int = Field(
        default=4800,
        ge=10,
        le=100_000,
        description="Frames a survey records at most (4800 = 10 minutes at 8 Hz, about 55 MB).",
    )
    worker_deadline_s: float = Field(
        default=2.0,
        gt=0,
        le=60,
        description="A worker call (one frame) that takes longer means the worker is hung: it "
        "is killed and replaced and its sensors move to the other workers.",
    )
    frame_deadline_s: float = Field(
        default=0.25,
        gt=0,
        le=60,
        description="A frame that has waited this long for its turn is dropped and counted "
        "(`late` in `GET /sensors/{id}`, `roompose_frames_late_total`), not localized: its "
        "pose would be older than two scan periods.",
    )
    bridge_late_frames: bool = Field(
        default=True,
        description="Frames right after a localized one that will not be published (late, or "
        "dropped by the full ring; up to four in a row) are fitted before the next frame, in "
        "the same worker call: the next frame is then predicted from one scan period back, "
        "which at 8 Hz keeps its prediction tight enough to skip the tracker's seeding search "
        "(fitting the frames in between costs less than that search). Not after a "
        "`relocalizing` or `lost` estimate, or one without a pose, whose next frames search "
        "anyway. Off: they are only dropped.",
    )
    search_lane: bool = Field(
        default=True,
        description="One more worker process for sensors without a track (global searches: "
        "kidnapped, lost, wrong room), so their slow frames do not delay the tracking frames "
        "of the sensors pinned with them.",
    )
    search_kernel: Literal["numpy", "lane", "all"] = Field(
        default="numpy",
        description="Which workers run the correlative search's block sums in the numba kernel "
        "(about half the CPU per search, the same results; each such process maps numba and "
        "LLVM, about 120 MB more RSS): `numpy` none (the default: the instance's memory stays "
        "as it was), `lane` the search lane only (relocalizations: kidnapped, lost, wrong "
        "room), `all` every worker. Without numba installed, or with ROOMPOSE_KERNELS=numpy, "
        "every worker runs the numpy sums.",
    )
    builder_deadline_s: float = Field(
        default=600.0,
        gt=0,
        description="A survey build that sends nothing (progress or result) for this long is "
        "killed and the survey fails.",
    )


class Settings(BaseSettings):
    """Everything `roompose serve` is configured with (design.md, *Configuration*)."""

    model_config = SettingsConfigDict(
        env_prefix="ROOMPOSE_", env_nested_delimiter="__", extra="forbid", case_sensitive=False
    )

    http: HttpSettings = Field(default_factory=HttpSettings, description="HTTP server.")
    database: DatabaseSettings = Field(
        default_factory=DatabaseSettings, description="Room / survey / pose store."
    )
    mqtt: MqttSettings | None = Field(
        default=None, description="MQTT bridge (VDA 5050 + roompose topics); absent = off."
    )
    auth: AuthSettings = Field(default_factory=AuthSettings, description="Bearer tokens.")
    sensors: list[SensorSettings] = Field(
        default_factory=list, description="NAV-350 sensors, one per vehicle."
    )
    emulate: bool = Field(
        default=False,
        description="With no sensors: run the built-in emulated NAV-350 driving through the "
        "paper's hall, its room pre-loaded.",
    )
    pipeline: PipelineSettings = Field(
        default_factory=PipelineSettings, description="Worker pool, buffers and history."
    )
    localizer: LocalizerSettings = Field(
        default_factory=LocalizerSettings, description="Localizer method and options."
    )
    session: SessionSettings = Field(
        default_factory=SessionSettings,
        description="NAV-350 session timeouts of every sensor without its own `session`.",
    )
    cluster: ClusterSettings | None = Field(
        default=None,
        description="Several instances sharing one PostgreSQL database (docs/scaling.md); "
        "absent = this instance polls every configured sensor itself.",
    )

    @model_validator(mode="after")
    def _cluster_needs_postgresql(self) -> Settings:
        if self.cluster is not None and not self.database.url.startswith("postgresql"):
            raise ValueError("cluster needs database.url on PostgreSQL (leases live there)")
        return self

    @model_validator(mode="after")
    def _unique_ids(self) -> Settings:
        seen: set[str] = set()
        for s in self.sensors:
            if s.id in seen:
                raise ValueError(f"duplicate sensor id {s.id!r}")
            seen.add(s.id)
        return self

    def session_of(self, sensor: SensorSettings) -> SessionSettings:
        return sensor.session if sensor.session is not None else self.session

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # the file named by load_settings, below the env vars (see _from_file)
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        if settings_cls.model_config.get("toml_file"):
            sources.append(TomlConfigSettingsSource(settings_cls))
        elif settings_cls.model_config.get("yaml_file"):
            sources.append(YamlConfigSettingsSource(settings_cls))
        return tuple(sources)

    def effective_workers(self) -> int:
        return self.pipeline.workers or max(1, os.cpu_count() or 1)


def _from_file(path: Path | None) -> type[Settings]:
    """``Settings`` reading ``path`` too. pydantic-settings takes a file source's path from
    the class's config, so one call's file is a one-off subclass (no shared state)."""
    if path is None:
        return Settings
    config = SettingsConfigDict(**Settings.model_config)
    if path.suffix.lower() == ".toml":
        config["toml_file"] = path
    else:
        config["yaml_file"] = path
    return type("Settings", (Settings,), {"model_config": config, "__module__": __name__})


#: ROOMPOSE_* variables read by the process, not settings: the search kernel's switch.
PROCESS_ENV = frozenset({KERNELS_ENV})


def _unknown_env_keys() -> list[str]:
    """ROOMPOSE_* variables that name no top-level field (pydantic ignores those silently)."""
    fields = {name.upper() for name in Settings.model_fields}
    bad = []
    for key in os.environ:
        up = key.upper()
        if up.startswith("ROOMPOSE_") and up not in PROCESS_ENV:
            top = up[len("ROOMPOSE_") :].split("__", 1)[0]
            if top not in fields:
                bad.append(key)
    return sorted(bad)


def _format_error(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        if err["type"] == "extra_forbidden":
            parts.append(f"{loc}: unknown key")
        else:
            parts.append(f"{loc}: {err['msg']}")
    return "; ".join(parts)


def load_settings(config: str | Path | None = None, **overrides: Any) -> Settings:
    """Settings from ``config`` (YAML or TOML) plus env vars; raises :class:`ConfigError`."""
    path = Path(config) if config is not None else None
    if path is not None:
        if not path.is_file():
            raise ConfigError(f"config file {path} does not exist")
        if path.suffix.lower() not in (".yaml", ".yml", ".toml"):
            raise ConfigError(f"config file {path} must end in .yaml, .yml or .toml")
    bad = _unknown_env_keys()
    if bad:
        raise ConfigError(f"{bad[0]}: unknown setting")
    try:
        loaded = _from_file(path)(**overrides)
    except ValidationError as exc:
        raise ConfigError(f"invalid settings: {_format_error(exc)}") from None
    except (ValueError, OSError, yaml.YAMLError) as exc:  # YAML / TOML syntax errors
        raise ConfigError(f"cannot read {path}: {exc}") from None
    if type(loaded) is Settings:
        return loaded
    # validated already: hand out a plain Settings (picklable, the same type for every caller)
    return Settings.model_construct(
        _fields_set=loaded.model_fields_set,
        **{name: getattr(loaded, name) for name in Settings.model_fields},
    )


__all__ = [
    "DEFAULT_DB_URL",
    "AuthSettings",
    "ClusterSettings",
    "DatabaseSettings",
    "HttpSettings",
    "LocalizerSettings",
    "MountingSettings",
    "PipelineSettings",
    "SensorSettings",
    "SessionSettings",
    "Settings",
    "load_settings",
]
