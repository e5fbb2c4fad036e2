"""Surveys over HTTP: record a sensor's frames, then build the reference room off the loop.

States: ``recording`` → (finish) ``building`` → ``done`` (room stored, ``room_id`` set) or
``failed``; ``cancelled`` from recording or building. A sensor that disconnects while recording
fails the survey: a reference room must come from one continuous drive. The build runs in its
own spawned process, so tracking of every sensor goes on while it works; the built room and
the survey's ``done`` are written in one transaction.
"""

from __future__ import annotations

import asyncio
import builtins  # SurveyManager.list shadows the builtin in its method annotations
import contextlib
import logging
import multiprocessing as mp
import signal
import time
from dataclasses import dataclass, field
from datetime import datetime
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import TYPE_CHECKING, Any, Literal

from roompose.errors import Conflict, DecodeError, InputError, NotFound
from roompose.poses import iso_utc
from roompose.runtime import workers as W
from roompose.runtime.orphan import die_with_parent
from roompose.runtime.pipeline import SensorPipeline
from roompose.runtime.sensor import ReceivedFrame
from roompose.store import RoomStore

if TYPE_CHECKING:
    from roompose.core.survey.stage import Stage

    #: A build's stage: waiting for a builder slot, then the survey's own stages.
    BuildStage = Stage | Literal["queued"]

log = logging.getLogger("roompose.surveys")

#: Frames of a good exploratory drive (80 s at 8 Hz, like the paper's survey); coverage is
#: the recorded share of it.
RECOMMENDED_FRAMES = 640
MIN_FRAMES = 8


def _build_main(conn: Connection, packed: list[W.ScanWire], name: str) -> None:
    """Survey-builder process: scans in, progress messages and a room document out."""
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops (kills) the builder
    try:
        from roompose.core.room import room_to_doc
        from roompose.core.survey import STAGES, SurveyProgress, survey

        scans = [W.unpack_scan(p) for p in packed]

        def progress(p: SurveyProgress) -> None:
            # Stage share plus the share of frames done in it: a monotone 0..1 for the operator.
            k = STAGES.index(p.stage)
            within = p.frames_aligned / p.frames_total if p.frames_total else 0.0
            frac = (k + min(1.0, within)) / len(STAGES)
            with contextlib.suppress(Exception):
                conn.send(("progress", (frac, float(p.coverage), str(p.stage))))

        result = survey(scans, name, progress=progress)
        conn.send(("done", (room_to_doc(result.room), drive_path(result.poses[:, :2]))))
    except BaseException as exc:
        with contextlib.suppress(Exception):
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


#: Points of a survey's drive path kept for the map (decimated beyond).
MAX_DRIVE_POINTS = 2_000
#: A live drive point is kept once the vehicle has moved this far from the last one.
DRIVE_STEP_M = 0.1


