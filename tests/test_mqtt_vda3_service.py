"""End to end, both VDA 5050 versions: a fleet manager drives a sensor's map lifecycle over
MQTT (downloadMap from a local HTTP map server → enableMap → poses in that map →
initializePosition relocates a kidnapped sensor → deleteMap), every message validated against
the official schema; and a hard-killed service leaves its connection will behind."""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
from collections.abc import AsyncIterator, Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import aiomqtt
import httpx
import jsonschema
import pytest
import yaml
from tests.conftest import free_port
from tests.helpers import mqtt as mqtt_helpers
from tests.helpers.mqtt import Broker, Collector
from tests.helpers.service import box_room, emulated_sensor, running_server, sqlite_url, wait_for

from roompose.settings import Settings
from roompose.sim import builtin_doc

broker = mqtt_helpers.broker

MAX_BYTES = 64 * 1024
V = {
    "2.1": {
        "folder": "2.1.0", "major": "v2", "header": "2.1.0", "pos": "agvPosition",
        "flag": "positionInitialized", "states": "actionStates", "result": "resultDescription",
        "init": "initPosition", "broken": "CONNECTIONBROKEN",
    },
    "3.0": {
        "folder": "3.0", "major": "v3", "header": "3.0.0", "pos": "mobileRobotPosition",
        "flag": "localized", "states": "instantActionStates", "result": "actionResult",
        "init": "initializePosition", "broken": "CONNECTION_BROKEN",
    },
}


@contextlib.contextmanager
def map_server(files: dict[str, bytes]) -> Iterator[str]:
    """A plain HTTP map server on 127.0.0.1 serving ``files`` by path."""

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = files.get(self.path)
            if body is None:
                self.send_error(404)
                return
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: Any) -> None:
            pass

    srv = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()


def _act(kind: str, aid: str, **params: Any) -> dict[str, Any]:
    return {
        "actionType": kind,
        "actionId": aid,
        "blockingType": "NONE",
        "actionParameters": [{"key": k, "value": v} for k, v in params.items()],
    }


class Fleet:
    """The fleet manager's side: sends instantActions, reads state."""

    def __init__(self, port: int, version: str, base: str, col: Collector, val: dict) -> None:
        self.port, self.v, self.base, self.col, self.val = port, V[version], base, col, val
        self.version = version
        self.hid = 0

    async def send(self, *actions: dict[str, Any]) -> None:
        self.hid += 1
        msg = {
            "headerId": self.hid,
            "timestamp": "2026-12-15T08:00:00.000Z",
            "version": self.v["header"],
            "manufacturer": "Acme",
            "serialNumber": "FL-07",
            "actions": list(actions),
        }
        self.val["instantActions"].validate(msg)
        async with aiomqtt.Client("127.0.0.1", self.port) as c:
            await c.publish(f"{self.base}/instantActions", json.dumps(msg), qos=1)

    def states(self) -> list[dict[str, Any]]:
        return self.col.json_on(f"{self.base}/state")

    def steps(self, aid: str) -> list[str]:
        """The statuses of one action over the states received, repeats folded."""
        out: list[str] = []
        for st in self.states():
            for a in st[self.v["states"]]:
                if a["actionId"] == aid and (not out or out[-1] != a["actionStatus"]):
                    out.append(a["actionStatus"])
        return out

    async def run(self, action: dict[str, Any], timeout: float = 20.0) -> dict[str, Any]:
        """Send one action; the first state that shows it FINISHED or FAILED."""
        aid = action["actionId"]
        await self.send(action)
        await self.col.wait_for(lambda: self._final(aid) is not None, timeout=timeout)
        st = self._final(aid)
        assert st is not None
        return st

    def _final(self, aid: str) -> dict[str, Any] | None:
        for st in self.states():
            for a in st[self.v["states"]]:
                if a["actionId"] == aid and a["actionStatus"] in ("FINISHED", "FAILED"):
                    return st
        return None

    def status_of(self, st: dict[str, Any], aid: str) -> dict[str, Any]:
        return next(a for a in st[self.v["states"]] if a["actionId"] == aid)


