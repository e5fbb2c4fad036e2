"""Deployment files checked without Docker (it does not run on the test machines): the compose
file's structure, the image's health probe run for real against a server, the systemd unit
through systemd-analyze, and the configs through roompose's own settings loader."""

from __future__ import annotations

import asyncio
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml
from tests.helpers.service import running_server, sqlite_url

from roompose.settings import Settings, load_settings

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"


def _compose() -> dict:
    return dict(yaml.safe_load((DEPLOY / "docker-compose.yml").read_text()))


def test_compose_waits_for_healthy_dependencies_restarts_and_keeps_its_data() -> None:
    doc = _compose()
    services = doc["services"]
    for name, svc in services.items():
        assert svc.get("restart") in ("unless-stopped", "always", "on-failure"), name
        for dep, cond in (svc.get("depends_on") or {}).items():
            # Before: a bare list, so roompose raced PostgreSQL and Mosquitto at start.
            assert isinstance(cond, dict) and dep in services, (name, dep)
            if cond["condition"] == "service_healthy":
                assert "test" in services[dep]["healthcheck"], dep
    assert services["roompose"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert services["roompose"]["depends_on"]["mosquitto"]["condition"] == "service_healthy"
    vols = services["postgres"]["volumes"]
    assert any(v.endswith(":/var/lib/postgresql/data") for v in vols)
    assert vols[0].split(":")[0] in doc["volumes"]


def test_compose_requires_tokens_and_publishes_on_loopback_by_default() -> None:
    svc = _compose()["services"]["roompose"]
    tokens = svc["environment"]["ROOMPOSE_AUTH__TOKENS"]
    assert re.fullmatch(r"\$\{ROOMPOSE_AUTH__TOKENS:\?.+\}", tokens), tokens
    assert svc["ports"] == ["${ROOMPOSE_PUBLISH:-127.0.0.1}:8350:8350"]


def test_compose_config_names_the_compose_sensor_and_loads() -> None:
    svc = _compose()["services"]["roompose"]
    src, dst, _mode = svc["volumes"][0].split(":")
    assert dst == svc["command"][-1]
    settings = load_settings(str(DEPLOY / src))
    services = _compose()["services"]
    # Before: the example pointed at a device and a room that exist nowhere.
    assert [s.host for s in settings.sensors] == ["emulator"] and "emulator" in services
    emulate = services["emulator"]["command"]
    assert emulate[0] == "emulate" and str(settings.sensors[0].port) == emulate[emulate.index("--port") + 1]
    assert all(s.room is None for s in settings.sensors)
    load_settings(str(DEPLOY / "config.example.yaml"))


def _healthcheck_command() -> str:
    text = (ROOT / "Dockerfile").read_text().replace("\\\n", " ")
    m = re.search(r"^HEALTHCHECK .*?CMD (.+)$", text, re.M)
    assert m, "no HEALTHCHECK"
    return m.group(1)


async def test_image_healthcheck_follows_the_configured_port(tmp_path: Path) -> None:
    cmd = _healthcheck_command()
    assert "8350/livez" not in cmd  # before: the port was hard-coded
    argv = shlex.split(cmd.split("||")[0])
    assert argv[0] == "python"
    argv[0] = sys.executable
    settings = Settings(database={"url": sqlite_url(tmp_path)}, pipeline={"workers": 1})
    async with running_server(settings) as (url, _app):
        port = url.rsplit(":", 1)[1]
        assert (await httpx.AsyncClient().get(url + "/livez")).status_code == 200
        env = {**os.environ, "ROOMPOSE_HTTP__PORT": port}
        # in a thread: the server runs in this event loop
        ok = await asyncio.to_thread(subprocess.run, argv, env=env, capture_output=True, timeout=30)
        assert ok.returncode == 0, ok.stderr
    down = subprocess.run(argv, env=env, capture_output=True, timeout=30)
    assert down.returncode != 0


def test_dockerfile_copies_what_exists() -> None:
    for line in (ROOT / "Dockerfile").read_text().splitlines():
        if line.startswith("COPY "):
            for src in line.split()[1:-1]:
                assert (ROOT / src).exists(), src


def test_systemd_unit_verifies_and_documents_its_setup(tmp_path: Path) -> None:
    unit = (DEPLOY / "roompose.service").read_text()
    # Before: no setup steps at all (user, venv, config).
    for step in ("useradd --system", "python3 -m venv /opt/roompose/.venv",
                 "/etc/roompose/config.yaml", "systemctl enable --now roompose"):
        assert step in unit, step
    assert "Restart=on-failure" in unit and "RestartPreventExitStatus=2" in unit
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed")
    # Point ExecStart at an executable that exists here; everything else as shipped.
    copy = tmp_path / "roompose.service"
    copy.write_text(unit.replace("/opt/roompose/.venv/bin/roompose", sys.executable))
    r = subprocess.run([analyze, "verify", str(copy)], capture_output=True, text=True, timeout=60)
    problems = [ln for ln in (r.stdout + r.stderr).splitlines()
                if "roompose.service" in ln and "not executable" not in ln]
    assert not problems, r.stdout + r.stderr
