"""Settings: file (YAML / TOML) + ROOMPOSE_* env, unknown keys named, every field described."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
from pydantic import BaseModel
from tests.helpers.service import env

from roompose.commands.serve import resolve_settings
from roompose.errors import ConfigError
from roompose.settings import DEFAULT_DB_URL, Settings, load_settings

YAML = """
http: {host: 127.0.0.1, port: 8351}
database: {url: "postgresql+asyncpg://u@db/roompose"}
mqtt: {url: "mqtt://127.0.0.1:1883"}
auth: {tokens: {"s3cret": operator, "look": viewer}}
sensors:
  - id: fl-07
    host: 10.0.0.7
    port: 2111
    dialect: B
    room: hall-a
    vda5050: {manufacturer: Acme, serial_number: FL-07}
    mounting: {x: 0.4, y: 0.0, theta: 3.14159}
emulate: false
"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_match_the_design() -> None:
    s = load_settings()
    assert (s.http.host, s.http.port) == ("127.0.0.1", 8350)
    assert s.database.url == DEFAULT_DB_URL == "sqlite+aiosqlite:///data/roompose.db"
    assert s.mqtt is None and s.auth.tokens == {} and s.sensors == [] and s.emulate is False
    assert s.http.cors_origins == []


def test_yaml_file_and_env_override(tmp_path: Path) -> None:
    path = _write(tmp_path, "c.yaml", YAML)
    s = load_settings(path)
    assert s.http.port == 8351 and s.database.url.startswith("postgresql+asyncpg://")
    fl = s.sensors[0]
    assert (fl.id, fl.dialect, fl.room, fl.mounting.x) == ("fl-07", "B", "hall-a", 0.4)
    assert fl.vda5050 is not None and fl.vda5050.serial_number == "FL-07"
    assert s.mqtt is not None and s.mqtt.port == 1883
    assert s.auth.tokens["s3cret"] == "operator"
    with env(ROOMPOSE_HTTP__PORT="9001", ROOMPOSE_PIPELINE__WORKERS="1"):
        s2 = load_settings(path)
    assert s2.http.port == 9001 and s2.pipeline.workers == 1 and s2.sensors[0].id == "fl-07"


def test_toml_file(tmp_path: Path) -> None:
    path = _write(
        tmp_path, "c.toml",
        'emulate = true\n[http]\nport = 8400\n[[sensors]]\nid = "a"\nhost = "10.1.1.1"\n',
    )
    s = load_settings(path)
    assert s.emulate and s.http.port == 8400 and s.sensors[0].host == "10.1.1.1"


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("http: {prot: 1}\n", "http.prot"),
        ("colour: red\n", "colour"),
        ("sensors: [{id: a, host: h, dialekt: A}]\n", "sensors.0.dialekt"),
        ("sensors: [{id: a, host: h, dialect: C}]\n", "sensors.0.dialect"),
        ("sensors: [{id: a, host: h}, {id: a, host: g}]\n", "duplicate sensor id"),
        ("database: {url: 'mysql://x'}\n", "database.url"),
        ("auth: {tokens: {x: admin}}\n", "auth.tokens.x"),
        ("mqtt: {url: 'http://x'}\n", "mqtt.url"),
    ],
)
def test_bad_files_name_the_key(tmp_path: Path, text: str, named: str) -> None:
    with pytest.raises(ConfigError, match=named.replace(".", r"\.")):
        load_settings(_write(tmp_path, "bad.yaml", text))


def test_bad_env_and_paths(tmp_path: Path) -> None:
    with env(ROOMPOSE_HTTP__PROT="1"), pytest.raises(ConfigError, match=r"http\.prot"):
        load_settings()
    with env(ROOMPOSE_COLOUR="red"), pytest.raises(ConfigError, match="ROOMPOSE_COLOUR"):
        load_settings()
    # The search kernel's switch is the process's, not a setting: no error for it.
    with env(ROOMPOSE_KERNELS="numpy"):
        load_settings()
    with pytest.raises(ConfigError, match="does not exist"):
        load_settings(tmp_path / "missing.yaml")
    with pytest.raises(ConfigError, match="must end in"):
        load_settings(_write(tmp_path, "c.json", "{}"))
    with pytest.raises(ConfigError, match="cannot read"):
        load_settings(_write(tmp_path, "broken.yaml", "http: [unclosed\n"))


def test_every_field_is_described() -> None:
    missing: list[str] = []

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, f in model.model_fields.items():
            if not f.description:
                missing.append(prefix + name)
            ann = f.annotation
            for cand in getattr(ann, "__args__", (ann,)):
                inner = getattr(cand, "__args__", (cand,))
                for t in (cand, *inner):
                    if isinstance(t, type) and issubclass(t, BaseModel):
                        walk(t, f"{prefix}{name}.")

    walk(Settings, "")
    assert missing == []


