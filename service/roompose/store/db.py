"""The room store: rooms and their versions, surveys, active room and last good pose per sensor.

SQLAlchemy 2 async Core on SQLite (file, WAL) or PostgreSQL (asyncpg). Every write is one
transaction, so a failed upload or survey leaves the previously stored room untouched.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import re
import secrets
import unicodedata
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from sqlalchemy import delete, event, func, insert, select, text, update
from sqlalchemy.engine import make_url
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.ext.asyncio import AsyncConnection, AsyncEngine, create_async_engine

from roompose.core.room import Room, parse_room, room_to_doc
from roompose.errors import Conflict, InputError, NotFound, RoomposeError
from roompose.store import schema as t
from roompose.store.cache import RoomCache

SURVEY_STATES = ("recording", "building", "done", "failed", "cancelled")
_SLUG = re.compile(r"[^a-z0-9_.-]+")
MAX_VERSION = 2**31 - 1
#: pg_advisory_xact_lock key serialising schema creation (any constant unique to roompose).
SCHEMA_LOCK_KEY = 0x524F4F4D504F5345 - 2**63
#: Connections one instance keeps to a server database, and how many more it may open at a peak.
#: A fleet sizes PostgreSQL's ``max_connections`` from them (docs/scaling.md): every instance
#: holds at most ``SERVER_POOL_SIZE + SERVER_POOL_OVERFLOW`` of the store's connections, plus
#: the cluster's one ``LISTEN`` connection; a request past that waits for one to come back.
SERVER_POOL_SIZE = 5
SERVER_POOL_OVERFLOW = 5


log = logging.getLogger("roompose.store")


def one_line(exc: BaseException) -> str:
    """A driver error as one short line (SQLAlchemy appends SQL and a help link)."""
    text = " ".join(str(getattr(exc, "orig", None) or exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text[:200]}"


class StoreError(RoomposeError):
    """The database is unusable (wrong schema version, unreachable)."""


def _survey_record(m: Any) -> SurveyRecord:
    return SurveyRecord(
        m["id"], m["sensor"], m["name"], m["state"], int(m["frames"]), float(m["coverage"]),
        float(m["progress"]), m["room_id"], m["error"],
        _aware(m["created"]) or now_utc(), _aware(m["updated"]) or now_utc(),
    )


def now_utc() -> datetime:
    return datetime.now(UTC)


def _aware(d: datetime | None) -> datetime | None:
    # SQLite hands back naive datetimes; everything stored is UTC.
    if d is None:
        return None
    return d if d.tzinfo is not None else d.replace(tzinfo=UTC)


def room_slug(name: str) -> str:
    """The room id a document's name maps to (``Hall A`` → ``hall-a``, ``Café`` → ``cafe``).

    Accents are folded to ASCII. A name with nothing left after that (``房间``, ``🏭``) gets
    ``room-`` and a digest of the name, so two such names never share an id; a name whose
    slug is already taken by a differently named room is refused by :meth:`RoomStore.put_room`.
    """
    folded = unicodedata.normalize("NFKD", name.strip()).encode("ascii", "ignore").decode()
    slug = _SLUG.sub("-", folded.lower()).strip("-.")[:120]
    if not slug or not any(c.isalnum() for c in slug):
        digest = hashlib.sha256(name.strip().encode("utf-8", "surrogatepass")).hexdigest()[:12]
        return f"room-{digest}"
    return slug


def canonical_checksum(doc: dict[str, Any]) -> str:
    blob = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()


def split_room_ref(ref: str) -> tuple[str, int | None]:
    """``hall-a`` → (hall-a, None = latest); ``hall-a@3`` → (hall-a, 3)."""
    if "@" in ref:
        rid, _, ver = ref.rpartition("@")
        # Versions are 32-bit in the store; a longer number is a bad reference, not a 500.
        if ver.isascii() and ver.isdigit() and len(ver) <= 10 and 1 <= int(ver) <= MAX_VERSION:
            return rid, int(ver)
        raise InputError(f"bad room reference {ref!r}; use ID or ID@VERSION (1..{MAX_VERSION})")
    return ref, None


#: Documents with more numbers than this are validated in a thread, so a large upload does
#: not hold the event loop (small ones are faster inline than a thread hop).
_INLINE_VALUES = 2_000


def _validate_sync(doc: Any) -> tuple[Room, dict[str, Any], str]:
    room = parse_room(doc)
    norm = room_to_doc(room)
    return room, norm, canonical_checksum(norm)


def _size_hint(doc: Any) -> int:
    if not isinstance(doc, dict):
        return 0
    n = 0
    walls = doc.get("walls")
    for w in walls[:10_000] if isinstance(walls, list) else ():
        v = w.get("polyline") if isinstance(w, dict) else w
        n += len(v) if isinstance(v, list) else 1
    pts = doc.get("points")
    n += len(pts) if isinstance(pts, list) else 0
    # Free-form parts are walked value by value; their size is unknown without walking them.
    return n + (_INLINE_VALUES if doc.get("meta") or doc.get("corner_model") else 0)


async def validate_room_doc(doc: Any) -> tuple[Room, dict[str, Any], str]:
    """Parse, normalise and checksum a room document; off the event loop when it is large."""
    if _size_hint(doc) > _INLINE_VALUES:
        return await asyncio.to_thread(_validate_sync, doc)
    return _validate_sync(doc)


@dataclass(frozen=True, slots=True)
class StoredRoom:
    id: str
    name: str
    version: int
    checksum: str
    created: datetime
    source: str

    @property
    def ref(self) -> str:
        return f"{self.id}@{self.version}"


@dataclass(frozen=True, slots=True)
class SurveyRecord:
    id: str
    sensor: str
    name: str
    state: str
    frames: int
    coverage: float
    progress: float
    room_id: str | None
    error: str | None
    created: datetime
    updated: datetime


@dataclass(frozen=True, slots=True)
class SensorRecord:
    sensor: str
    room_id: str | None
    room_version: int | None
    pose: tuple[float, float, float] | None
    pose_room: str | None
    pose_stamp: datetime | None


class RoomStore:
    """Async facade over the SQL tables. ``await open()`` creates the schema if needed."""

    def __init__(self, url: str, *, cache_size: int = 16) -> None:
        self.url = url
        self.cache = RoomCache(cache_size)
        self._engine: AsyncEngine | None = None
        # Version numbering is read-then-write: serialise it within this process (SQLite has
        # no row locks); across processes the primary key catches collisions (retry).
        self._room_lock = asyncio.Lock()
        self.healthy = True
        self.health_reason = "ok"

    # --- lifecycle ---------------------------------------------------------------------

    @property
    def engine(self) -> AsyncEngine:
        if self._engine is None:
            raise StoreError("the store is not open")
        return self._engine

    @property
    def dialect(self) -> str:
        return make_url(self.url).get_backend_name()

    async def open(self) -> None:
        url = make_url(self.url)
        kwargs: dict[str, Any] = {}
        if url.get_backend_name() == "sqlite":
            db = url.database
            if db and db != ":memory:":
                Path(db).parent.mkdir(parents=True, exist_ok=True)
        else:
            kwargs.update(pool_size=SERVER_POOL_SIZE, max_overflow=SERVER_POOL_OVERFLOW,
                          pool_pre_ping=True)
        engine = create_async_engine(self.url, **kwargs)
        if url.get_backend_name() == "sqlite":

            @event.listens_for(engine.sync_engine, "connect")
            def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
                cur = dbapi_conn.cursor()
                cur.execute("PRAGMA journal_mode=WAL")
                cur.execute("PRAGMA foreign_keys=ON")
                cur.execute("PRAGMA busy_timeout=5000")
                cur.execute("PRAGMA synchronous=NORMAL")
                cur.close()

        self._engine = engine
        try:
            await self._ensure_schema()
        except Exception:
            await engine.dispose()
            self._engine = None
            raise

    async def _ensure_schema(self) -> None:
        """Create the tables that are missing (all of them in a new or dropped database)."""
        async with self.engine.begin() as conn:
            if conn.dialect.name == "postgresql":
                # Instances starting together on an empty database would race on CREATE TABLE.
                await conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": SCHEMA_LOCK_KEY})
            await conn.run_sync(t.metadata.create_all)
            row = (
                await conn.execute(select(t.meta.c.value).where(t.meta.c.key == "schema_version"))
            ).first()
            if row is None:
                await conn.execute(
                    insert(t.meta).values(key="schema_version", value=str(t.SCHEMA_VERSION))
                )
            elif int(row[0]) > t.SCHEMA_VERSION:
                raise StoreError(
                    f"the database has schema version {row[0]}, newer than this roompose "
                    f"({t.SCHEMA_VERSION}); upgrade roompose"
                )

    async def check(self, timeout: float = 3.0) -> bool:
        """Probe the database for ``/readyz``; recreate the schema if the tables are gone.

        Sets :attr:`healthy` and :attr:`health_reason`. Connections are re-established by the
        pool (pre-ping), so a database that comes back is used again without a restart.
        """
        try:
            async with asyncio.timeout(timeout):
                try:
                    async with self.engine.connect() as conn:
                        await conn.execute(
                            select(t.meta.c.value).where(t.meta.c.key == "schema_version")
                        )
                except SQLAlchemyError:
                    # Unreachable, or reachable without our tables (dropped and recreated):
                    # creating the schema succeeds only in the second case.
                    await self._ensure_schema()
                    log.warning("store: the schema was missing and has been recreated")
            self.healthy, self.health_reason = True, "ok"
        except Exception as exc:
            self.healthy = False
            self.health_reason = f"database unavailable: {one_line(exc)}"
        return self.healthy

    async def close(self) -> None:
        if self._engine is not None:
            await self._engine.dispose()
            self._engine = None

    async def ping(self) -> bool:
        try:
            async with self.engine.connect() as conn:
                await conn.execute(select(1))
            return True
        except Exception:
            return False

    async def schema_version(self) -> int:
        async with self.engine.connect() as conn:
            v = await conn.scalar(select(t.meta.c.value).where(t.meta.c.key == "schema_version"))
        return int(v or 0)

    # --- rooms -------------------------------------------------------------------------

    async def put_room(
        self,
        doc: Any,
        *,
        room_id: str | None = None,
        source: str = "upload",
        survey_id: str | None = None,
    ) -> StoredRoom:
        """Validate and store ``doc`` as the next version of its room (id from its name).

        Raises :class:`RoomValidationError` before anything is written.
        """
        room, norm, checksum = await validate_room_doc(doc)
        rid = room_id or room_slug(room.name)
        when = now_utc()
        for attempt in range(8):
            try:
                async with self._room_lock, self.engine.begin() as conn:
                    version = await self._bump_room_row(
                        conn, rid, room.name, when, name_from_id=room_id is None)
                    await conn.execute(
                        insert(t.room_versions).values(
                            room_id=rid,
                            version=version,
                            document=norm,
                            checksum=checksum,
                            source=source,
                            created=when,
                        )
                    )
                    if survey_id is not None:
                        await self._finish_survey_with(conn, survey_id, f"{rid}@{version}", when)
                break
            except IntegrityError:
                # Two writers (other instances on a shared PostgreSQL) took the same next
                # version: the loser retries on top of the winner's.
                await asyncio.sleep(0.01 * (attempt + 1) * (1 + secrets.randbelow(4)))
                continue
        else:
            raise Conflict(f"room {rid!r} is being written concurrently; retry")
        self.cache.put(checksum, room)
        return StoredRoom(rid, room.name, version, checksum, when, source)

    async def _bump_room_row(
        self, conn: AsyncConnection, rid: str, name: str, when: datetime, *, name_from_id: bool
    ) -> int:
        """Create the room's row (version 1) or advance it to the next version, locked for the
        transaction; returns that version. ``name_from_id``: the id was derived from ``name``."""
        cur = (
            await conn.execute(
                select(t.rooms.c.version).where(t.rooms.c.id == rid).with_for_update()
            )
        ).first()
        if cur is None:
            await conn.execute(
                insert(t.rooms).values(id=rid, name=name, version=1, created=when, updated=when)
            )
            return 1
        if name_from_id:
            # The id comes from the name: a different name mapping to the same id
            # (``Hall A`` / ``hall-a``) must not silently become its next version.
            held = await conn.scalar(select(t.rooms.c.name).where(t.rooms.c.id == rid))
            if held is not None and held != name:
                raise Conflict(
                    f"the name {name!r} maps to room id {rid!r}, which the room "
                    f"named {held!r} already uses; upload under that exact name to "
                    "add a version, or choose a distinct name"
                )
        version = int(cur[0]) + 1
        await conn.execute(
            update(t.rooms)
            .where(t.rooms.c.id == rid)
            .values(version=version, name=name, updated=when)
        )
        return version

    @staticmethod
    async def _finish_survey_with(
        conn: AsyncConnection, survey_id: str, room_ref: str, when: datetime
    ) -> None:
        """Mark the survey that produced the room ``room_ref`` (``id@version``) done."""
        res = await conn.execute(
            update(t.surveys)
            .where(t.surveys.c.id == survey_id)
            .values(state="done", progress=1.0, room_id=room_ref, updated=when)
        )
        if res.rowcount == 0:
            raise NotFound(f"survey {survey_id!r} not found")

    async def put_room_version(
        self, doc: Any, *, room_id: str, version: int, source: str
    ) -> StoredRoom:
        """Validate and store ``doc`` as exactly ``room_id@version`` (VDA 5050 map download).

        :class:`Conflict` when that version exists already (the fleet manager deletes it first);
        the room's latest version becomes the highest one stored.
        """
        if not 1 <= version <= MAX_VERSION:
            raise InputError(f"bad room version {version}; versions are 1..{MAX_VERSION}")
        room, norm, checksum = await validate_room_doc(doc)
        when = now_utc()
        try:
            async with self._room_lock, self.engine.begin() as conn:
                cur = (
                    await conn.execute(
                        select(t.rooms.c.version).where(t.rooms.c.id == room_id).with_for_update()
                    )
                ).first()
                if cur is None:
                    await conn.execute(
                        insert(t.rooms).values(
                            id=room_id, name=room.name, version=version, created=when, updated=when
                        )
                    )
                else:
                    taken = await conn.scalar(
                        select(func.count()).where(
                            (t.room_versions.c.room_id == room_id)
                            & (t.room_versions.c.version == version)
                        )
                    )
                    if taken:
                        raise Conflict(f"room {room_id}@{version} is stored already")
                    if version > int(cur[0]):
                        await conn.execute(
                            update(t.rooms)
                            .where(t.rooms.c.id == room_id)
                            .values(version=version, name=room.name, updated=when)
                        )
                await conn.execute(
                    insert(t.room_versions).values(
                        room_id=room_id,
                        version=version,
                        document=norm,
                        checksum=checksum,
                        source=source,
                        created=when,
                    )
                )
        except IntegrityError:
            # another instance on a shared PostgreSQL stored the same version first
            raise Conflict(f"room {room_id}@{version} is stored already") from None
        self.cache.put(checksum, room)
        return StoredRoom(room_id, room.name, version, checksum, when, source)

    async def delete_room_version(self, room_id: str, version: int) -> None:
        """Delete one stored version; :class:`Conflict` while a sensor has it active.

        The room's latest version falls back to the highest one left; the room itself goes
        with its last version.
        """
        async with self._room_lock, self.engine.begin() as conn:
            exists = await conn.scalar(
                select(func.count()).where(
                    (t.room_versions.c.room_id == room_id) & (t.room_versions.c.version == version)
                )
            )
            if not exists:
                raise NotFound(f"room {room_id}@{version} not found")
            users = (
                await conn.execute(
                    select(t.sensor_state.c.sensor).where(
                        (t.sensor_state.c.room_id == room_id)
                        & (t.sensor_state.c.room_version == version)
                    )
                )
            ).all()
            if users:
                names = ", ".join(sorted(r[0] for r in users))
                raise Conflict(f"room {room_id}@{version} is active for sensor(s) {names}")
            await conn.execute(
                delete(t.room_versions).where(
                    (t.room_versions.c.room_id == room_id) & (t.room_versions.c.version == version)
                )
            )
            left = await conn.scalar(
                select(func.max(t.room_versions.c.version)).where(
                    t.room_versions.c.room_id == room_id
                )
            )
            if left is None:
                await conn.execute(delete(t.rooms).where(t.rooms.c.id == room_id))
            else:
                await conn.execute(
                    update(t.rooms)
                    .where(t.rooms.c.id == room_id)
                    .values(version=int(left), updated=now_utc())
                )

    async def ensure_room(self, doc: Any, *, room_id: str, source: str) -> StoredRoom:
        """The stored version of ``room_id`` with exactly this document, storing it if new."""
        _room, norm, checksum = await validate_room_doc(doc)
        try:
            versions = await self.room_versions(room_id)
        except NotFound:
            versions = []
        for v in reversed(versions):
            if v.checksum == checksum:
                return v
        return await self.put_room(norm, room_id=room_id, source=source)

    async def list_rooms(self) -> list[StoredRoom]:
        q = (
            select(
                t.rooms.c.id,
                t.rooms.c.name,
                t.rooms.c.version,
                t.room_versions.c.checksum,
                t.room_versions.c.created,
                t.room_versions.c.source,
            )
            .join(
                t.room_versions,
                (t.room_versions.c.room_id == t.rooms.c.id)
                & (t.room_versions.c.version == t.rooms.c.version),
            )
            .order_by(t.rooms.c.id)
        )
        async with self.engine.connect() as conn:
            rows = (await conn.execute(q)).all()
        return [StoredRoom(r[0], r[1], int(r[2]), r[3], _aware(r[4]) or now_utc(), r[5]) for r in rows]

    async def all_room_versions(self, limit: int = 1000) -> list[tuple[str, int]]:
        """(room id, version) of every stored version, by id then version (at most ``limit``)."""
        q = (
            select(t.room_versions.c.room_id, t.room_versions.c.version)
            .order_by(t.room_versions.c.room_id, t.room_versions.c.version)
            .limit(limit)
        )
        async with self.engine.connect() as conn:
            rows = (await conn.execute(q)).all()
        return [(str(r[0]), int(r[1])) for r in rows]

    async def room_versions(self, room_id: str) -> list[StoredRoom]:
        q = (
            select(
                t.room_versions.c.version,
                t.room_versions.c.checksum,
                t.room_versions.c.created,
                t.room_versions.c.source,
                t.rooms.c.name,
            )
            .join(t.rooms, t.rooms.c.id == t.room_versions.c.room_id)
            .where(t.room_versions.c.room_id == room_id)
            .order_by(t.room_versions.c.version)
        )
        async with self.engine.connect() as conn:
            rows = (await conn.execute(q)).all()
        if not rows:
            raise NotFound(f"room {room_id!r} not found")
        return [StoredRoom(room_id, r[4], int(r[0]), r[1], _aware(r[2]) or now_utc(), r[3]) for r in rows]

    async def get_room(
        self, room_id: str, version: int | None = None
    ) -> tuple[StoredRoom, dict[str, Any]]:
        """The stored document of ``room_id`` (latest version unless given)."""
        async with self.engine.connect() as conn:
            head = (
                await conn.execute(
                    select(t.rooms.c.name, t.rooms.c.version).where(t.rooms.c.id == room_id)
                )
            ).first()
            if head is None:
                raise NotFound(f"room {room_id!r} not found")
            ver = int(head[1]) if version is None else version
            row = (
                await conn.execute(
                    select(
                        t.room_versions.c.document,
                        t.room_versions.c.checksum,
                        t.room_versions.c.created,
                        t.room_versions.c.source,
                    ).where(
                        (t.room_versions.c.room_id == room_id) & (t.room_versions.c.version == ver)
                    )
                )
            ).first()
        if row is None:
            raise NotFound(f"room {room_id!r} has no version {ver}")
        doc = row[0] if isinstance(row[0], dict) else json.loads(row[0])
        return StoredRoom(room_id, head[0], ver, row[1], _aware(row[2]) or now_utc(), row[3]), doc

    async def load_room(self, room_id: str, version: int | None = None) -> tuple[StoredRoom, Room]:
        """The parsed :class:`Room`, from the in-memory cache when its checksum is known."""
        info, doc = await self.get_room(room_id, version)
        room = self.cache.get(info.checksum)
        if room is None:
            room = parse_room(doc)
            self.cache.put(info.checksum, room)
        return info, room

    async def delete_room(self, room_id: str) -> None:
        """Delete a room and all its versions; :class:`Conflict` while a sensor has it active."""
        async with self.engine.begin() as conn:
            exists = await conn.scalar(select(func.count()).where(t.rooms.c.id == room_id))
            if not exists:
                raise NotFound(f"room {room_id!r} not found")
            users = (
                await conn.execute(
                    select(t.sensor_state.c.sensor).where(t.sensor_state.c.room_id == room_id)
                )
            ).all()
            if users:
                names = ", ".join(sorted(r[0] for r in users))
                raise Conflict(f"room {room_id!r} is active for sensor(s) {names}")
            await conn.execute(delete(t.room_versions).where(t.room_versions.c.room_id == room_id))
            await conn.execute(delete(t.rooms).where(t.rooms.c.id == room_id))

    # --- sensors -----------------------------------------------------------------------

    async def _upsert_sensor(self, conn: AsyncConnection, sensor: str, **values: Any) -> None:
        values["updated"] = now_utc()
        res = await conn.execute(
            update(t.sensor_state).where(t.sensor_state.c.sensor == sensor).values(**values)
        )
        if res.rowcount == 0:
            try:
                # A savepoint: another instance may insert the same sensor's row between the
                # update and this insert (several instances starting on one database).
                async with conn.begin_nested():
                    await conn.execute(insert(t.sensor_state).values(sensor=sensor, **values))
            except IntegrityError:
                await conn.execute(
                    update(t.sensor_state).where(t.sensor_state.c.sensor == sensor).values(**values)
                )

    async def set_active_room(self, sensor: str, room_id: str | None, version: int | None) -> None:
        async with self.engine.begin() as conn:
            if room_id is not None:
                ok = await conn.scalar(
                    select(func.count()).where(
                        (t.room_versions.c.room_id == room_id)
                        & (t.room_versions.c.version == version)
                    )
                )
                if not ok:
                    raise NotFound(f"room {room_id}@{version} not found")
            await self._upsert_sensor(conn, sensor, room_id=room_id, room_version=version)

    async def release_sensors_except(self, sensors: list[str]) -> int:
        """Clear the active room of sensors no longer configured (so their rooms can go)."""
        async with self.engine.begin() as conn:
            res = await conn.execute(
                update(t.sensor_state)
                .where(t.sensor_state.c.sensor.not_in(sensors) & t.sensor_state.c.room_id.is_not(None))
                .values(room_id=None, room_version=None, updated=now_utc())
            )
        return int(res.rowcount or 0)

    async def save_pose(
        self, sensor: str, x: float, y: float, theta: float, room_ref: str | None, stamp: datetime
    ) -> None:
        async with self.engine.begin() as conn:
            await self._upsert_sensor(
                conn, sensor, pose_x=x, pose_y=y, pose_theta=theta, pose_room=room_ref, pose_stamp=stamp
            )

    async def sensor_record(self, sensor: str) -> SensorRecord | None:
        async with self.engine.connect() as conn:
            r = (
                await conn.execute(select(t.sensor_state).where(t.sensor_state.c.sensor == sensor))
            ).first()
        if r is None:
            return None
        m = r._mapping
        pose = None
        if m["pose_x"] is not None:
            pose = (float(m["pose_x"]), float(m["pose_y"]), float(m["pose_theta"]))
        return SensorRecord(
            sensor, m["room_id"], m["room_version"], pose, m["pose_room"], _aware(m["pose_stamp"])
        )

    # --- surveys -----------------------------------------------------------------------

    async def create_survey(self, sensor: str, name: str) -> SurveyRecord:
        sid = "s-" + secrets.token_hex(6)
        when = now_utc()
        async with self.engine.begin() as conn:
            await conn.execute(
                insert(t.surveys).values(
                    id=sid,
                    sensor=sensor,
                    name=name,
                    state="recording",
                    frames=0,
                    coverage=0.0,
                    progress=0.0,
                    created=when,
                    updated=when,
                )
            )
        return SurveyRecord(sid, sensor, name, "recording", 0, 0.0, 0.0, None, None, when, when)

    async def update_survey(self, survey_id: str, **values: Any) -> None:
        if "state" in values and values["state"] not in SURVEY_STATES:
            raise ValueError(f"bad survey state {values['state']!r}")
        values["updated"] = now_utc()
        async with self.engine.begin() as conn:
            res = await conn.execute(
                update(t.surveys).where(t.surveys.c.id == survey_id).values(**values)
            )
            if res.rowcount == 0:
                raise NotFound(f"survey {survey_id!r} not found")

    async def finish_survey_with_room(self, survey_id: str, doc: dict[str, Any]) -> StoredRoom:
        """Store the built room and mark the survey done, in one transaction."""
        return await self.put_room(doc, source="survey", survey_id=survey_id)

    async def get_survey(self, survey_id: str) -> SurveyRecord:
        async with self.engine.connect() as conn:
            r = (await conn.execute(select(t.surveys).where(t.surveys.c.id == survey_id))).first()
        if r is None:
            raise NotFound(f"survey {survey_id!r} not found")
        return _survey_record(r._mapping)

    async def list_surveys(
        self, *, sensor: str | None = None, states: tuple[str, ...] = (), limit: int = 100
    ) -> list[SurveyRecord]:
        """Surveys newest first, optionally of one sensor and in some states."""
        q = select(t.surveys).order_by(t.surveys.c.created.desc(), t.surveys.c.id.desc())
        if sensor is not None:
            q = q.where(t.surveys.c.sensor == sensor)
        if states:
            q = q.where(t.surveys.c.state.in_(states))
        async with self.engine.connect() as conn:
            rows = (await conn.execute(q.limit(limit))).all()
        return [_survey_record(r._mapping) for r in rows]

    async def abandon_open_surveys(self) -> int:
        """Surveys left recording/building by a previous run can never finish: mark them failed."""
        async with self.engine.begin() as conn:
            res = await conn.execute(
                update(t.surveys)
                .where(t.surveys.c.state.in_(("recording", "building")))
                .values(state="failed", error="the service restarted during the survey", updated=now_utc())
            )
        return int(res.rowcount or 0)
