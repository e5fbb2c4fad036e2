"""Largest fleet (``roompose bench --only cluster --fleet``): three instances on one machine.

Level by level (6, 12, 18, … emulated NAV-350s), a fresh throw-away database and three fresh
``roompose serve`` instances (the cluster harness of :mod:`roompose.benchmarks.cluster`);
once every sensor is ``tracking`` on every instance and the owners agree, a window of
``WINDOW_S`` is measured on each sensor's owner: frames, localized poses, ring drops and
late frames (``GET /sensors``), and the latency of every pose the owner streams for its own
sensors (``latency_ms``, its WebSocket). A level holds when every sensor localized at least
95 % of its 8 Hz, none dropped or timed out a frame, and all still track; the run stops at
the first level that does not (or that does not reach tracking within ``SETTLE_S``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from roompose.benchmarks.cluster import (
    SCAN_PERIOD_S,
    Cluster,
    _loadavg,
    _owner_map,
    _tracking,
    _wait,
    emulators,
    seed_room,
    sensor_configs,
    throwaway_database,
)

NAMES = ("a", "b", "c")
LEVELS = (6, 12, 18, 24, 30, 36, 48, 60)
WINDOW_S = 20.0
SETTLE_S = 240.0
#: A sensor keeps up when it localizes at least this share of its scans.
MIN_SHARE = 0.95


async def _owned_rows(c: Any, cl: Cluster) -> dict[str, dict[str, Any]]:
    """sensor → its row in its owner's ``GET /sensors`` (the owner counts its frames)."""
    rows: dict[str, dict[str, Any]] = {}
    for inst in cl.live():
        r = await c.get(f"{inst.url}/api/v1/sensors", timeout=10)
        r.raise_for_status()
        for row in r.json():
            if row.get("owner") == inst.name:
                rows[row["id"]] = {**row, "instance": inst.name}
    return rows


async def _latencies(url: str, mine: set[str], seconds: float) -> list[float]:
    """``latency_ms`` of every pose of ``mine`` the instance at ``url`` streams."""
    import websockets

    out: list[float] = []
    async with websockets.connect(url.replace("http", "ws") + "/api/v1/ws/poses") as ws:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                m = json.loads(await asyncio.wait_for(ws.recv(), left))
            except TimeoutError:
                break
            if m.get("sensor") in mine and isinstance(m.get("latency_ms"), int | float):
                out.append(float(m["latency_ms"]))
    return out


def _latency_figures(values: list[float]) -> dict[str, float | int]:
    if not values:
        return {"n": 0}
    v = sorted(values)
    return {"n": len(v), "median_ms": round(statistics.median(v), 1),
            "p95_ms": round(v[int(0.95 * (len(v) - 1))], 1), "max_ms": round(v[-1], 1)}


def judge(before: dict[str, dict[str, Any]], after: dict[str, dict[str, Any]], window_s: float,
          sensors: set[str]) -> dict[str, Any]:
    """The level's verdict from two owner snapshots ``window_s`` apart (pure)."""
    rate: dict[str, float] = {}
    drops = late = 0
    for s in sensors:
        b, a = before.get(s), after.get(s)
        if a is None or b is None or a["instance"] != b["instance"]:
            rate[s] = 0.0  # moved or unowned during the window: not kept up
            continue
        rate[s] = (a["localized"] - b["localized"]) / window_s
        drops += a["drops"] - b["drops"]
        late += a["late"] - b["late"]
    tracking = all((after.get(s) or {}).get("status") == "tracking" for s in sensors)
    need = MIN_SHARE / SCAN_PERIOD_S
    worst = min(rate.values(), default=0.0)
    return {"ok": tracking and drops == 0 and late == 0 and worst >= need,
            "min_rate_hz": round(worst, 2), "need_hz": round(need, 2), "drops": drops,
            "late": late, "all_tracking": tracking}


