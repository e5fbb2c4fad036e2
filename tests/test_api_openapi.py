"""The committed OpenAPI file matches the app (schemathesis holds the app to it:
test_hostile_schemathesis.py)."""

from __future__ import annotations

from tests.conftest import ROOT

from roompose.api.openapi_dump import render

OPENAPI = ROOT / "openapi" / "openapi.json"


def test_committed_openapi_is_current() -> None:
    assert OPENAPI.is_file(), "openapi/openapi.json is missing: run `make openapi`"
    assert OPENAPI.read_text() == render(), "openapi/openapi.json is stale: run `make openapi`"
