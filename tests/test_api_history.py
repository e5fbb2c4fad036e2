"""``GET /sensors/{id}/poses`` paging as a WMS polls it: a real server, the embedded emulated
sensor streaming, the cursor followed page by page."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest
from tests.helpers.service import running_server, sqlite_url, wait_for

from roompose.settings import Settings

HISTORY = 40
URL = "/api/v1/sensors/demo/poses"


@pytest.fixture
async def demo(tmp_path: Any) -> AsyncIterator[httpx.AsyncClient]:
    settings = Settings(
        database={"url": sqlite_url(tmp_path)},
        emulate=True,
        pipeline={"workers": 1, "history": HISTORY},
    )
    async with running_server(settings) as (url, _app), httpx.AsyncClient(
        base_url=url, timeout=30
    ) as c:
        yield c


async def _all(c: httpx.AsyncClient) -> list[dict[str, Any]]:
    r = await c.get(URL, params={"limit": 1000})
    assert r.status_code == 200, r.text
    return list(r.json())


async def test_since_pages_forward_from_t_and_the_cursor_neither_skips_nor_repeats(
    demo: httpx.AsyncClient,
) -> None:
    async def enough() -> bool:
        return len(await _all(demo)) >= 12

    await wait_for(enough, timeout=60)
    full = await _all(demo)
    t = full[3]["stamp"]
    r = await demo.get(URL, params={"since": t, "limit": 2})
    page = r.json()
    # The two poses right after T, not the two newest (which the old code returned).
    assert [m["seq"] for m in page] == [full[4]["seq"], full[5]["seq"]]
    assert all(m["stamp"] > t for m in page)
    assert r.headers["X-History-Gap"] == "false"
    cursor = r.headers["X-Next-Cursor"]
    assert r.headers["Link"] == f'<{URL}?after={cursor}&limit=2>; rel="next"'

    # Follow the cursor while new poses keep arriving: every seq exactly once, in order.
    seen = [m["seq"] for m in page]
    while len(seen) < 30:
        r = await demo.get(URL, params={"after": cursor, "limit": 3})
        assert r.status_code == 200 and r.headers["X-History-Gap"] == "false"
        batch = [m["seq"] for m in r.json()]
        assert len(batch) <= 3
        seen += batch
        if not batch:
            assert r.headers["X-Next-Cursor"] == cursor  # nothing new: same place
        cursor = r.headers["X-Next-Cursor"]
    assert seen == list(range(seen[0], seen[0] + len(seen)))


async def test_evicted_poses_and_foreign_cursors_are_flagged_and_bad_cursors_refused(
    demo: httpx.AsyncClient,
) -> None:
    r0 = await demo.get(URL, params={"limit": 1})
    epoch = r0.headers["X-Next-Cursor"].split(".")[0]

    async def overflowed() -> bool:
        full = await _all(demo)
        return len(full) == HISTORY and full[0]["seq"] > 3

    await wait_for(overflowed, timeout=90)
    r = await demo.get(URL, params={"after": f"{epoch}.1", "limit": 5})
    assert r.headers["X-History-Gap"] == "true"
    assert len(r.json()) == 5 and r.json()[0]["seq"] > 2  # the oldest still retained

    # A cursor from another run of the service (seq restarts): everything retained is new.
    r = await demo.get(URL, params={"after": "0badc0de.5", "limit": 4})
    assert r.headers["X-History-Gap"] == "true" and len(r.json()) == 4
    assert r.headers["X-Next-Cursor"] == f"{epoch}.{r.json()[-1]['seq']}"

    bad = await demo.get(URL, params={"after": "nonsense"})
    assert bad.status_code == 422 and bad.json()["error"] == "invalid_input"
    both = await demo.get(URL, params={"after": f"{epoch}.1", "since": "2026-01-01T00:00:00Z"})
    assert both.status_code == 422 and "either since or after" in both.json()["detail"]
