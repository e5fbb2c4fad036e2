"""A private mosquitto broker for the MQTT tests, and a bridge process for the hard-kill test.

``Broker`` starts ``mosquitto`` on a free loopback port with a tiny config of its own (never the
system broker), can be killed and restarted on the same port mid-test, and is killed at
teardown. Run this file as a script to start a bridge in a subprocess (see ``bridge_main``).
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest


def mosquitto_binary() -> str:
    found = shutil.which("mosquitto")
    if found:
        return found
    for cand in ("/usr/sbin/mosquitto", "/usr/local/sbin/mosquitto"):
        if os.access(cand, os.X_OK):
            return cand
    pytest.fail(
        "mosquitto is not installed (looked on PATH and in /usr/sbin); the MQTT tests need a "
        "real broker: apt-get install mosquitto (.ci/run does this)"
    )


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Broker:
    """A mosquitto process on ``127.0.0.1:port``; ``users`` turns on a password file."""

    def __init__(self, workdir: Path, users: dict[str, str] | None = None) -> None:
        self.workdir = workdir
        self.port = _free_port()
        self.binary = mosquitto_binary()
        self.proc: subprocess.Popen[bytes] | None = None
        self.conf = workdir / "mosquitto.conf"
        lines = [f"listener {self.port} 127.0.0.1", "persistence false", "log_dest stderr"]
        if os.geteuid() == 0:
            # Started as root, mosquitto would switch to its own user, which cannot read
            # files in pytest's private temp dir.
            lines.append("user root")
        if users:
            pwfile = workdir / "passwd"
            pwfile.write_text("")
            for user, pw in users.items():
                passwd = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"
                subprocess.run([passwd, "-b", str(pwfile), user, pw], check=True)
            lines += ["allow_anonymous false", f"password_file {pwfile}"]
        else:
            lines.append("allow_anonymous true")
        self.conf.write_text("\n".join(lines) + "\n")
        self.log = workdir / "mosquitto.log"

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self, timeout: float = 5.0) -> None:
        assert self.proc is None or self.proc.poll() is not None
        logf = self.log.open("ab")
        self.proc = subprocess.Popen(
            [self.binary, "-c", str(self.conf)], stdout=logf, stderr=logf, stdin=subprocess.DEVNULL
        )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                pytest.fail(f"mosquitto exited at start:\n{self.log.read_text()[-2000:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.02)
        pytest.fail(f"mosquitto did not listen on {self.port}:\n{self.log.read_text()[-2000:]}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)

    def restart(self) -> None:
        self.kill()
        self.start()


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    b = Broker(tmp_path)
    b.start()
    try:
        yield b
    finally:
        b.kill()


@pytest.fixture
def auth_broker(tmp_path: Path) -> Iterator[Broker]:
    b = Broker(tmp_path, users={"agv": "right-password"})
    b.start()
    try:
        yield b
    finally:
        b.kill()


class Collector:
    """A separate subscriber client that records (monotonic time, topic, payload, retain)."""

    def __init__(self, port: int, topics: list[str]) -> None:
        self.port = port
        self.topics = topics
        self.messages: list[tuple[float, str, bytes, bool]] = []
        self._task: asyncio.Task[None] | None = None
        self._ready = asyncio.Event()

    async def _run(self) -> None:
        import aiomqtt

        while True:
            try:
                async with aiomqtt.Client("127.0.0.1", self.port, timeout=3) as c:
                    for t in self.topics:
                        await c.subscribe(t, qos=1)
                    self._ready.set()
                    async for m in c.messages:
                        payload = (
                            m.payload if isinstance(m.payload, bytes) else str(m.payload).encode()
                        )
                        self.messages.append((time.monotonic(), str(m.topic), payload, m.retain))
            except aiomqtt.MqttError:
                await asyncio.sleep(0.1)

    async def __aenter__(self) -> Collector:
        self._task = asyncio.create_task(self._run())
        await asyncio.wait_for(self._ready.wait(), 10)
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self._task is not None
        self._task.cancel()
        await asyncio.gather(self._task, return_exceptions=True)

    def on(self, topic: str) -> list[tuple[float, bytes]]:
        return [(t, p) for t, tp, p, _ in self.messages if tp == topic]

    def json_on(self, topic: str) -> list[dict[str, Any]]:
        return [json.loads(p) for _, p in self.on(topic)]

    async def wait_for(self, pred: Any, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline:
                raise AssertionError("timed out waiting for MQTT messages")
            await asyncio.sleep(0.02)


async def retained(port: int, topic: str, timeout: float = 3.0) -> bytes | None:
    """The retained message on ``topic`` (None if there is none)."""
    import aiomqtt

    async with aiomqtt.Client("127.0.0.1", port, timeout=3) as c:
        await c.subscribe(topic, qos=1)
        try:
            async with asyncio.timeout(timeout):
                async for m in c.messages:
                    if m.retain:
                        return (
                            m.payload if isinstance(m.payload, bytes) else str(m.payload).encode()
                        )
        except TimeoutError:
            return None
    return None


async def wait_retained(port: int, topic: str, want: bytes, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    got: bytes | None = None
    while time.monotonic() < deadline:
        got = await retained(port, topic, timeout=0.5)
        if got == want:
            return
        await asyncio.sleep(0.1)
    raise AssertionError(f"retained {topic} is {got!r}, want {want!r}")


def spawn_bridge(url: str, sensors: dict[str, str]) -> subprocess.Popen[bytes]:
    """Start ``bridge_main`` in a subprocess (sensor id → serial; synthetic poses at 8 Hz)."""
    spec = ",".join(f"{s}:{n}" for s, n in sensors.items())
    return subprocess.Popen(
        [sys.executable, __file__, url, spec],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def hard_kill(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=5)


async def bridge_main(url: str, spec: str) -> None:
    """A bridge on a real PoseBus fed with synthetic tracking poses at 8 Hz."""
    from roompose.core.types import Pose2D, PoseEstimate
    from roompose.mqtt.bridge import MqttBridge
    from roompose.mqtt.config import MqttSettings, Vda5050Identity
    from roompose.posemsg import pose_message
    from roompose.runtime.bus import PoseBus

    sensors = dict(item.split(":", 1) for item in spec.split(","))
    bus = PoseBus()
    bridge = MqttBridge(
        MqttSettings(url=url, keepalive=5),
        bus,
        {s: Vda5050Identity(manufacturer="Acme", serial_number=n) for s, n in sensors.items()},
    )
    task = asyncio.create_task(bridge.run())
    seq = 0
    while True:
        est = PoseEstimate(Pose2D(1.0, 2.0, 0.5), None, "tracking", quality=0.9, stamp_ms=seq)
        for sensor in sensors:
            bus.publish(pose_message(est, sensor=sensor, seq=seq, stamp=time.time(), room_id="r@1"))
        seq += 1
        await asyncio.sleep(0.125)
        if task.done():
            raise SystemExit(f"bridge ended: {task!r}")


if __name__ == "__main__":
    asyncio.run(bridge_main(sys.argv[1], sys.argv[2]))
