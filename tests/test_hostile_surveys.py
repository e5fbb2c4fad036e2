"""Survey builds under pressure (issue 13, item 10 and the builder half of item 4): finished
surveys do not pile up in memory (after ``SurveyManager.KEEP_FINISHED_S`` only the stored
record answers, with the same state), at most ``MAX_BUILDS`` builders run at once, and a hung
builder is killed by its deadline and fails its survey with the reason."""

from __future__ import annotations

import contextlib
import os
import signal

import httpx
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
        ids = await record_and_finish_together(c, list(emus), 12)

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
        await wait_for(lambda: not any(_alive(p) for p in pids), timeout=10)
        # The hung builders' slots are free again: the queued survey builds to the end.

        async def finished() -> dict | None:
            v = (await c.get(f"/api/v1/surveys/{queued}")).json()
            return v if v["state"] in ("done", "failed") else None

        done = await wait_for(finished, timeout=120, interval=0.3)
        assert done["state"] == "done", done["error"]


async def record_and_finish(c: httpx.AsyncClient, sensor: str, name: str, frames: int) -> str:
    """Record ``frames`` frames and finish; the survey id. A survey whose sensor reconnected
    while recording fails by design (one continuous drive); on a loaded machine an emulated
    session can time out, so such a survey is recorded again (up to three times)."""
    for _ in range(3):
        r = await c.post("/api/v1/surveys", json={"sensor": sensor, "name": name})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]

        async def recorded(sid: str = sid) -> dict | None:
            v = (await c.get(f"/api/v1/surveys/{sid}")).json()
            return v if v["frames"] >= frames or v["state"] != "recording" else None

        await wait_for(recorded, timeout=60, interval=0.2)
        r = await c.post(f"/api/v1/surveys/{sid}/finish")
        if r.status_code == 202:
            return sid
        assert "disconnected" in (await c.get(f"/api/v1/surveys/{sid}")).json()["error"], r.text
    raise AssertionError(f"{sensor}: three surveys in a row lost their sensor")


async def record_and_finish_together(c: httpx.AsyncClient, sensors: list[str], frames: int) -> list[str]:
    """Record ``frames`` frames on every sensor at once, then finish the surveys back to back;
    their ids. Finished one by one after its own recording, the first survey's build (under a
    second for 12 frames) ended while the others still recorded, and a build that is over
    cannot be stopped. A round in which a sensor reconnected mid-drive is cancelled and
    recorded again (up to three times), as in :func:`record_and_finish`."""
    for _ in range(3):
        sids = []
        for s in sensors:
            r = await c.post("/api/v1/surveys", json={"sensor": s, "name": f"cap-{s}"})
            assert r.status_code == 201, r.text
            sids.append(r.json()["id"])

        async def recorded(sids: list[str] = sids) -> list[dict] | None:
            vs = [(await c.get(f"/api/v1/surveys/{i}")).json() for i in sids]
            return vs if all(v["frames"] >= frames or v["state"] != "recording" for v in vs) else None

        views = await wait_for(recorded, timeout=60, interval=0.2)
        if all(v["state"] == "recording" for v in views):
            codes = [(await c.post(f"/api/v1/surveys/{i}/finish")).status_code for i in sids]
            if codes == [202] * len(sids):
                return sids
        for i in sids:
            await c.post(f"/api/v1/surveys/{i}/cancel")
    raise AssertionError("three rounds in a row lost a sensor while recording")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A killed child stays a zombie until reaped; /proc tells a zombie from a live process.
    with contextlib.suppress(OSError), open(f"/proc/{pid}/stat") as f:
        return f.read().split(")")[-1].split()[0] != "Z"
    return False
