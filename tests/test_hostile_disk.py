"""A full disk under the SQLite store (issue 13, item 8): writes that do not fit answer 503
with ``{error, detail}`` and ``Retry-After``, nothing half-written is left, poses keep coming,
and writes succeed again once there is room.

The disk is made "full" with RLIMIT_FSIZE on the server process (set from outside with
``prlimit``), which needs no root and no mount: a write past the limit fails with EFBIG, which
SQLite reports exactly as it reports ENOSPC on a full filesystem (SQLITE_FULL, "database or
disk is full"), so the store and API take the same path as on a full tmpfs.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from tests.conftest import free_port
from tests.helpers.service import box_room

SERVICE_DIR = Path(__file__).resolve().parents[1] / "service"
START_S = 60.0
#: File-size limit while "full": far below the room written next (about 1 MB of points).
FULL_BYTES = 64 * 1024


def _big_room(name: str) -> dict:
    doc = box_room(name)
    doc["points"] = [[-5.0 + i * 1e-4, -4.4, 0.004] for i in range(40_000)]
    return doc


def _room_ids(c: httpx.Client) -> list[str]:
    r = c.get("/api/v1/rooms")
    assert r.status_code == 200, r.text
    return sorted(x["id"] for x in r.json())


def _wait(pred, timeout: float = START_S) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if pred():
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    pytest.fail(f"condition not met within {timeout} s")


def test_full_disk_is_503_nothing_half_written_and_recovers(tmp_path: Path) -> None:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROOMPOSE_")}
    env["ROOMPOSE_DATABASE__URL"] = f"sqlite+aiosqlite:///{tmp_path / 'roompose.db'}"
    # This checkout's code, whatever the installed package or a relative PYTHONPATH points at.
    env["PYTHONPATH"] = str(SERVICE_DIR)
    env["ROOMPOSE_EMULATE"] = "true"
    env["ROOMPOSE_PIPELINE__WORKERS"] = "1"
    proc = subprocess.Popen(
        [sys.executable, "-m", "roompose.cli", "serve", "--port", str(port)],
        cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    # Drained all along: a full pipe would block the server's logging.
    err = bytearray()
    drain = threading.Thread(target=lambda: err.extend(proc.stderr.read()), daemon=True)  # type: ignore[union-attr]
    drain.start()
    try:
        c = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30)
        _wait(lambda: c.get("/api/v1/sensors/demo/pose").status_code == 200)
        r = c.post("/api/v1/rooms", json=box_room("before"))
        assert r.status_code == 201, r.text
        rooms_before = _room_ids(c)

        unlimited = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.prlimit(proc.pid, resource.RLIMIT_FSIZE, (FULL_BYTES, unlimited[1]))
        try:
            r = c.post("/api/v1/rooms", json=_big_room("big"))
            assert r.status_code == 503, r.text
            body = r.json()
            assert body["error"] == "unavailable" and body["detail"], body
            assert int(r.headers["Retry-After"]) > 0
            # Poses keep coming while the store cannot write.
            seq = c.get("/api/v1/sensors/demo/pose").json()["seq"]
            _wait(lambda: c.get("/api/v1/sensors/demo/pose").json()["seq"] > seq + 4, 20)
            assert c.get("/livez").status_code == 200
        finally:
            resource.prlimit(proc.pid, resource.RLIMIT_FSIZE, unlimited)
        # Nothing of the failed write is stored.
        assert _room_ids(c) == rooms_before
        assert c.get("/api/v1/rooms/big").status_code == 404
        # Space is back: the same write succeeds without a restart.
        r = c.post("/api/v1/rooms", json=_big_room("big"))
        assert r.status_code == 201, r.text
        assert r.json()["id"] == "big" and r.json()["version"] == 1
        assert len(c.get("/api/v1/rooms/big").json()["document"]["points"]) == 40_000
        _wait(lambda: c.get("/readyz").status_code == 200, 20)
        assert proc.poll() is None, "the server died"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        drain.join(10)
    assert b"Traceback" not in err, err.decode(errors="replace")[-3000:]