def _maps(st: dict[str, Any]) -> dict[tuple[str, str], str]:
    return {(m["mapId"], m["mapVersion"]): m["mapStatus"] for m in st["maps"]}


def _errors(st: dict[str, Any]) -> list[str]:
    return [e["errorType"] for e in st["errors"]]


@contextlib.asynccontextmanager
async def vehicle(
    version: str, broker: Broker, tmp_path: Any, shared_dir: Any, files: dict[str, bytes]
) -> AsyncIterator[tuple[Any, httpx.AsyncClient, Fleet, Collector, Any, str]]:
    """A service with one emulated sensor (no room yet) speaking ``version``, a map server
    with ``files``, and the fleet manager's side: (service, http, fleet, collector, emulator,
    map server URL)."""
    v = V[version]
    val = {
        name: jsonschema.Draft202012Validator(
            json.loads((shared_dir / "vda5050" / v["folder"] / f"{name}.schema").read_text())
        )
        for name in ("state", "visualization", "connection", "instantActions")
    }
    base = f"uagv/{v['major']}/Acme/FL-07"
    with map_server(files) as maps_url:
        async with emulated_sensor("paper", seed=3) as emu:
            settings = Settings(
                database={"url": sqlite_url(tmp_path)},
                pipeline={"workers": 1},
                sensors=[
                    {
                        "id": "fl-07", "host": "127.0.0.1", "port": emu.address[1],
                        "vda5050": {"manufacturer": "Acme", "serial_number": "FL-07", "version": version},
                    }
                ],
                mqtt={
                    "url": broker.url,
                    "state_max_hz": 2.0,
                    "map_download_max_bytes": MAX_BYTES,
                    "publish": {"state": True, "connection": True},
                },
            )
            async with (
                running_server(settings) as (url, app),
                httpx.AsyncClient(base_url=url, timeout=30) as http,
                Collector(broker.port, [f"{base}/#"]) as col,
            ):
                svc = app.state.service
                fleet = Fleet(broker.port, version, base, col, val)
                await wait_for(lambda: svc.adapters["mqtt"].bridge.status()["connected"], 30)
                yield svc, http, fleet, col, emu, maps_url
                # every message on the vehicle's topics meets the official schema
                for _, topic, raw, _retain in col.messages:
                    kind = topic.rsplit("/", 1)[1]
                    if kind in val:
                        val[kind].validate(json.loads(raw))


