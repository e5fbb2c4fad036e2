"""Survey builds under pressure (issue 13, item 10 and the builder half of item 4): finished
surveys do not pile up in memory (after ``SurveyManager.KEEP_FINISHED_S`` only the stored
record answers, with the same state), at most ``MAX_BUILDS`` builders run at once, and a hung
builder is killed by its deadline and fails its survey with the reason."""

from __future__ import annotations

import contextlib
import os
import signal

import httpx
from tests.helpers.procs import process_alive
from tests.helpers.service import emulated_sensor, running_server, sqlite_url, wait_for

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


#: A builder silent this long is killed. Long enough that a live build of a few frames on a
#: loaded 2-core machine (spawn, imports, alignment) reports within it: 5 s was too short at
#: load average 15.
BUILDER_DEADLINE_S = 12.0


async def test_builds_are_capped_and_a_hung_builder_fails_its_survey(tmp_path) -> None:
    """Three surveys finished at once: two build, the third waits (`queued`, no process) while
    the two builders are stopped (SIGSTOP); the deadline kills both, their surveys fail with
    the reason, the service answers throughout, and the queued build then runs to `done`."""
    async with contextlib.AsyncExitStack() as stack:
        emus = {f"s{k}": await stack.enter_async_context(emulated_sensor("paper", seed=k))
                for k in range(3)}
        settings = Settings(
            database={"url": sqlite_url(tmp_path)},
            sensors=[{"id": s, "host": "127.0.0.1", "port": e.address[1]} for s, e in emus.items()],
            pipeline={"workers": 1, "builder_deadline_s": BUILDER_DEADLINE_S},
        )
        url, app = await stack.enter_async_context(running_server(settings))
        c = await stack.enter_async_context(httpx.AsyncClient(base_url=url, timeout=30))
        mgr = app.state.service.surveys
        assert mgr.MAX_BUILDS == 2
        ids = await record_and_finish_together(c, {s: f"cap-{s}" for s in emus}, 12)

        def started() -> list[str]:
            # A builder counts once it is a process (start() runs in a thread).
            return [i for i in ids if getattr(mgr._active[i].process, "pid", None) is not None]

        stopped: dict[str, int] = {}

        def stop_new_builders() -> bool:
            # Each builder is stopped within one 10 ms poll of becoming a process: on a quiet
            # machine a 12-frame survey builds quickly, and waiting for both builders first let
            # the first one finish (its pid gone) before it could be stopped.
            for i in started():
                if i not in stopped:
                    pid = mgr._active[i].process.pid
                    os.kill(pid, signal.SIGSTOP)
                    stopped[i] = pid
            return len(stopped) >= 2

        try:
            await wait_for(stop_new_builders, timeout=30, interval=0.01)
            hung = list(stopped)
            assert len(started()) == 2, f"{len(started())} builders started at once; the cap is 2"
            (queued,) = set(ids) - set(hung)
            view = (await c.get(f"/api/v1/surveys/{queued}")).json()
            assert view["state"] == "building" and view["stage"] == "queued", view

            async def failed() -> bool:
                # The service answers while its builders hang.
                assert (await c.get("/livez")).status_code == 200
                views = [(await c.get(f"/api/v1/surveys/{i}")).json() for i in hung]
                return all(v["state"] == "failed" for v in views)

            await wait_for(failed, timeout=BUILDER_DEADLINE_S * 4, interval=0.2)
        finally:
            for pid in stopped.values():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGCONT)
        pids = list(stopped.values())
        for sid in hung:
            view = (await c.get(f"/api/v1/surveys/{sid}")).json()
            assert "sent nothing" in view["error"] and "stopped" in view["error"], view
        await wait_for(lambda: not any(process_alive(p) for p in pids), timeout=10)
        # The hung builders' slots are free again: the queued survey builds to the end.

        async def finished() -> dict | None:
            v = (await c.get(f"/api/v1/surveys/{queued}")).json()
            return v if v["state"] in ("done", "failed") else None

        done = await wait_for(finished, timeout=120, interval=0.3)
        assert done["state"] == "done", done["error"]


async def record_and_finish(c: httpx.AsyncClient, sensor: str, name: str, frames: int) -> str:
    """Record ``frames`` frames on one sensor and finish; the survey id."""
    return (await record_and_finish_together(c, {sensor: name}, frames))[0]


async def record_and_finish_together(c: httpx.AsyncClient, names: dict[str, str],
                                     frames: int) -> list[str]:
    """Record ``frames`` frames on every sensor of ``names`` (sensor -> survey name) at once,
    then finish the surveys back to back; their ids. Finished one by one after its own
    recording, a first 12-frame build ended while the others still recorded, and a build that
    is over cannot be stopped. A survey whose sensor reconnected while recording fails by
    design (one continuous drive); on a loaded machine an emulated session can time out, so
    such a round is cancelled and recorded again (up to three times)."""
    for _ in range(3):
        sids = []
        for sensor, name in names.items():
            r = await c.post("/api/v1/surveys", json={"sensor": sensor, "name": name})
            assert r.status_code == 201, r.text
            sids.append(r.json()["id"])

        async def recorded(sids: list[str] = sids) -> list[dict] | None:
            vs = [(await c.get(f"/api/v1/surveys/{i}")).json() for i in sids]
            return vs if all(v["frames"] >= frames or v["state"] != "recording" for v in vs) else None

        views = await wait_for(recorded, timeout=60, interval=0.2)
        ok = [v["state"] == "recording" for v in views]
        if all(ok):
            ok = [(await c.post(f"/api/v1/surveys/{i}/finish")).status_code == 202 for i in sids]
            if all(ok):
                return sids
        for i, fine in zip(sids, ok, strict=True):
            if not fine:
                v = (await c.get(f"/api/v1/surveys/{i}")).json()
                assert "disconnected" in (v["error"] or ""), v
            await c.post(f"/api/v1/surveys/{i}/cancel")
    raise AssertionError("three rounds in a row lost a sensor while recording")