async def _measure(c: Any, cl: Cluster, ids: set[str], window_s: float) -> dict[str, Any]:
    owner = await _owner_map(c, cl) or {}
    load0 = _loadavg()
    t0 = time.monotonic()
    before = await _owned_rows(c, cl)
    lat = await asyncio.gather(*(
        _latencies(i.url, {s for s, o in owner.items() if o == i.name}, window_s)
        for i in cl.live()))
    after = await _owned_rows(c, cl)
    # The rates over the time between the two snapshots (each read takes a moment too).
    verdict = judge(before, after, time.monotonic() - t0, ids)
    per = {i.name: {"sensors": sum(1 for o in owner.values() if o == i.name),
                    **_latency_figures(v)} for i, v in zip(cl.live(), lat, strict=True)}
    return {**verdict, "instances": per, "load_window": [load0, _loadavg()]}


async def _level(n: int, pg_url: str, window_s: float) -> dict[str, Any]:
    async with throwaway_database(pg_url) as db, emulators(n) as emus:
        await seed_room(db)
        sensors = sensor_configs(emus)
        ids = {s["id"] for s in sensors}
        with tempfile.TemporaryDirectory(prefix="roompose-fleet-bench-") as wd:
            cl = Cluster(db, sensors, Path(wd))
            try:
                for name in NAMES:
                    cl.start(name)
                import httpx

                async with httpx.AsyncClient() as c:
                    async def settled() -> bool:
                        cl.check_alive()
                        return await _owner_map(c, cl) is not None and await _tracking(c, cl, ids)

                    try:
                        start_s = await _wait(settled, SETTLE_S, interval=0.5)
                    except TimeoutError:
                        return {"sensors": n, "ok": False, "load": _loadavg(),
                                "why": f"not all tracking within {SETTLE_S:g} s"}
                    await asyncio.sleep(3.0)  # past the start-up transients
                    got = await _measure(c, cl, ids, window_s)
                    return {"sensors": n, "start_s": round(start_s, 1), **got}
            finally:
                with contextlib.suppress(Exception):
                    cl.close()


async def _main(levels: tuple[int, ...], pg_url: str, window_s: float) -> dict[str, Any]:
    result: dict[str, Any] = {"fleet": [], "instances": len(NAMES), "window_s": window_s,
                              "load_start": _loadavg()}
    for n in levels:
        r = await _level(n, pg_url, window_s)
        result["fleet"].append(r)
        print(f"fleet {n}: {'holds' if r['ok'] else 'does not hold'} "
              f"({ {k: r.get(k) for k in ('min_rate_hz', 'drops', 'late', 'why')} }, "
              f"load {_loadavg()[0]})", file=sys.stderr, flush=True)
        if not r["ok"]:
            break
    held = [r for r in result["fleet"] if r["ok"]]
    result["largest"] = held[-1] if held else None
    result["load_end"] = _loadavg()
    return result


def run(pg_url: str, quick: bool) -> dict[str, Any]:
    levels = (3,) if quick else LEVELS
    return asyncio.run(_main(levels, pg_url, 5.0 if quick else WINDOW_S))


def table(r: dict[str, Any]) -> str:
    rows = [f"cluster fleet ({r['instances']} instances on one machine, {r['window_s']:g} s "
            f"window per level; load {r['load_start']} → {r.get('load_end')})"]
    for x in r["fleet"]:
        if "why" in x:
            rows.append(f"  {x['sensors']:>3} sensors  does not hold: {x['why']} (load {x['load']})")
            continue
        lat = ", ".join(f"{k} {v['sensors']} sensors median {v.get('median_ms')} / p95 "
                        f"{v.get('p95_ms')} ms" for k, v in x["instances"].items())
        rows.append(f"  {x['sensors']:>3} sensors  {'holds' if x['ok'] else 'does not hold'}: "
                    f"min {x['min_rate_hz']} Hz (need {x['need_hz']}), drops {x['drops']}, "
                    f"late {x['late']}; {lat}; load {x['load_window'][1]}")
    big = r.get("largest")
    rows.append(f"  largest fleet kept at 8 Hz: {big['sensors'] if big else 'none'}")
    return "\n".join(rows)