@pytest.mark.parametrize("version", ["3.0", "2.1"])
async def test_map_lifecycle_and_initialize_position(
    version: str, broker: Broker, tmp_path, shared_dir
) -> None:
    v = V[version]
    base = f"uagv/{v['major']}/Acme/FL-07"
    paper = json.dumps(builtin_doc("paper")).encode()
    hall_b = json.dumps(box_room("hall-b")).encode()
    files = {
        "/paper.json": paper,
        "/hall-b.json": hall_b,
        "/big.json": b"[" + b"0," * MAX_BYTES + b"0]",
        "/notroom.json": json.dumps({"format": "roompose.room/1", "walls": "none"}).encode(),
        "/notjson.json": b"<html>map server error page</html>",
    }
    async with vehicle(version, broker, tmp_path, shared_dir, files) as (svc, http, fleet, col, emu, maps_url):
        # --- downloadMap, good: INITIALIZING → RUNNING → FINISHED, then listed DISABLED
        good = hashlib.sha256(paper).hexdigest()
        st = await fleet.run(_act("downloadMap", "d1", mapId="paper", mapVersion="1",
                                  mapDownloadLink=f"{maps_url}/paper.json", mapHash=f"sha256:{good}"))
        assert fleet.steps("d1") == ["INITIALIZING", "RUNNING", "FINISHED"]
        assert _maps(st) == {("paper", "1"): "DISABLED"} and _errors(st) == []
        # stored exactly as mapId@mapVersion, validated like an upload
        info = (await http.get("/api/v1/rooms/paper", params={"version": 1})).json()
        assert (info["version"], info["source"]) == (1, "vda5050")
        assert info["document"]["name"] == "paper"

        # --- the failures, each FAILED with its error, nothing stored
        cases = [
            ("d2", dict(mapId="paper", mapVersion="2", mapDownloadLink=f"{maps_url}/paper.json",
                        mapHash="sha256:" + "0" * 64), "MAP_HASH_MISMATCH"),
            ("d3", dict(mapId="big", mapVersion="1", mapDownloadLink=f"{maps_url}/big.json"),
             "MAP_DOWNLOAD_FAILED"),
            ("d4", dict(mapId="gone", mapVersion="1",
                        mapDownloadLink=f"http://127.0.0.1:{free_port()}/x.json"), "MAP_DOWNLOAD_FAILED"),
            ("d5", dict(mapId="bad", mapVersion="1", mapDownloadLink=f"{maps_url}/notroom.json"),
             "INVALID_MAP"),
            ("d6", dict(mapId="bad", mapVersion="1", mapDownloadLink=f"{maps_url}/notjson.json"),
             "INVALID_MAP"),
            ("d7", dict(mapId="bad", mapVersion="1", mapDownloadLink=f"{maps_url}/missing.json"),
             "MAP_DOWNLOAD_FAILED"),
            ("d8", dict(mapId="bad", mapVersion="1", mapDownloadLink="ftp://127.0.0.1/x.json"),
             "MAP_DOWNLOAD_FAILED"),
            ("d9", dict(mapId="paper", mapVersion="1", mapDownloadLink=f"{maps_url}/paper.json"),
             "DUPLICATE_MAP"),
        ]
        for aid, params, error in cases:
            st = await fleet.run(_act("downloadMap", aid, **params))
            a = fleet.status_of(st, aid)
            assert a["actionStatus"] == "FAILED" and a.get(v["result"]), (aid, a)
            assert _errors(st) == [error], (aid, st["errors"])
            refs = {r["referenceKey"]: r["referenceValue"] for r in st["errors"][0]["errorReferences"]}
            assert refs == {"actionId": aid, "mapId": params["mapId"], "mapVersion": params["mapVersion"]}
            assert _maps(st) == {("paper", "1"): "DISABLED"}, aid
        rooms = {r["id"] for r in (await http.get("/api/v1/rooms")).json()}
        assert rooms == {"paper"}

        st = await fleet.run(_act("downloadMap", "d10", mapId="hall-b", mapVersion="1",
                                  mapDownloadLink=f"{maps_url}/hall-b.json",
                                  mapHash=hashlib.sha256(hall_b).hexdigest()))
        # a map action accepted clears the previous map error
        assert _errors(st) == [] and _maps(st) == {("paper", "1"): "DISABLED", ("hall-b", "1"): "DISABLED"}

        # --- enableMap: the atomic switch; poses come in that map
        st = await fleet.run(_act("enableMap", "e1", mapId="paper", mapVersion="1"))
        assert fleet.steps("e1") == ["FINISHED"]
        assert _maps(st) == {("paper", "1"): "ENABLED", ("hall-b", "1"): "DISABLED"}
        sensor = (await http.get("/api/v1/sensors/fl-07")).json()
        assert sensor["active_room"] == "paper@1"
        want_map = "paper" if version == "3.0" else "paper@1"

        def localized_in(map_id: str, after: int = 0) -> bool:
            return any(
                m.get(v["pos"], {}).get(v["flag"]) and m[v["pos"]]["mapId"] == map_id
                for m in col.json_on(f"{base}/visualization")[after:]
            )

        await col.wait_for(lambda: localized_in(want_map), timeout=60)
        st = await fleet.run(_act("enableMap", "e2", mapId="paper", mapVersion="9"))
        assert fleet.status_of(st, "e2")["actionStatus"] == "FAILED"
        assert _errors(st) == ["UNKNOWN_MAP_ID"]
        st = await fleet.run(_act("deleteMap", "x1", mapId="paper", mapVersion="1"))
        assert fleet.status_of(st, "x1")["actionStatus"] == "FAILED"
        assert _errors(st) == ["MAP_IN_USE"] and ("paper", "1") in _maps(st)

        # --- kidnap into the wrong map, then initializePosition back at the true pose
        st = await fleet.run(_act(v["init"], "i1", x=0.0, y=0.0, theta=0.0, mapId="hall-b",
                                  lastNodeId="n1"))
        assert fleet.status_of(st, "i1")["actionStatus"] == "FINISHED"
        assert _maps(st)[("hall-b", "1")] == "ENABLED" and _maps(st)[("paper", "1")] == "DISABLED"
        assert st["lastNodeId"] == "n1"
        latest = svc.pipelines["fl-07"].latest
        assert latest is not None
        t = emu.truth_for_stamp(latest.sensor_ts_ms)
        n_vis = len(col.json_on(f"{base}/visualization"))
        st = await fleet.run(_act(v["init"], "i2", x=t.x, y=t.y, theta=t.theta, mapId="paper",
                                  lastNodeId="n2"))
        assert fleet.status_of(st, "i2")["actionStatus"] == "FINISHED"

        async def relocated() -> bool:
            m = (await http.get("/api/v1/sensors/fl-07/pose")).json()
            if m["room_id"] != "paper@1" or m["status"] != "tracking" or m["x"] is None:
                return False
            tr = emu.truth_for_stamp(int(m["sensor_ts_ms"]))
            return math.hypot(m["x"] - tr.x, m["y"] - tr.y) < 0.15

        await wait_for(relocated, 20)
        await col.wait_for(lambda: localized_in(want_map, n_vis), timeout=10)

        # --- deleteMap of a disabled map, and again (gone)
        st = await fleet.run(_act("deleteMap", "x2", mapId="hall-b", mapVersion="1"))
        assert fleet.status_of(st, "x2")["actionStatus"] == "FINISHED"
        assert _maps(st) == {("paper", "1"): "ENABLED"}
        st = await fleet.run(_act("deleteMap", "x3", mapId="hall-b", mapVersion="1"))
        assert fleet.status_of(st, "x3")["actionStatus"] == "FAILED"
        assert _errors(st) == ["UNKNOWN_MAP_ID"]
        assert svc.adapters["mqtt"].bridge.status()["map_failures"] == len(cases) + 3

        assert {tp.rsplit("/", 1)[1] for _, tp, _, _ in col.messages} >= {
            "state", "visualization", "connection", "instantActions"
        }


