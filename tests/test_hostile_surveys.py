"""Finished surveys do not pile up in memory (issue 13, item 10): after
``SurveyManager.KEEP_FINISHED_S`` only the stored record answers, with the same state."""

from __future__ import annotations

import httpx
from tests.helpers.service import running_server, sqlite_url, wait_for

from roompose.settings import Settings


async def test_finished_surveys_are_pruned_and_still_answer(tmp_path) -> None:
    settings = Settings(database={"url": sqlite_url(tmp_path)}, pipeline={"workers": 1},
                        emulate=True)
    async with running_server(settings) as (url, app), httpx.AsyncClient(
        base_url=url, timeout=30
    ) as c:
        mgr = app.state.service.surveys
        mgr.KEEP_FINISHED_S = 0.5  # the instance's own bound, so the test need not wait 10 min
        ids = []
        for k in range(3):
            r = await c.post("/api/v1/surveys", json={"sensor": "demo", "name": f"s{k}"})
            assert r.status_code == 201, r.text
            sid = r.json()["id"]
            assert (await c.post(f"/api/v1/surveys/{sid}/cancel")).status_code in (200, 202)
            ids.append(sid)
        # Before, every survey ever run stayed in _active.
        await wait_for(lambda: not any(i in mgr._active for i in ids), timeout=20)
        for sid in ids:
            r = await c.get(f"/api/v1/surveys/{sid}")
            assert r.status_code == 200 and r.json()["state"] == "cancelled", r.text
