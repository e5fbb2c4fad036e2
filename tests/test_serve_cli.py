"""``roompose serve`` and ``roompose emulate`` as a user starts them: real processes, exit codes,
one-line errors and the log lines an operator reads."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

# Generous bounds: these guard against a hang, they do not time anything.
START_S = 60.0


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROOMPOSE_")}
    env["ROOMPOSE_DATABASE__URL"] = f"sqlite+aiosqlite:///{tmp_path / 'roompose.db'}"
    env.update(extra)
    return env


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "roompose.cli", *args]


def _error_lines(stderr: str) -> list[str]:
    """stderr without the logging lines (timestamped) of a normal start."""
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln[:4].isdigit()]


@pytest.fixture
def taken_port() -> Iterator[int]:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:
        yield s.getsockname()[1]
    finally:
        s.close()


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port: int = s.getsockname()[1]
    s.close()
    return port


def test_serve_on_a_taken_port_exits_1_at_once_with_one_line(tmp_path: Path, taken_port: int) -> None:
    # Before: uvicorn logged "address already in use" and the process hung for good.
    r = subprocess.run(_cli("serve", "--port", str(taken_port)), cwd=tmp_path, env=_env(tmp_path),
                       capture_output=True, text=True, timeout=START_S)
    assert r.returncode == 1
    lines = _error_lines(r.stderr)
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("roompose serve: cannot listen on 127.0.0.1:")
    assert "in use" in lines[0]
    assert "Traceback" not in r.stderr


def test_serve_with_an_unreachable_database_exits_1_with_one_line(tmp_path: Path) -> None:
    # Before: a 149-line exception-group traceback and uvicorn's exit code 3.
    url = f"postgresql+asyncpg://roompose:secret@127.0.0.1:{_closed_port()}/roompose"
    r = subprocess.run(_cli("serve", "--port", "0"), cwd=tmp_path,
                       env=_env(tmp_path, ROOMPOSE_DATABASE__URL=url),
                       capture_output=True, text=True, timeout=START_S)
    assert r.returncode == 1
    lines = _error_lines(r.stderr)
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("roompose serve: database postgresql+asyncpg://roompose:***@")
    assert "secret" not in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize("flag", ["--port", "--port-b"])
def test_emulate_with_an_impossible_port_exits_2_with_one_line(tmp_path: Path, flag: str) -> None:
    r = subprocess.run(_cli("emulate", flag, "80000", "--seconds", "1"), cwd=tmp_path,
                       env=_env(tmp_path), capture_output=True, text=True, timeout=START_S)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == f"roompose emulate: {flag} must be 0..65535, not 80000"


def test_serve_logs_the_sensor_id_and_stops_on_sigterm(tmp_path: Path) -> None:
    dead = _closed_port()
    env = _env(tmp_path, ROOMPOSE_SENSORS=f'[{{"id": "fl-07", "host": "127.0.0.1", "port": {dead}}}]')
    log = tmp_path / "serve.log"
    with log.open("w") as out:
        proc = subprocess.Popen(_cli("serve", "--port", "0"), cwd=tmp_path, env=env,
                                stdout=out, stderr=subprocess.STDOUT, text=True)
        try:
            deadline = time.monotonic() + START_S
            want = f"sensor fl-07 (127.0.0.1:{dead}): ConnectionRefusedError"
            while want not in log.read_text() and time.monotonic() < deadline:
                assert proc.poll() is None, log.read_text()
                time.sleep(0.2)
            text = log.read_text()
            assert want in text, text
            assert f"sensor 127.0.0.1:{dead}:" not in text
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=START_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    # Stopped by the signal it was sent (what systemd counts as a clean stop).
    assert rc in (0, -signal.SIGTERM), log.read_text()
    assert "Application shutdown complete" in log.read_text()