@pytest.mark.parametrize("version", ["3.0", "2.1"])
async def test_lost_gives_fatal_localization_error_and_back(
    version: str, broker: Broker, tmp_path, shared_dir
) -> None:
    """The real localizer loses the sensor (a map that is not the hall: nothing fits), state
    says not localized with LOCALIZATION_ERROR FATAL; back in the right map at the true pose,
    the error clears and the position is vouched for again."""
    v = V[version]
    files = {
        "/paper.json": json.dumps(builtin_doc("paper")).encode(),
        "/closet.json": json.dumps(box_room("closet", w=1.6, h=1.2)).encode(),
    }
    async with vehicle(version, broker, tmp_path, shared_dir, files) as (svc, http, fleet, col, emu, maps_url):
        for i, name in enumerate(("paper", "closet")):
            st = await fleet.run(_act("downloadMap", f"d{i}", mapId=name, mapVersion="1",
                                      mapDownloadLink=f"{maps_url}/{name}.json"))
            assert fleet.status_of(st, f"d{i}")["actionStatus"] == "FINISHED"
        await fleet.run(_act("enableMap", "e1", mapId="paper", mapVersion="1"))

        def fatal(st: dict[str, Any]) -> bool:
            return any(
                e["errorType"] == "LOCALIZATION_ERROR" and e["errorLevel"] == "FATAL"
                for e in st["errors"]
            )

        def vouched_state(st: dict[str, Any]) -> bool:
            return bool(st.get(v["pos"], {}).get(v["flag"]))

        await col.wait_for(lambda: any(vouched_state(m) for m in fleet.states()), timeout=60)
        assert not any(fatal(m) for m in fleet.states())  # never lost so far

        # --- lose it: the closet's walls explain none of the hall's scan
        n0 = len(fleet.states())
        await fleet.run(_act("enableMap", "e2", mapId="closet", mapVersion="1"))
        await col.wait_for(lambda: any(fatal(m) for m in fleet.states()[n0:]), timeout=60)
        lost_at = next(i for i, m in enumerate(fleet.states()) if i >= n0 and fatal(m))
        lost = fleet.states()[lost_at]
        assert not vouched_state(lost)
        pose = (await http.get("/api/v1/sensors/fl-07/pose")).json()
        assert pose["status"] in ("lost", "relocalizing")

        # --- back: the right map, at the true pose, in one message (the initialization names
        # the map, so it runs after the enable; the download of a third map first delays both)
        latest = svc.pipelines["fl-07"].latest
        assert latest is not None
        t = emu.truth_for_stamp(latest.sensor_ts_ms)
        await fleet.send(
            _act("downloadMap", "d9", mapId="paper-copy", mapVersion="1",
                 mapDownloadLink=f"{maps_url}/paper.json"),
            _act("enableMap", "e3", mapId="paper", mapVersion="1"),
            _act(v["init"], "i1", x=t.x, y=t.y, theta=t.theta, mapId="paper"),
        )
        await col.wait_for(lambda: fleet._final("i1") is not None, timeout=20)
        assert fleet.status_of(fleet._final("i1"), "i1")["actionStatus"] == "FINISHED"
        done = {a: fleet.states().index(fleet._final(a)) for a in ("d9", "e3", "i1")}  # type: ignore[arg-type]
        assert done["d9"] <= done["e3"] <= done["i1"], done
        await col.wait_for(
            lambda: (lambda m: vouched_state(m) and not fatal(m))(fleet.states()[-1]), timeout=30
        )
        after = fleet.states()[lost_at:]
        # the error held until the position was vouched for again, never beside it
        assert all(not vouched_state(m) for m in after if fatal(m))
        cleared = next(i for i, m in enumerate(after) if not fatal(m))
        assert vouched_state(after[cleared]) and all(fatal(m) for m in after[:cleared])


