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

from roompose.benchmarks.mqtt import find_mosquitto


def mosquitto_binary() -> str:
    found = find_mosquitto()
    if found:
        return found
    pytest.fail(
        "mosquitto is not installed (looked on PATH and in /usr/sbin); the MQTT tests need a "
        "real broker: apt-get install mosquitto (.ci/run does this)"
    )


def _free_port() -> int:
    # Not tests.conftest.free_port: this file also runs as a script (spawn_bridge), where the
    # tests package is not importable.
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# Throwaway TLS material for the mqtts tests only (a private test CA valid for 100 years,
# a server certificate for 127.0.0.1 / localhost, a client certificate, and an unrelated CA).
# Embedded so the tests need no openssl; never use these anywhere else.
TLS_FILES: dict[str, str] = {
    "ca.pem": """\
-----BEGIN CERTIFICATE-----
MIIBjjCCATOgAwIBAgIUIh+YVvUI7WgmD7/fYOZJiqvMpTEwCgYIKoZIzj0EAwIw
GzEZMBcGA1UEAwwQcm9vbXBvc2UgdGVzdCBDQTAgFw0yNjEyMTMwNzQxMDlaGA8y
MTI2MTExOTA3NDEwOVowGzEZMBcGA1UEAwwQcm9vbXBvc2UgdGVzdCBDQTBZMBMG
ByqGSM49AgEGCCqGSM49AwEHA0IABEPV0roA6t9b9hgkaIcf1rieUyAF8E1FoE7W
XpGHUkI2UhciPG3RtakvZ5PHYyIFwHv5IXcyKOjfTTvpmNumNWqjUzBRMB0GA1Ud
DgQWBBQ1GulCeY1BrflzSDVINeYXv/s5cDAfBgNVHSMEGDAWgBQ1GulCeY1Brflz
SDVINeYXv/s5cDAPBgNVHRMBAf8EBTADAQH/MAoGCCqGSM49BAMCA0kAMEYCIQCU
jQdLr6yb8tNUifXA1EGfcqPdEUcK0eGm15mhMuXl4wIhAPp8AiltMKMbJqnMcXUZ
pUMHUAwhnTM+Ap3CaNYv86vo
-----END CERTIFICATE-----
""",
    "server.pem": """\
-----BEGIN CERTIFICATE-----
MIIBwTCCAWagAwIBAgIUSpg8+T/WXeAjW7Y8zBJc0Oxm/L8wCgYIKoZIzj0EAwIw
GzEZMBcGA1UEAwwQcm9vbXBvc2UgdGVzdCBDQTAgFw0yNjEyMTMwNzQxMDlaGA8y
MTI2MTExOTA3NDEwOVowFDESMBAGA1UEAwwJbG9jYWxob3N0MFkwEwYHKoZIzj0C
AQYIKoZIzj0DAQcDQgAE82wJKfY2hWdjAjX/BWilC4QmKV1WBdFzLjY7B+cR4efk
/1Lyo2RHAUZvRA7hfAh49Q/Jb827vrVXbmnMwAATS6OBjDCBiTAaBgNVHREEEzAR
hwR/AAABgglsb2NhbGhvc3QwCQYDVR0TBAIwADALBgNVHQ8EBAMCB4AwEwYDVR0l
BAwwCgYIKwYBBQUHAwEwHQYDVR0OBBYEFBZwNuAV08G8S9eeJybsjuXPDRXeMB8G
A1UdIwQYMBaAFDUa6UJ5jUGt+XNINUg15he/+zlwMAoGCCqGSM49BAMCA0kAMEYC
IQD4LtcitLa/ExbmoB1cUVHZC4Dgu6LkEpevgKVTG6460wIhAO0w1/xMif1st4lg
qfr08Nr0+UcfiNdcvAEJ26UKn7QU
-----END CERTIFICATE-----
""",
    "server.key": """\
-----BEGIN PRIVATE KEY-----
MIGHAgEAMBMGByqGSM49AgEGCCqGSM49AwEHBG0wawIBAQQg6Gj9Chn5jZ3LObab
bf7rwRKvTrJAfADmlfBCVw7PDaGhRANCAATzbAkp9jaFZ2MCNf8FaKULhCYpXVYF
0XMuNjsH5xHh5+T/UvKjZEcBRm9EDuF8CHj1D8lvzbu+tVduaczAABNL
-----END PRIVATE KEY-----
""",
    "client.pem": """\
-----BEGIN CERTIFICATE-----
MIIBrTCCAVOgAwIBAgIUSpg8+T/WXeAjW7Y8zBJc0Oxm/MAwCgYIKoZIzj0EAwIw
GzEZMBcGA1UEAwwQcm9vbXBvc2UgdGVzdCBDQTAgFw0yNjEyMTMwNzQxMDlaGA8y
MTI2MTExOTA3NDEwOVowHzEdMBsGA1UEAwwUcm9vbXBvc2UtdGVzdC1jbGllbnQw
WTATBgcqhkjOPQIBBggqhkjOPQMBBwNCAAT+UC1pM8MBPPZ1Yr8/WCOVlVCOTnO3
/wG4Ti5Bbp5kxj9w/g/1eO4vfmbGZb37zSLpYr1NA7HHdoAYQkCHGC97o28wbTAJ
BgNVHRMEAjAAMAsGA1UdDwQEAwIHgDATBgNVHSUEDDAKBggrBgEFBQcDAjAdBgNV
HQ4EFgQUlP6Q31IAcHYIIWz/VDjPZl7cuzkwHwYDVR0jBBgwFoAUNRrpQnmNQa35
c0g1SDXmF7/7OXAwCgYIKoZIzj0EAwIDSAAwRQIgBSfjT9O7nNvhxTxeoHxKyYY4
ebO1kJ4M60WhhrbL0hsCIQDwkYFfdplLuR7bEv/NDj0bGl3KCha352wFOBdutq9C
Ig==
-----END CERTIFICATE-----
""",
    "client.key": """\
-----BEGIN PRIVATE KEY-----
MIGHAgEAMBMGByqGSM49AgEGCCqGSM49AwEHBG0wawIBAQQgv2hKuh00HO4ABYkn
KzZOaIm59L1tx80QQNWY+xafH6ChRANCAAT+UC1pM8MBPPZ1Yr8/WCOVlVCOTnO3
/wG4Ti5Bbp5kxj9w/g/1eO4vfmbGZb37zSLpYr1NA7HHdoAYQkCHGC97
-----END PRIVATE KEY-----
""",
    "other_ca.pem": """\
-----BEGIN CERTIFICATE-----
MIIBgTCCASegAwIBAgIUJ5/gPANT611c18wez5KIyt634vgwCgYIKoZIzj0EAwIw
FTETMBEGA1UEAwwKYW5vdGhlciBDQTAgFw0yNjEyMTMwNzQxMDlaGA8yMTI2MTEx
OTA3NDEwOVowFTETMBEGA1UEAwwKYW5vdGhlciBDQTBZMBMGByqGSM49AgEGCCqG
SM49AwEHA0IABPD79afxpLqiNOPNytRz4VsbT2k8S1skwl+u7TCBMSP4s61jmKFf
xzqOx4MJY4grxSCeoWUf/WN1yT22ea57d7qjUzBRMB0GA1UdDgQWBBRl+ybQKHRp
5oMbazix/REp17iGODAfBgNVHSMEGDAWgBRl+ybQKHRp5oMbazix/REp17iGODAP
BgNVHRMBAf8EBTADAQH/MAoGCCqGSM49BAMCA0gAMEUCIQCM4kKGuMyGcN7frL58
t4/daHZV633jk5G6pha1TtvVeAIgRDa3B4ZuQ6WEmAF6bwgAqx+P5Ijcc4aKS/nA
fS2s16M=
-----END CERTIFICATE-----
""",
}


def write_tls_files(workdir: Path) -> dict[str, Path]:
    out = {}
    for name, text in TLS_FILES.items():
        p = workdir / name
        p.write_text(text)
        p.chmod(0o600)
        out[name] = p
    return out


class Broker:
    """A mosquitto process on ``127.0.0.1:port``; ``users`` turns on a password file."""

    def __init__(
        self, workdir: Path, users: dict[str, str] | None = None, tls: bool = False
    ) -> None:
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
        self.tls_files: dict[str, Path] = {}
        if tls:
            # mutual TLS: the broker verifies the client certificate against the test CA
            self.tls_files = write_tls_files(workdir)
            lines += [
                f"cafile {self.tls_files['ca.pem']}",
                f"certfile {self.tls_files['server.pem']}",
                f"keyfile {self.tls_files['server.key']}",
                "require_certificate true",
            ]
        self.tls = tls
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
        return f"{'mqtts' if self.tls else 'mqtt'}://127.0.0.1:{self.port}"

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
def tls_broker(tmp_path: Path) -> Iterator[Broker]:
    b = Broker(tmp_path, tls=True)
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
    from roompose.poses import PoseBus, pose_message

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
