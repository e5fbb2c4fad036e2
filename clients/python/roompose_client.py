"""A small client for the roompose HTTP, WebSocket and MQTT interfaces.

REST needs only the standard library (warehouse systems that poll). The WebSocket stream needs
``websockets`` and the MQTT subscriber ``aiomqtt``; both are imported only when used.

    client = RoomposeClient("http://127.0.0.1:8350", token=None)
    for pose in client.poses():
        print(pose["sensor"], pose["x"], pose["y"], pose["theta"], pose["status"])
"""

from __future__ import annotations

import json
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import AsyncIterator
from typing import Any


class RoomposeHTTPError(Exception):
    """The service answered with an error status; ``error`` and ``detail`` come from its body."""

    def __init__(self, status: int, error: str, detail: str) -> None:
        super().__init__(f"HTTP {status} {error}: {detail}")
        self.status = status
        self.error = error
        self.detail = detail


class RoomposeClient:
    def __init__(self, base_url: str = "http://127.0.0.1:8350", token: str | None = None,
                 timeout: float = 5.0) -> None:
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.timeout = timeout

    # -- plumbing -------------------------------------------------------------------------
    def _request(self, method: str, path: str, body: Any = None) -> Any:
        return self._request_with_headers(method, path, body)[0]

    def _request_with_headers(self, method: str, path: str, body: Any = None) -> tuple[Any, Any]:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base_url + path, data=data, method=method)
        req.add_header("Accept", "application/json")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                raw = resp.read()
                headers = resp.headers
        except urllib.error.HTTPError as exc:
            try:
                err = json.loads(exc.read() or b"{}")
            except ValueError:
                err = {}
            raise RoomposeHTTPError(exc.code, str(err.get("error", exc.reason)),
                                    str(err.get("detail", ""))) from None
        return (json.loads(raw) if raw else None), headers

    # -- poses ----------------------------------------------------------------------------
    def poses(self) -> list[dict[str, Any]]:
        """The latest pose of every sensor."""
        out = self._request("GET", "/api/v1/poses")
        return list(out["poses"]) if isinstance(out, dict) and "poses" in out else list(out)

    def pose(self, sensor: str) -> dict[str, Any]:
        return dict(self._request("GET", f"/api/v1/sensors/{urllib.parse.quote(sensor)}/pose"))

    def history(self, sensor: str, since: str | None = None, limit: int = 100) -> Any:
        """One page of history: the newest ``limit`` poses, or the first ``limit`` after ``since``."""
        return self.history_page(sensor, since=since, limit=limit)[0]

    def history_page(self, sensor: str, *, since: str | None = None, after: str | None = None,
                     limit: int = 100) -> tuple[list[dict[str, Any]], str, bool]:
        """(poses oldest first, cursor for ``after`` of the next call, whether poses were lost).

        Poll with ``after=<the cursor returned last time>`` to get every pose exactly once.
        """
        q = {"limit": str(limit)} | ({"since": since} if since else {}) | (
            {"after": after} if after else {})
        path = f"/api/v1/sensors/{urllib.parse.quote(sensor)}/poses?{urllib.parse.urlencode(q)}"
        body, headers = self._request_with_headers("GET", path)
        return list(body), str(headers["X-Next-Cursor"]), headers.get("X-History-Gap") == "true"

    def set_initial_pose(self, sensor: str, x: float, y: float, theta: float) -> Any:
        return self._request("POST", f"/api/v1/sensors/{urllib.parse.quote(sensor)}/initial-pose",
                             {"x": x, "y": y, "theta": theta})

    def feed_odometry(self, sensor: str, samples: list[dict[str, Any]]) -> Any:
        """Odometry samples (docs/odometry.md: ``stamp`` and ``vx, vy, omega`` or ``x, y,
        theta``), oldest first; returns ``{accepted, rejected: {reason: n}, results}``."""
        return self._request("POST", f"/api/v1/sensors/{urllib.parse.quote(sensor)}/odometry",
                             {"samples": samples})

    # -- rooms and sensors ----------------------------------------------------------------
    def sensors(self) -> Any:
        return self._request("GET", "/api/v1/sensors")

    def upload_room(self, document: dict[str, Any]) -> Any:
        return self._request("POST", "/api/v1/rooms", document)

    def rooms(self) -> Any:
        return self._request("GET", "/api/v1/rooms")

    def room(self, ref: str) -> Any:
        """One stored room with its ``document``; ``ref`` is ``ID`` (latest) or ``ID@VERSION``."""
        return self._request("GET", f"/api/v1/rooms/{urllib.parse.quote(ref, safe='@')}")

    def room_document(self, ref: str) -> Any:
        """The plain ``roompose.room/1`` document of ``ref`` (what ``roompose localize`` reads)."""
        return self._request("GET", f"/api/v1/rooms/{urllib.parse.quote(ref, safe='@')}/document")

    def delete_room(self, ref: str) -> None:
        """Delete every version of ``ID``, or only ``ID@VERSION``."""
        self._request("DELETE", f"/api/v1/rooms/{urllib.parse.quote(ref, safe='@')}")

    def activate_room(self, sensor: str, room_id: str) -> Any:
        return self._request("PUT", f"/api/v1/sensors/{urllib.parse.quote(sensor)}/room",
                             {"room_id": room_id})

    # -- surveys --------------------------------------------------------------------------
    def start_survey(self, sensor: str, name: str) -> Any:
        return self._request("POST", "/api/v1/surveys", {"sensor": sensor, "name": name})

    def survey(self, survey_id: str) -> Any:
        return self._request("GET", f"/api/v1/surveys/{urllib.parse.quote(str(survey_id))}")

    def surveys(self, *, sensor: str | None = None, state: str | None = None,
                limit: int = 100) -> Any:
        """Surveys newest first, e.g. ``state="recording"`` for one started elsewhere."""
        q = {"limit": str(limit)} | ({"sensor": sensor} if sensor else {}) | (
            {"state": state} if state else {})
        return self._request("GET", f"/api/v1/surveys?{urllib.parse.urlencode(q)}")

    def finish_survey(self, survey_id: str) -> Any:
        return self._request("POST", f"/api/v1/surveys/{urllib.parse.quote(str(survey_id))}/finish")

    def cancel_survey(self, survey_id: str) -> Any:
        return self._request("POST", f"/api/v1/surveys/{urllib.parse.quote(str(survey_id))}/cancel")

    # -- streams --------------------------------------------------------------------------
    async def stream(self, sensor: str | None = None) -> AsyncIterator[dict[str, Any]]:
        """Pose messages from the WebSocket as they are produced."""
        import websockets

        ws_url = self.base_url.replace("http", "ws", 1) + "/api/v1/ws/poses"
        if sensor:
            ws_url += "?" + urllib.parse.urlencode({"sensor": sensor})
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else None
        async with websockets.connect(ws_url, additional_headers=headers) as ws:
            async for raw in ws:
                yield json.loads(raw)


async def mqtt_visualization(host: str = "127.0.0.1", port: int = 1883,
                             topic: str = "+/v2/+/+/visualization") -> AsyncIterator[dict[str, Any]]:
    """VDA 5050 visualization messages, as an AGV controller would receive them."""
    import aiomqtt

    async with aiomqtt.Client(host, port) as client:
        await client.subscribe(topic)
        async for message in client.messages:
            yield json.loads(bytes(message.payload))  # type: ignore[arg-type]


if __name__ == "__main__":
    import sys

    c = RoomposeClient(sys.argv[1] if len(sys.argv) > 1 else "http://127.0.0.1:8350")
    print(json.dumps(c.poses(), indent=2))
