"""Slow-header connections are closed (issue 13, item 10): ``roompose serve`` in its own
process, 200 clients that never finish their request headers, and a normal client that is
served meanwhile."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[1]
#: The deadline the test configures, and how long the held connections get to be closed.
#: Generous on a loaded 2-core machine: before the fix they were held for as long as the
#: client liked (1000 for 30 s in the issue's run).
HEADER_TIMEOUT_S = 1.0
CLOSED_WITHIN_S = 8.0


def test_slow_header_connections_are_closed(tmp_path) -> None:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROOMPOSE_")}
    env.update(
        PYTHONPATH=str(ROOT / "service"),
        ROOMPOSE_DATABASE__URL=f"sqlite+aiosqlite:///{tmp_path / 'r.db'}",
        ROOMPOSE_PIPELINE__WORKERS="1",
        ROOMPOSE_EMULATE="false",
        ROOMPOSE_HTTP__HEADER_TIMEOUT_S=str(HEADER_TIMEOUT_S),
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "roompose.cli", "--log-level", "warning", "serve",
         "--port", str(port)],
        env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    held: list[socket.socket] = []
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, "the service exited"
            try:
                if httpx.get(url + "/livez", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline
            time.sleep(0.2)
        for _ in range(200):
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            s.sendall(b"GET /livez HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")  # never finished
            held.append(s)
        assert httpx.get(url + "/livez", timeout=5).status_code == 200
        t0 = time.monotonic()
        for s in held:
            s.settimeout(max(0.1, CLOSED_WITHIN_S - (time.monotonic() - t0)))
            # Returns at EOF; raises TimeoutError while the server still holds it.
            with contextlib.suppress(ConnectionResetError):
                s.recv(1024)
        assert time.monotonic() - t0 < CLOSED_WITHIN_S
        assert httpx.get(url + "/livez", timeout=5).status_code == 200
    finally:
        for s in held:
            s.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
