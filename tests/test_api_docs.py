"""``/docs`` works without internet: Swagger UI's assets come from the service itself."""

from __future__ import annotations

import re
from pathlib import Path

import httpx
from tests.helpers.service import running_server, sqlite_url

from roompose.settings import Settings


async def test_swagger_ui_is_served_from_local_assets(tmp_path: Path) -> None:
    settings = Settings(database={"url": sqlite_url(tmp_path)}, pipeline={"workers": 1})
    async with running_server(settings) as (url, _app), httpx.AsyncClient(
        base_url=url, timeout=30
    ) as c:
        page = await c.get("/docs")
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        refs = re.findall(r'(?:src|href)="([^"]+)"', page.text)
        assert refs, page.text
        # Before: https://cdn.jsdelivr.net/... — blank on a network without internet.
        assert not [r for r in refs if "//" in r], refs
        assert "/openapi.json" in page.text
        for ref in refs:
            asset = await c.get(ref)
            assert asset.status_code == 200, ref
        js = await c.get("/docs/assets/swagger-ui-bundle.js")
        assert "javascript" in js.headers["content-type"] and len(js.content) > 100_000
        assert "SwaggerUIBundle" in js.text
        assert (await c.get("/openapi.json")).json()["info"]["title"] == "roompose"