@pytest.mark.parametrize("version", ["3.0", "2.1"])
async def test_hard_killed_service_leaves_connection_broken(
    version: str, broker: Broker, tmp_path, shared_dir
) -> None:
    v = V[version]
    validator = jsonschema.Draft202012Validator(
        json.loads((shared_dir / "vda5050" / v["folder"] / "connection.schema").read_text())
    )
    cfg = tmp_path / "roompose.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "http": {"host": "127.0.0.1", "port": free_port()},
                "database": {"url": sqlite_url(tmp_path)},
                "mqtt": {"url": broker.url, "keepalive": 5, "publish": {"connection": True}},
                "pipeline": {"workers": 1},
                # no sensor answers there: the MQTT side runs regardless
                "sensors": [
                    {"id": "fl-07", "host": "127.0.0.1", "port": free_port(),
                     "vda5050": {"manufacturer": "Acme", "serial_number": "FL-07", "version": version}},
                    {"id": "fl-08", "host": "127.0.0.1", "port": free_port(),
                     "vda5050": {"manufacturer": "Acme", "serial_number": "FL-08", "version": version}},
                ],
            }
        )
    )
    topics = [f"uagv/{v['major']}/Acme/{n}/connection" for n in ("FL-07", "FL-08")]

    async def retained_state(topic: str, want: str, timeout: float) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        got: Any = None
        while loop.time() < deadline:
            raw = await mqtt_helpers.retained(broker.port, topic, timeout=0.5)
            got = json.loads(raw) if raw else None
            if got and got["connectionState"] == want:
                return got
            await asyncio.sleep(0.1)
        raise AssertionError(f"retained {topic} is {got}, want {want}")

    proc = subprocess.Popen(
        [sys.executable, "-m", "roompose.cli", "serve", "--config", str(cfg)],
        cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        for topic in topics:
            validator.validate(await retained_state(topic, "ONLINE", 60))
        # SIGKILL to the whole group: no clean shutdown, only the broker-held wills speak
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        for topic in topics:
            will = await retained_state(topic, v["broken"], 15)
            validator.validate(will)
            assert (will["manufacturer"], will["version"]) == ("Acme", v["header"])
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