def drive_path(xy: Any) -> list[tuple[float, float]]:
    """(n, 2) positions → at most ``MAX_DRIVE_POINTS`` of them, evenly spaced, mm resolution."""
    n = len(xy)
    step = max(1, -(-n // MAX_DRIVE_POINTS))
    return [(round(float(x), 3), round(float(y), 3)) for x, y in xy[::step]]


@dataclass
class _Survey:
    id: str
    sensor: str
    name: str
    state: str = "recording"
    #: Recorded scans, packed (float32 ranges) as they arrive: half the memory of Scans.
    frames: list[W.ScanWire] = field(default_factory=list)
    n_frames: int = 0  # recorded; kept when the scans are released
    progress: float = 0.0
    room_id: str | None = None
    error: str | None = None
    process: Any = None
    task: asyncio.Task[None] | None = None
    was_connected: bool = False
    built_coverage: float | None = None
    stage: BuildStage | None = None
    #: Where the vehicle drove, and the room (``ID@VERSION``) whose frame that is: while
    #: recording, the sensor's own poses in its active room (empty without one); once built,
    #: the builder's frame poses in the new room.
    drive: list[tuple[float, float]] = field(default_factory=list)
    drive_room: str | None = None


class SurveyManager:
    #: Builds running at once; more wait their turn in state `building` (stage `queued`).
    #: Each takes a core and up to ~200 MB: six at once took 1.1 GB and starved REST.
    MAX_BUILDS = 2

    def __init__(
        self,
        store: RoomStore,
        pipelines: dict[str, SensorPipeline],
        max_frames: int,
        *,
        builder_deadline_s: float = 600.0,
    ) -> None:
        self.store = store
        self.pipelines = pipelines
        self.max_frames = max_frames
        self.builder_deadline_s = builder_deadline_s
        self._builds = asyncio.Semaphore(self.MAX_BUILDS)
        self._active: dict[str, _Survey] = {}  # survey id -> live survey
        self._ended: dict[str, float] = {}  # survey id -> when it was first seen finished
        self._by_sensor: dict[str, str] = {}
        self._ctx = mp.get_context("spawn")
        for p in pipelines.values():
            p.frame_taps.append(self._tap)

    # --- recording ------------------------------------------------------------------------

    def _tap(self, sensor: str, frame: ReceivedFrame) -> None:
        sid = self._by_sensor.get(sensor)
        if sid is None:
            return
        s = self._active[sid]
        if s.state == "recording" and len(s.frames) < self.max_frames:
            try:
                scan = frame.scan
            except DecodeError:
                return  # a malformed answer: the pipeline counts it (undecodable)
            s.frames.append(W.pack_scan(scan))
            s.n_frames += 1
            s.was_connected = True
            self._track_drive(s)

    def _track_drive(self, s: _Survey) -> None:
        msg = self.pipelines[s.sensor].current_pose()
        pos = msg.position() if msg is not None else None
        if msg is None or pos is None or msg.room_id is None or msg.status == "stale":
            return
        if s.drive_room != msg.room_id:  # first pose, or the sensor switched rooms
            s.drive, s.drive_room = [], msg.room_id
        if len(s.drive) >= MAX_DRIVE_POINTS:
            return
        if s.drive:
            lx, ly = s.drive[-1]
            if (pos[0] - lx) ** 2 + (pos[1] - ly) ** 2 < DRIVE_STEP_M**2:
                return
        s.drive.append((round(pos[0], 3), round(pos[1], 3)))

    #: Seconds a finished survey stays in memory (its full live view) before only the stored
    #: record answers: without this, every survey ever run stayed in ``_active``.
    KEEP_FINISHED_S = 600.0

    def watch(self) -> None:
        """Called periodically: fail recording surveys whose sensor dropped its session, and
        forget finished ones after ``KEEP_FINISHED_S``."""
        now = time.monotonic()
        for sid, s in list(self._active.items()):
            if s.state in ("done", "failed", "cancelled") and (s.task is None or s.task.done()):
                first = self._ended.setdefault(sid, now)
                if now - first > self.KEEP_FINISHED_S:
                    del self._active[sid]
                    del self._ended[sid]
                continue
            if s.state != "recording":
                continue
            connected = self.pipelines[s.sensor].connected()
            if connected:
                s.was_connected = True
            elif s.was_connected:
                s.state = "failed"
                s.error = f"sensor {s.sensor} disconnected during the survey"
                s.frames.clear()
                self._by_sensor.pop(s.sensor, None)
                asyncio.get_running_loop().create_task(self._persist(s))

    async def _persist(self, s: _Survey) -> None:
        try:
            await self.store.update_survey(
                s.id, state=s.state, frames=s.n_frames, coverage=self._coverage(s),
                progress=s.progress, error=s.error,
            )
        except Exception:
            log.exception("survey %s: could not persist its state", s.id)

    @staticmethod
    def _coverage(s: _Survey) -> float:
        # Always the recorded share of a recommended drive: it used to switch to the boundary
        # share once the builder reported (0.48 of the drive became 1.0), one name for two
        # measures. The boundary share is `boundary_coverage`.
        return round(min(1.0, s.n_frames / RECOMMENDED_FRAMES), 4)

    # --- API ------------------------------------------------------------------------------

    async def start(self, sensor: str, name: str) -> dict[str, Any]:
        if sensor not in self.pipelines:
            raise NotFound(f"sensor {sensor!r} not found")
        if not name.strip():
            raise InputError("the survey needs a non-empty room name")
        if sensor in self._by_sensor:
            raise Conflict(f"sensor {sensor!r} is already recording survey {self._by_sensor[sensor]}")
        rec = await self.store.create_survey(sensor, name)
        s = _Survey(rec.id, sensor, name, was_connected=self.pipelines[sensor].connected())
        self._active[rec.id] = s
        self._by_sensor[sensor] = rec.id
        return self.view(s)

    def _live(self, survey_id: str) -> _Survey | None:
        return self._active.get(survey_id)

    async def get(self, survey_id: str) -> dict[str, Any]:
        s = self._live(survey_id)
        if s is not None:
            return self.view(s)
        return self._stored_view(await self.store.get_survey(survey_id))

    async def list(
        self, *, sensor: str | None = None, states: tuple[str, ...] = (), limit: int = 100
    ) -> list[dict[str, Any]]:
        """Surveys newest first; a live one shows its live counters (the row lags them)."""
        recs = await self.store.list_surveys(sensor=sensor, states=states, limit=limit)
        out = []
        for rec in recs:
            s = self._live(rec.id)
            view = self.view(s, rec.created) if s is not None else self._stored_view(rec)
            if not states or view["state"] in states:
                out.append(view)
        return out

    @staticmethod
    def _stored_view(rec: Any) -> dict[str, Any]:
        return {
            "id": rec.id, "sensor": rec.sensor, "name": rec.name, "state": rec.state,
            "frames": rec.frames, "coverage": rec.coverage, "progress": rec.progress,
            "room_id": rec.room_id, "error": rec.error, "created": _iso(rec.created),
        }

    def view(self, s: _Survey, created: Any = None) -> dict[str, Any]:
        return {
            "id": s.id, "sensor": s.sensor, "name": s.name, "state": s.state,
            "frames": s.n_frames, "coverage": self._coverage(s),
            "progress": round(s.progress, 4), "room_id": s.room_id, "error": s.error,
            "stage": s.stage, "created": _iso(created) if created is not None else None,
            "boundary_coverage": (
                round(s.built_coverage, 4) if s.built_coverage is not None else None
            ),
        }

    async def coverage(self, survey_id: str) -> dict[str, Any]:
        """Where the survey drove, in the frame of ``room_id`` (see :class:`_Survey`)."""
        s = self._live(survey_id)
        if s is not None:
            return {"survey": s.id, "sensor": s.sensor, "state": s.state,
                    "room_id": s.drive_room, "drive": s.drive, "result": s.room_id}
        rec = await self.store.get_survey(survey_id)  # pruned: the path is gone, the room stays
        return {"survey": rec.id, "sensor": rec.sensor, "state": rec.state,
                "room_id": None, "drive": [], "result": rec.room_id}

    async def finish(self, survey_id: str) -> dict[str, Any]:
        s = self._live(survey_id)
        if s is None:
            rec = await self.store.get_survey(survey_id)
            raise Conflict(f"survey {survey_id} is {rec.state}; only a recording survey can finish")
        if s.state != "recording":
            raise Conflict(f"survey {survey_id} is {s.state}; only a recording survey can finish")
        if s.n_frames < MIN_FRAMES:
            raise Conflict(
                f"survey {survey_id} has {s.n_frames} frames; at least {MIN_FRAMES} are needed"
            )
        s.state = "building"
        self._by_sensor.pop(s.sensor, None)
        await self._persist(s)
        s.task = asyncio.get_running_loop().create_task(self._build(s))
        return self.view(s)

    async def cancel(self, survey_id: str) -> dict[str, Any]:
        s = self._live(survey_id)
        if s is None:
            rec = await self.store.get_survey(survey_id)
            raise Conflict(f"survey {survey_id} is {rec.state}; it can no longer be cancelled")
        if s.state not in ("recording", "building"):
            raise Conflict(f"survey {survey_id} is {s.state}; it can no longer be cancelled")
        s.state = "cancelled"
        self._by_sensor.pop(s.sensor, None)
        if s.process is not None and s.process.is_alive():
            s.process.kill()
        if s.task is not None:
            s.task.cancel()
        s.frames.clear()
        await self._persist(s)
        return self.view(s)

    async def _build(self, s: _Survey) -> None:
        s.stage = "queued"
        async with self._builds:
            if s.state == "cancelled":
                return
            await self._build_now(s)

    async def _build_now(self, s: _Survey) -> None:
        n_frames = len(s.frames)
        proc, recv = await self._start_builder(s)
        try:
            built = await self._await_builder(s, proc, recv)
        finally:
            recv.close()
            await asyncio.to_thread(proc.join, 10)
            if proc.is_alive():
                proc.kill()
        if s.state == "cancelled":
            return
        if built is None or not await self._store_built_room(s, *built, n_frames):
            s.state = "failed"
            await self._persist(s)
        s.frames.clear()

    async def _start_builder(self, s: _Survey) -> tuple[BaseProcess, Connection]:
        """Spawn the builder process with the survey's frames; returns it and its result pipe."""
        recv, send = self._ctx.Pipe(duplex=False)
        proc = self._ctx.Process(target=_build_main, args=(send, s.frames, s.name), daemon=True)
        s.process = proc
        # Not on the event loop: a spawned child gets its arguments (every recorded scan, up to
        # tens of MB) through a pipe that start() writes until the new interpreter has read
        # them, which under load stalled every request and sensor session for seconds.
        try:
            await asyncio.to_thread(proc.start)
        except asyncio.CancelledError:  # cancelled while starting: do not leave it running
            with contextlib.suppress(Exception):
                proc.kill()
            raise
        finally:
            send.close()
        return proc, recv

    async def _await_builder(
        self, s: _Survey, proc: BaseProcess, recv: Connection
    ) -> tuple[dict[str, Any], builtins.list[tuple[float, float]]] | None:
        """Follow the builder's progress into ``s``; its room document and drive, or None with
        ``s.error`` set (it failed, exited, or went silent past the deadline and was stopped)."""
        while True:
            try:
                kind, value = await asyncio.to_thread(_recv, recv, self.builder_deadline_s)
            except EOFError:
                kind, value = "error", "the survey builder exited without a result"
            except TimeoutError:
                proc.kill()  # hung (or stopped): it will never answer
                kind, value = "error", (
                    f"the survey builder sent nothing for {self.builder_deadline_s:g} s; "
                    "it was stopped"
                )
            if kind == "progress":
                frac, cov, stage = value
                s.progress = max(s.progress, min(0.99, float(frac)))
                s.built_coverage = float(cov)
                s.stage = stage
                continue
            if kind == "done":
                doc, drive = value
                return doc, drive
            s.error = str(value)
            return None

    async def _store_built_room(
        self, s: _Survey, doc: dict[str, Any], drive: builtins.list[tuple[float, float]], n_frames: int
    ) -> bool:
        """Store the built room as the survey's result; False (with ``s.error``) if it cannot be."""
        doc.setdefault("meta", {})
        doc["meta"] = {**doc["meta"], "source": "survey", "frames": n_frames, "survey": s.id}
        try:
            stored = await self.store.finish_survey_with_room(s.id, doc)
        except Exception as exc:
            s.error = f"the built room could not be stored: {exc}"
            return False
        s.room_id = stored.ref
        s.drive, s.drive_room = drive, stored.ref
        s.state = "done"
        s.progress = 1.0
        return True

    async def close(self) -> None:
        for s in self._active.values():
            if s.process is not None and s.process.is_alive():
                s.process.kill()
            if s.task is not None:
                s.task.cancel()
        tasks = [s.task for s in self._active.values() if s.task is not None]
        for t in tasks:
            with contextlib.suppress(BaseException):
                await t


def _iso(d: datetime) -> str:
    return iso_utc(d, precision="us")


def _recv(conn: Connection, timeout: float) -> tuple[str, Any]:
    if not conn.poll(timeout):
        raise TimeoutError
    msg: tuple[str, Any] = conn.recv()
    return msg