def test_serve_without_config_is_the_emulated_demo(tmp_path: Path) -> None:
    s = resolve_settings(None)
    assert s.emulate and not s.sensors and s.http.port == 8350
    with env(ROOMPOSE_EMULATE="false"):
        assert resolve_settings(None).emulate is False
    cfg = _write(tmp_path, "c.yaml", "http: {port: 8360}\n")
    assert resolve_settings(str(cfg)).emulate is False
    assert resolve_settings(None, port=9999).http.port == 9999


LOCALIZER_YAML = """
localizer:
  method: default
  options: {min_returns: 30, tracking: {joint_twist_sigma: [0.5, 0.5, 0.5]}}
session: {request_timeout_s: 4.5, backoff_cap_s: 30}
sensors:
  - {id: a, host: 10.0.0.7}
  - {id: b, host: 10.0.0.8, session: {request_timeout_s: 1.5}}
"""


def test_localizer_and_session_blocks_reach_the_workers_and_clients(tmp_path: Path) -> None:
    from roompose.runtime import workers
    from roompose.runtime.service import sensor_client_factory
    from roompose.sim import builtin_doc

    s = load_settings(_write(tmp_path, "loc.yaml", LOCALIZER_YAML))
    assert type(s) is Settings and pickle.loads(pickle.dumps(s)) == s  # a plain, shippable value
    assert s.localizer.options["min_returns"] == 30
    a, b = s.sensors
    assert s.session_of(a).request_timeout_s == 4.5 and s.session_of(a).backoff_cap_s == 30
    assert s.session_of(b).request_timeout_s == 1.5 and s.session_of(b).backoff_cap_s == 10
    client = sensor_client_factory(a.model_copy(update={"session": s.session_of(a)}), print)
    cfg = client.config  # type: ignore[attr-defined]
    assert cfg.request_timeout == 4.5 and cfg.backoff_cap == 30
    # the worker builds its localizers with the options (in this process: the worker's calls)
    workers.w_init(s.localizer.method, s.localizer.options)
    try:
        assert workers.handle(workers.LoadRoom("a", "c0", builtin_doc("paper")))
        opts = workers._SLOTS["a"].localizer.options
        assert opts.sensor.min_returns == 30 and opts.tracking.joint_twist_sigma == (0.5, 0.5, 0.5)
    finally:
        workers.handle(workers.Unload("a"))
        workers._PROTOTYPES.clear()
        workers.w_init("default")
    # another file read after it shares nothing with it (no module-level file path any more)
    assert load_settings(_write(tmp_path, "plain.yaml", "emulate: true\n")).localizer.options == {}


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("localizer: {options: {min_retruns: 30}}\n", "min_retruns"),
        ("localizer: {options: {tracking: {nope: 1}}}\n", "tracking.nope"),
        ("localizer: {method: sgd, options: {samplez: 10}}\n", "samplez"),
        ("localizer: {options: {mount: [0, 0, 0]}}\n", "sensors[].mounting"),
        ("localizer: {metod: sgd}\n", "localizer.metod"),
        ("session: {request_timeout: 2}\n", "session.request_timeout"),
    ],
)
def test_bad_localizer_and_session_keys_fail_at_start(tmp_path: Path, text: str, named: str) -> None:
    with pytest.raises(ConfigError, match=named.replace("[", r"\[").replace("]", r"\]")):
        load_settings(_write(tmp_path, "bad.yaml", text))


def test_every_session_setting_reaches_the_sensor_client() -> None:
    """``sensor_config`` is the one mapping from a sensor's settings (its own ``session``
    block, or the defaults) to the NAV-350 client's, used by a single instance and by every
    instance of a cluster. The cluster used to build the client's config from host, port and
    dialect alone, so a sensor's timeouts and pacing were silently the defaults there."""
    from roompose.cluster import node
    from roompose.runtime.sensor import SensorConfig
    from roompose.runtime.service import sensor_config
    from roompose.settings import SensorSettings, SessionSettings

    ss = SessionSettings(
        request_timeout_s=0.7, mode_change_timeout_s=4.0, connect_timeout_s=0.9,
        probe_timeout_s=0.3, backoff_base_s=0.2, backoff_cap_s=3.0, standby_timeout_s=0.4,
        speed_interval_s=0.5, remission=True,
    )
    cfg = sensor_config(SensorSettings(id="fl7", host="10.0.0.7", port=2112, dialect="B",
                                       use_device_pose=False, session=ss))
    assert cfg == SensorConfig(
        host="10.0.0.7", port=2112, dialect="B", use_device_pose=False, name="fl7",
        request_timeout=0.7, mode_change_timeout=4.0, connect_timeout=0.9, probe_timeout=0.3,
        backoff_base=0.2, backoff_cap=3.0, standby_timeout=0.4, speed_interval_s=0.5,
        remission=True,
        deliver_telegrams=True,  # the service's workers decode the answers
    )
    default = sensor_config(SensorSettings(id="fl8", host="10.0.0.8"))
    assert default == SensorConfig(host="10.0.0.8", name="fl8", deliver_telegrams=True)
    assert default.remission is False
    assert node.sensor_config is sensor_config  # the cluster builds its sessions with it
