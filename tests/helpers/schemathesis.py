"""Schemathesis, the real CLI, against the real service on a throw-away database."""

from __future__ import annotations

import asyncio
import os
import sys
from pathlib import Path

from tests.conftest import free_port
from tests.helpers.service import running_server, sqlite_url

from roompose.settings import Settings

#: The arguments every run shares.
COMMON = (
    "--header", "Authorization: Bearer st-operator",
    # /readyz answers 503 by design while a sensor is down.
    "--exclude-path", "/readyz",
    # One worker: with two threads, hypothesis describing its strategies hits CPython 3.11's
    # "AST constructor recursion depth mismatch" (gh-106905) now and then.
    "--max-examples", "20", "--workers", "1", "--seed", "20261213", "--generation-deterministic",
)


async def schemathesis_run(tmp_path: Path, args: tuple[str, ...], timeout_s: float) -> tuple[int, str]:
    """Run ``schemathesis run`` with ``args`` against a service of its own (one unreachable
    sensor, an operator token); its exit code and output (also kept in the test's tmp dir)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    settings = Settings(
        database={"url": sqlite_url(tmp_path)},
        sensors=[{"id": "ghost", "host": "127.0.0.1", "port": free_port()}],
        auth={"tokens": {"st-operator": "operator"}},
        pipeline={"workers": 1},
    )
    async with running_server(settings) as (url, _app):
        st = Path(sys.executable).with_name("schemathesis")
        proc = await asyncio.create_subprocess_exec(
            str(st), "run", f"{url}/openapi.json", *args, *COMMON,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
            env={**os.environ, "NO_COLOR": "1"},
            cwd=tmp_path,
        )
        out, _ = await asyncio.wait_for(proc.communicate(), timeout=timeout_s)
    text = out.decode(errors="replace")
    (tmp_path / "schemathesis.txt").write_text(text)
    assert proc.returncode is not None
    return proc.returncode, text
