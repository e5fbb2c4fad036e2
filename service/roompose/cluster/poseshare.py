"""Latest poses between instances over PostgreSQL ``LISTEN/NOTIFY``.

The owner of a sensor sends each pose it publishes; every other instance adopts it as that
sensor's latest. Notifications are not written to a table or the WAL, so sharing costs no
database writes; they are batched (one ``NOTIFY`` per send round, payloads under the 8000-byte
limit) and arrive in commit order. A pose lost while the connection is down is simply
superseded by the next one (latest-value semantics, like the pose bus).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import Callable
from datetime import datetime
from typing import Any

from sqlalchemy.engine import make_url

from roompose.poses import PoseMessage

log = logging.getLogger("roompose.cluster")

CHANNEL = "roompose_poses"
#: PostgreSQL refuses NOTIFY payloads of 8000 bytes or more.
MAX_PAYLOAD = 7800


def asyncpg_dsn(sqlalchemy_url: str) -> str:
    url = make_url(sqlalchemy_url).set(drivername="postgresql")
    return url.render_as_string(hide_password=False)


def pack(owner: str, messages: list[dict[str, Any]], sent_wall: float) -> list[str]:
    """Pose messages as NOTIFY payloads ``{"o": owner, "t": sent, "m": [msg, ...]}``, each
    under 8000 bytes; ``t`` is the owner's wall clock when it sent them."""
    out: list[str] = []
    head = f'{json.dumps(owner)},"t":{sent_wall:.6f}'
    batch: list[str] = []
    size = 0
    for m in messages:
        item = json.dumps(m, separators=(",", ":"))
        if len(item) + len(head) + 16 > MAX_PAYLOAD:
            continue  # a pose is ~500 bytes; one this large is not a pose message
        if batch and size + len(item) + len(head) + 16 > MAX_PAYLOAD:
            out.append(f'{{"o":{head},"m":[{",".join(batch)}]}}')
            batch, size = [], 0
        batch.append(item)
        size += len(item) + 1
    if batch:
        out.append(f'{{"o":{head},"m":[{",".join(batch)}]}}')
    return out


def unpack(payload: str) -> tuple[str, float, list[dict[str, Any]]]:
    """(owner, its send time, messages) of a payload made by :func:`pack`."""
    doc = json.loads(payload)
    return str(doc["o"]), float(doc["t"]), [m for m in doc["m"] if isinstance(m, dict)]


def age_s(msg: PoseMessage, now_wall: float) -> float:
    """How old a pose message is by its ``stamp`` (0 when unparsable)."""
    try:
        stamp = datetime.fromisoformat(msg.stamp.replace("Z", "+00:00"))
    except ValueError:
        return 0.0
    return max(0.0, now_wall - stamp.timestamp())


class PoseShare:
    """Send own poses, receive the others'. ``adopt(owner, msg, age_s)`` is called per pose."""

    def __init__(self, url: str, me: str, adopt: Callable[[str, PoseMessage, float], None],
                 *, flush_every_s: float = 0.0) -> None:
        self.dsn = asyncpg_dsn(url)
        self.me = me
        self.adopt = adopt
        self.flush_every_s = flush_every_s
        self._pending: dict[str, dict[str, Any]] = {}
        self._wake = asyncio.Event()
        self.sent = 0
        self.received = 0
        self.connected = False
        self.last_error: str | None = None

    def offer(self, msg: PoseMessage) -> None:
        """Queue a pose of a sensor this instance owns (never blocks; newest per sensor)."""
        self._pending[msg.sensor] = msg.to_json()
        self._wake.set()

    def _on_notify(self, _conn: Any, _pid: int, _channel: str, payload: str) -> None:
        try:
            owner, sent, msgs = unpack(payload)
        except (ValueError, KeyError, TypeError):
            return
        if owner == self.me:
            return
        # Age since the owner published it (the owner's own "age" counts from then too), not
        # since the scan: a pose is as fresh here as there, plus the transit.
        transit = max(0.0, time.time() - sent)
        for m in msgs:
            self.received += 1
            try:
                self.adopt(owner, PoseMessage.from_json(m), transit)
            except Exception:
                log.exception("cluster: could not adopt a pose from %s", owner)

    async def run(self) -> None:
        import asyncpg

        backoff = 0.5
        while True:
            conn: Any = None
            try:
                conn = await asyncpg.connect(self.dsn, timeout=5)
                await conn.add_listener(CHANNEL, self._on_notify)
                self.connected, backoff = True, 0.5
                while True:
                    await self._wake.wait()
                    self._wake.clear()
                    await asyncio.sleep(self.flush_every_s)
                    msgs, self._pending = list(self._pending.values()), {}
                    for payload in pack(self.me, msgs, time.time()):
                        await conn.execute("SELECT pg_notify($1, $2)", CHANNEL, payload)
                    self.sent += len(msgs)
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                self.last_error = f"{type(exc).__name__}: {exc}"
                log.warning("cluster: pose sharing connection failed: %s", self.last_error)
            finally:
                self.connected = False
                if conn is not None:
                    with contextlib.suppress(Exception):
                        conn.terminate()
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2, 5.0)
