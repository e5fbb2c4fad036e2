"""The committed OpenAPI file matches the app, and schemathesis holds the app to it."""

from __future__ import annotations

import asyncio
import os
import sys
from pathlib import Path

from tests.conftest import ROOT, free_port
from tests.helpers.service import running_server, sqlite_url

from roompose.api.openapi_dump import render
from roompose.settings import Settings

OPENAPI = ROOT / "openapi" / "openapi.json"


def test_committed_openapi_is_current() -> None:
    assert OPENAPI.is_file(), "openapi/openapi.json is missing: run `make openapi`"
    assert OPENAPI.read_text() == render(), "openapi/openapi.json is stale: run `make openapi`"


async def test_schemathesis_finds_no_contract_violations(tmp_path: Path) -> None:
    settings = Settings(
        database={"url": sqlite_url(tmp_path)},
        sensors=[{"id": "ghost", "host": "127.0.0.1", "port": free_port()}],
        auth={"tokens": {"st-operator": "operator"}},
        pipeline={"workers": 1},
    )
    async with running_server(settings) as (url, _app):
        st = Path(sys.executable).with_name("schemathesis")
        proc = await asyncio.create_subprocess_exec(
            str(st), "run", f"{url}/openapi.json",
            # Every check, so the documented responses (schemas, status codes, content types,
            # headers, auth) are held to, not only "no 5xx". Excluded: positive_data_acceptance
            # — a schema-valid room document can still be no room (no walls, a bow tie) and a
            # schema-valid string no room reference; the service answers those 422 by design.
            "--checks", "all", "--exclude-checks", "positive_data_acceptance",
            "--header", "Authorization: Bearer st-operator",
            # /readyz answers 503 by design while a sensor is down.
            "--exclude-path", "/readyz",
            # One worker: with two threads, hypothesis describing its strategies hits CPython
            # 3.11's "AST constructor recursion depth mismatch" (gh-106905) now and then.
            "--max-examples", "20", "--workers", "1", "--seed", "20261213",
            "--generation-deterministic", "--phases", "examples,fuzzing,stateful",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
            env={**os.environ, "NO_COLOR": "1"},
            cwd=tmp_path,
        )
        out, _ = await asyncio.wait_for(proc.communicate(), timeout=240)
    text = out.decode(errors="replace")
    assert proc.returncode == 0, text[-4000:]
    assert "Server error" not in text
