"""Real ``roompose serve`` processes sharing one PostgreSQL database, and the emulators their
sensors poll (in the test's own event loop, so their session logs are read directly)."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import yaml

#: The defaults (cluster settings): a 3 s lease renewed every 0.5 s, fenced 0.75 s early.
LEASE_S = 3.0
RENEW_S = 0.5
MARGIN_S = 0.75


SERVICE_DIR = Path(__file__).resolve().parents[2] / "service"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Instance:
    name: str
    port: int
    proc: subprocess.Popen[bytes]
    log: Path
    stopped: bool = False
    killed: bool = False

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"


@dataclass
class Cluster:
    db_url: str
    sensors: list[dict[str, Any]]
    workdir: Path
    instances: dict[str, Instance] = field(default_factory=dict)

    def start(self, name: str) -> Instance:
        port = free_port()
        cfg = {
            "http": {"host": "127.0.0.1", "port": port},
            "database": {"url": self.db_url},
            "pipeline": {"workers": 1},
            "cluster": {"instance_id": name, "lease_s": LEASE_S, "renew_every_s": RENEW_S,
                        "fence_margin_s": MARGIN_S},
            "sensors": self.sensors,
        }
        path = self.workdir / f"{name}.yaml"
        path.write_text(yaml.safe_dump(cfg))
        log = self.workdir / f"{name}.log"
        env = {k: v for k, v in os.environ.items() if not k.startswith("ROOMPOSE_")}
        # This checkout's code, whatever the working directory (the subprocess runs in tmp).
        env["PYTHONPATH"] = os.pathsep.join(
            [str(SERVICE_DIR), *filter(None, [os.environ.get("PYTHONPATH")])]
        )
        with log.open("wb") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "roompose.cli", "serve", "--config", str(path)],
                cwd=self.workdir, env=env, stdout=out, stderr=subprocess.STDOUT,
            )
        inst = Instance(name, port, proc, log)
        self.instances[name] = inst
        return inst

    def check_alive(self) -> None:
        """Fail at once, with the logs, when an instance not killed on purpose has exited."""
        for inst in self.instances.values():
            if not inst.killed and inst.proc.poll() is not None:
                raise AssertionError(f"instance {inst.name} exited\n" + dump_logs(self))

    def live(self) -> list[Instance]:
        return [i for i in self.instances.values() if i.proc.poll() is None and not i.stopped]

    def kill(self, name: str) -> None:
        inst = self.instances[name]
        inst.killed = True
        inst.proc.send_signal(signal.SIGKILL)
        inst.proc.wait(10)

    def stop(self, name: str) -> None:
        self.instances[name].proc.send_signal(signal.SIGSTOP)
        self.instances[name].stopped = True

    def cont(self, name: str) -> None:
        self.instances[name].proc.send_signal(signal.SIGCONT)
        self.instances[name].stopped = False

    def close(self) -> None:
        for inst in self.instances.values():
            if inst.proc.poll() is None:
                inst.proc.send_signal(signal.SIGCONT)
                inst.proc.send_signal(signal.SIGTERM)
        for inst in self.instances.values():
            try:
                inst.proc.wait(15)
            except subprocess.TimeoutExpired:
                inst.proc.kill()
                inst.proc.wait()


async def get_json(client: httpx.AsyncClient, url: str) -> Any:
    r = await client.get(url, timeout=5)
    r.raise_for_status()
    return r.json()


async def owners(client: httpx.AsyncClient, inst: Instance) -> dict[str, str | None]:
    """sensor → owner as ``inst`` reports it."""
    rows = await get_json(client, f"{inst.url}/api/v1/sensors")
    return {r["id"]: r.get("owner") for r in rows}


def overlaps(spans: Sequence[Any]) -> list[tuple[int, int]]:
    """Pairs of sessions of one device whose request intervals overlap (pure)."""
    talk = sorted(
        (s.first_request, s.last_request, s.index) for s in spans if s.first_request is not None
    )
    out = []
    for (_a0, a1, ai), (b0, _b1, bi) in itertools.pairwise(talk):
        if b0 <= a1:
            out.append((ai, bi))
    return out


@contextlib.asynccontextmanager
async def emulators(n: int) -> AsyncIterator[list[Any]]:
    """``n`` emulated NAV-350s on their own ports, all driving the same loop in step.

    Each device is a full emulator with its own sessions, mode and session log; only the
    simulated frames (and their encoding) are computed once for all, so twelve devices cost
    the test machine what one does and the instances under test get their 8 Hz.
    """
    from roompose.runtime.emulator import NavEmulator
    from roompose.sim import DriveTrajectory, builtin_room

    room = builtin_room("paper")
    # Slow: on a loaded machine the instances may localize at 2 Hz, and tracking without
    # odometry needs the vehicle to move little between two frames.
    traj = DriveTrajectory.through_room(room, speed=0.25, yaw_rate=0.25, seed=1)
    leader = NavEmulator(room, traj, seed=1)

    class Follower(NavEmulator):
        def _answer_bytes(self, k: int, command: str, wait: int, mask: int,
                          dialect: Any) -> bytes:
            leader.state.scan_format = self.state.scan_format
            leader.state.pose_format = self.state.pose_format
            leader.state.landmark_format = self.state.landmark_format
            return leader._answer_bytes(k, command, wait, mask, dialect)

    emus: list[Any] = []
    try:
        await leader.start("127.0.0.1", 0)
        for _ in range(n):
            emu = Follower(room, traj, seed=1)
            await emu.start("127.0.0.1", 0)
            emu._t0 = leader._t0  # the same frame index at the same instant
            emus.append(emu)
        yield emus
    finally:
        for emu in [*emus, leader]:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(emu.stop(), 5)


async def seed_room(db_url: str) -> None:
    from roompose.sim import builtin_doc
    from roompose.store import RoomStore

    store = RoomStore(db_url)
    await store.open()
    try:
        await store.ensure_room(builtin_doc("paper"), room_id="paper", source="builtin")
    finally:
        await store.close()


def stamp_s(msg: dict[str, Any]) -> float:
    from datetime import datetime

    return datetime.fromisoformat(msg["stamp"].replace("Z", "+00:00")).timestamp()


def now() -> float:
    return time.time()


def dump_logs(cluster: Cluster) -> str:
    return "\n".join(
        f"--- {i.name}\n" + i.log.read_text(errors="replace")[-3000:]
        for i in cluster.instances.values()
    )


