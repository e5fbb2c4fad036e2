"""Worker processes must not outlive a service that is killed hard (SIGKILL)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from tests.conftest import free_port
from tests.helpers.procs import process_alive


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # The command may contain spaces; the ppid is the second field after the ')'.
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            out.add(int(entry.name))
    return out


def test_workers_die_when_the_service_is_killed(tmp_path: Path) -> None:
    port = free_port()
    env = dict(os.environ)
    env.update(
        ROOMPOSE_HTTP__PORT=str(port),
        ROOMPOSE_DATABASE__URL=f"sqlite+aiosqlite:///{tmp_path / 'db.sqlite'}",
        ROOMPOSE_PIPELINE__WORKERS="2",
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "roompose.cli", "serve"],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        workers: set[int] = set()
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/v1/poses", timeout=2) as r:
                    if r.status == 200 and r.read() not in (b"[]", b""):
                        workers = _children(proc.pid)
                        if len(workers) >= 2:
                            break
            except OSError:
                pass
            time.sleep(0.5)
        assert len(workers) >= 2, "the service never produced poses with its worker processes"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(process_alive(p) for p in workers):
            time.sleep(0.2)
        left = [p for p in workers if process_alive(p)]
        assert not left, f"worker processes outlived the killed service: {left}"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
