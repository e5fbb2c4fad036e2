"""The localizer worker pool: one process per core, sensors pinned to one, plus a search lane.

Pinning keeps a sensor's localizer state (its track) inside one process and its frames in
order. A sensor whose next frame searches (kidnapped, lost, in the wrong room: see the
pipeline's rule) moves to the extra *search lane* process with its state, and back once it
tracks again, so its 5-50 ms searches never queue in front of the tracking frames of the
sensors pinned with it. The lane runs at a lower CPU priority (``LANE_NICE``): when the cores
are short, the OS gives them to the tracking workers first.

Transport: one socket pair per worker, driven by the event loop (no executor threads). Every
message is a frozen dataclass in an :class:`Envelope`, packed and unpacked by :func:`pack` /
:func:`unpack` only; the framing is :class:`multiprocessing.connection.Connection`'s (4-byte
big-endian length), which the worker side uses directly. Scans travel as float32 ranges.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import ctypes
import gc
import itertools
import logging
import multiprocessing as mp
import os
import pickle
import signal
import socket
import struct
import time
from collections import OrderedDict
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from roompose.core.odometry import OdometryWindow
from roompose.core.types import DevicePose, Pose2D, PoseEstimate, ReflectorObservation, Scan
from roompose.errors import DecodeError, WorkerError, WorkerGone
from roompose.nav350 import Dialect, decode_scan
from roompose.runtime.orphan import die_with_parent

__all__ = ["WorkerError", "WorkerGone", "WorkerPool"]

log = logging.getLogger("roompose.workers")

# ----------------------------------------------------------------------------------------
# Wire format between the event loop and the workers


@dataclass(frozen=True, slots=True)
class ScanWire:
    """A :class:`Scan` on the wire: ranges and RSSI as float32 (sub-0.1 mm at 250 m), half
    the bytes of float64."""

    ranges_m: NDArray[np.float32]
    angle_start: float
    angle_step: float
    stamp_ms: int
    time_increment: float
    range_min: float
    range_max: float
    rssi: NDArray[np.float32] | None
    device_pose: DevicePose | None
    reflectors: tuple[ReflectorObservation, ...]

    @classmethod
    def of(cls, scan: Scan) -> ScanWire:
        return cls(
            np.asarray(scan.ranges, dtype=np.float32),
            scan.angle_start,
            scan.angle_step,
            scan.stamp_ms,
            scan.time_increment,
            scan.range_min,
            scan.range_max,
            None if scan.rssi is None else np.asarray(scan.rssi, dtype=np.float32),
            scan.device_pose,
            tuple(scan.reflectors),
        )

    # The frame messages pickle as their constructors' arguments: dataclasses' own pickling of
    # a slotted class looks up its fields anew for every object, on both ends of every frame.
    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return type(self), (self.ranges_m, self.angle_start, self.angle_step, self.stamp_ms,
                            self.time_increment, self.range_min, self.range_max, self.rssi,
                            self.device_pose, self.reflectors)

    def to_scan(self) -> Scan:
        return Scan(
            ranges=np.asarray(self.ranges_m, dtype=np.float64),
            angle_start=float(self.angle_start),
            angle_step=float(self.angle_step),
            stamp_ms=int(self.stamp_ms),
            time_increment=float(self.time_increment),
            range_min=float(self.range_min),
            range_max=float(self.range_max),
            rssi=None if self.rssi is None else np.asarray(self.rssi, dtype=np.float64),
            device_pose=self.device_pose,
            reflectors=self.reflectors,
        )


def pack_scan(scan: Scan) -> ScanWire:
    """The compact form a survey keeps and a worker receives."""
    return ScanWire.of(scan)


def unpack_scan(wire: ScanWire) -> Scan:
    return wire.to_scan()


Mount = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Ping:
    """Answered with the worker's pid once it has imported the numeric core."""


@dataclass(frozen=True, slots=True)
class LoadRoom:
    """A fresh localizer for ``sensor`` in room ``checksum``; ``doc`` is needed on a cache
    miss (the answer is False then)."""

    sensor: str
    checksum: str
    doc: dict[str, Any] | None
    mount: Mount = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Unload:
    sensor: str


@dataclass(frozen=True, slots=True)
class InitialPose:
    sensor: str
    x: float
    y: float
    theta: float
    sigma_xy: float
    sigma_theta: float


@dataclass(frozen=True, slots=True)
class ResetTrack:
    sensor: str


@dataclass(frozen=True, slots=True)
class ScanAnswer:
    """A scan answer's payload as the device framed it: the worker decodes it, so the event
    loop that every sensor's session shares never does."""

    payload: bytes
    dialect: Dialect

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return type(self), (self.payload, self.dialect)


@dataclass(frozen=True, slots=True)
class Localize:
    """One frame; ``odometry``: the odometry samples around its stamp (the worker reads the
    cumulative odometry pose at the stamp, which only the decoded scan knows).

    ``bridge``: the sensor's frames between its last localized one and this one, which will
    not be published (late, or dropped by the full ring), oldest first: they are fitted first
    and their estimates thrown away (their poses would be late), so that this frame is predicted from
    one scan period back. Two periods or more make the prediction loose enough for the
    tracker's seeding search, or a search of the reach (docs/service.md, "A dropped frame
    makes the next one dearer"), which costs more than fitting every frame in between."""

    sensor: str
    scan: ScanWire | ScanAnswer
    odometry: OdometryWindow | None = None
    bridge: tuple[ScanWire | ScanAnswer, ...] = ()

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return type(self), (self.sensor, self.scan, self.odometry, self.bridge)


@dataclass(frozen=True, slots=True)
class LocalizeReply:
    """``compute_s``: wall time of the decode and update in the worker; ``cpu_s``: their
    thread CPU time, which a busy machine does not inflate (the lane rule reads it). The
    scan's stamp (ms), duration (s) and device pose, and whether odometry covered the stamp:
    what the caller needs of a scan it did not decode. ``bridge_cpu_s``: the thread CPU of
    the request's ``bridge`` frames (0 without), not in ``cpu_s``; ``bridged``: how many of
    them were decoded and fitted."""

    estimate: PoseEstimate
    compute_s: float
    cpu_s: float
    stamp_ms: int
    duration_s: float
    device_pose: DevicePose | None
    odometry: bool
    bridge_cpu_s: float = 0.0
    bridged: int = 0

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return type(self), (self.estimate, self.compute_s, self.cpu_s, self.stamp_ms,
                            self.duration_s, self.device_pose, self.odometry,
                            self.bridge_cpu_s, self.bridged)


@dataclass(frozen=True, slots=True)
class Undecodable:
    """The frame's answer is malformed or carries no scan (the decoder's reason)."""

    reason: str


@dataclass(frozen=True, slots=True)
class LocalizerState:
    """A sensor's localizer state without its room: the attributes that differ from the
    room's prototype (the track, counters, the beam table), so it moves between processes."""

    checksum: str
    mount: Mount
    attrs: dict[str, Any]


@dataclass(frozen=True, slots=True)
class ExportTrack:
    """Take ``sensor`` out of this worker; the answer is its :class:`LocalizerState` (or None)."""

    sensor: str


@dataclass(frozen=True, slots=True)
class ImportTrack:
    """Put ``sensor`` here with ``state``; ``doc`` needed on a room cache miss (else False)."""

    sensor: str
    state: LocalizerState
    doc: dict[str, Any] | None = None


@dataclass(frozen=True, slots=True)
class ProfileStart:
    """Benchmark helper: cProfile (thread CPU time) this worker until :class:`ProfileStop`."""


@dataclass(frozen=True, slots=True)
class ProfileStop:
    """Answered with the pstats table since :class:`ProfileStart`."""


Request = (
    Ping | LoadRoom | Unload | InitialPose | ResetTrack | Localize | ExportTrack | ImportTrack
    | ProfileStart | ProfileStop
)


@dataclass(frozen=True, slots=True)
class Failed:
    """The handler raised; the text names the exception."""

    error: str


@dataclass(frozen=True, slots=True)
class Envelope:
    call_id: int
    body: Any

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return type(self), (self.call_id, self.body)


def pack(env: Envelope) -> bytes:
    return pickle.dumps(env, protocol=pickle.HIGHEST_PROTOCOL)


def unpack(data: bytes) -> Envelope:
    env = pickle.loads(data)
    if not isinstance(env, Envelope):
        raise WorkerError(f"not a worker message: {type(env).__name__}")
    return env


_HEADER = struct.Struct("!i")  # multiprocessing.connection's length prefix


def _frame(payload: bytes) -> bytes:
    return _HEADER.pack(len(payload)) + payload


# ----------------------------------------------------------------------------------------
# Worker-process side: per-process state of the sensors here


@dataclass
class _SensorSlot:
    localizer: Any
    checksum: str
    mount: Mount


_SLOTS: dict[str, _SensorSlot] = {}
#: Localizers with their room's precomputed fields, by (room checksum, mounting). A sensor gets
#: a shallow copy with its own track (``reset``): the fields are read-only and shared, so 32
#: sensors in one hall cost one set of fields, and switching back to a room costs nothing.
_PROTOTYPES: OrderedDict[tuple[str, Mount], Any] = OrderedDict()
_MAX_PROTOTYPES = 8
_METHOD = {"name": "default"}
#: ``settings.localizer.options``, passed to every ``make_localizer`` of this worker
_OPTIONS: dict[str, Any] = {}
_PROFILER: list[Any] = []


def w_init(method: str, options: dict[str, Any] | None = None, compiled_search: bool = True) -> None:
    _METHOD["name"] = method
    _OPTIONS.clear()
    _OPTIONS.update(options or {})
    die_with_parent()
    # Ctrl-C / SIGTERM reach the whole process group; the parent decides when workers stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # Import the method's modules now (scipy among them: 1.4 s on a slow machine), so the
    # first room this worker loads, or the first sensor the search lane takes, does not pay
    # for them while frames wait (settings allow only known methods).
    from roompose.core.methods import method_factory

    method_factory(method)
    from roompose.core.align import block_scores

    if compiled_search:
        # The correlative search's compiled kernel likewise (numba and its cache: about 0.6 s).
        block_scores.warm_up()
    else:
        # This process's searches use the numpy sums: numba never loads (its memory is
        # about 110-120 MB RSS a process; ``pipeline.search_kernel``).
        os.environ[block_scores.KERNELS_ENV] = "numpy"

    # The imported modules live as long as the worker: out of the collector's reach, a full
    # collection does not walk them in the middle of some sensor's frame.
    gc.collect()
    gc.freeze()


def _return_freed_heap() -> None:
    """Hand the heap's free pages back to the OS (glibc's ``malloc_trim``; elsewhere nothing).

    Building a room's localizer peaks at 3-4x what it keeps (the distance transform's and the
    labelling's temporaries: the paper hall peaks at 72 MB for 21 MB kept), and glibc keeps
    the freed heap mapped: each worker stayed 63 MB bigger after its first room, 24 MB once
    trimmed."""
    # Not glibc (no libc.so.6, or no malloc_trim in it): that allocator returns memory its own way.
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)


def _prototype(checksum: str, doc: dict[str, Any] | None, mount: Mount) -> Any | None:
    from roompose.core.methods import make_localizer
    from roompose.core.room import parse_room

    m = (float(mount[0]), float(mount[1]), float(mount[2]))
    key = (checksum, m)
    proto = _PROTOTYPES.get(key)
    if proto is None:
        if doc is None:
            return None
        opts: dict[str, Any] = dict(_OPTIONS)
        if any(m):
            opts["mount"] = m
        proto = make_localizer(parse_room(doc), _METHOD["name"], **opts)
        _PROTOTYPES[key] = proto
        while len(_PROTOTYPES) > _MAX_PROTOTYPES:
            _PROTOTYPES.popitem(last=False)
        _return_freed_heap()
    else:
        _PROTOTYPES.move_to_end(key)
    return proto


def _load_room(req: LoadRoom) -> bool:
    proto = _prototype(req.checksum, req.doc, req.mount)
    if proto is None:
        return False
    loc = copy.copy(proto)
    loc.reset()
    _SLOTS[req.sensor] = _SensorSlot(loc, req.checksum, req.mount)
    return True


def _export(req: ExportTrack) -> LocalizerState | None:
    slot = _SLOTS.pop(req.sensor, None)
    if slot is None:
        return None
    proto = _PROTOTYPES.get((slot.checksum, slot.mount))
    own = getattr(slot.localizer, "__dict__", None)
    if proto is None or own is None:
        return LocalizerState(slot.checksum, slot.mount, {})  # the destination starts afresh
    shared = vars(proto)
    attrs = {k: v for k, v in own.items() if k not in shared or shared[k] is not v}
    return LocalizerState(slot.checksum, slot.mount, attrs)


def _import(req: ImportTrack) -> bool:
    st = req.state
    proto = _prototype(st.checksum, req.doc, st.mount)
    if proto is None:
        return False
    loc = copy.copy(proto)
    loc.reset()
    if st.attrs and hasattr(loc, "__dict__"):
        loc.__dict__.update(st.attrs)
    _SLOTS[req.sensor] = _SensorSlot(loc, st.checksum, st.mount)
    return True


def _localize(req: Localize) -> LocalizeReply | Undecodable | None:
    slot = _SLOTS.get(req.sensor)
    if slot is None:
        return None
    bridged = 0
    b0 = time.thread_time()
    for wire in req.bridge:
        try:
            _update(slot.localizer, _scan_of(wire), req.odometry)
            bridged += 1
        except DecodeError:
            pass  # counted (late or dropped) already; the frame is judged on its own answer
    t0 = time.perf_counter()
    c0 = time.thread_time()
    try:
        scan = _scan_of(req.scan)
    except DecodeError as exc:
        return Undecodable(str(exc))
    est, odom = _update(slot.localizer, scan, req.odometry)
    return LocalizeReply(
        est, time.perf_counter() - t0, time.thread_time() - c0,
        scan.stamp_ms, scan.duration(), scan.device_pose, odom is not None,
        c0 - b0, bridged,
    )


def _scan_of(wire: ScanWire | ScanAnswer) -> Scan:
    """The frame's scan; :class:`DecodeError` for an answer that is malformed or holds none."""
    if isinstance(wire, ScanAnswer):
        return decode_scan(wire.payload, wire.dialect)
    return wire.to_scan()


def _update(loc: Any, scan: Scan, window: OdometryWindow | None) -> tuple[PoseEstimate, Pose2D | None]:
    """One localizer update with the odometry pose at the scan's stamp, if the window has it."""
    odom = None if window is None else window.pose_at(scan.stamp_ms)
    return (loc.update(scan) if odom is None else loc.update(scan, odom=odom)), odom


def _initial_pose(req: InitialPose) -> bool:
    slot = _SLOTS.get(req.sensor)
    if slot is None:
        return False
    slot.localizer.set_initial_pose(req.x, req.y, req.theta, req.sigma_xy, req.sigma_theta)
    return True


def _reset(req: ResetTrack) -> bool:
    slot = _SLOTS.get(req.sensor)
    if slot is None:
        return False
    slot.localizer.reset()
    return True


def _profile_start(_req: ProfileStart) -> None:
    import cProfile

    prof = cProfile.Profile(time.thread_time_ns, 1e-9)  # CPU, not wall: waiting is free
    _PROFILER[:] = [prof]
    prof.enable()


def _profile_stop(_req: ProfileStop) -> dict[Any, Any]:
    if not _PROFILER:
        return {}
    prof = _PROFILER.pop()
    prof.disable()
    prof.create_stats()
    return dict(prof.stats)


def handle(req: Any) -> Any:
    """One request in this process (also callable in-process, e.g. by tests)."""
    if isinstance(req, Localize):
        return _localize(req)
    if isinstance(req, Ping):
        return os.getpid()
    if isinstance(req, LoadRoom):
        return _load_room(req)
    if isinstance(req, Unload):
        _SLOTS.pop(req.sensor, None)
        return None
    if isinstance(req, InitialPose):
        return _initial_pose(req)
    if isinstance(req, ResetTrack):
        return _reset(req)
    if isinstance(req, ExportTrack):
        return _export(req)
    if isinstance(req, ImportTrack):
        return _import(req)
    if isinstance(req, ProfileStart):
        return _profile_start(req)
    if isinstance(req, ProfileStop):
        return _profile_stop(req)
    raise WorkerError(f"unknown request {type(req).__name__}")


#: How much nicer than the tracking workers the search lane runs (CFS weight 1024 against 335
#: at 5): its searches still progress on a busy machine, but never ahead of a tracking frame.
LANE_NICE = 5


def worker_main(conn: Connection, method: str, options: dict[str, Any], nice: int = 0,
                compiled_search: bool = True) -> None:
    """The worker process: requests in order, one answer each, until the parent hangs up."""
    w_init(method, options, compiled_search)
    if nice:
        with contextlib.suppress(OSError):
            os.nice(nice)
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        env = unpack(data)
        try:
            out = handle(env.body)
        except Exception as exc:  # the caller gets the reason; the worker goes on
            out = Failed(f"{type(exc).__name__}: {exc}")
        try:
            conn.send_bytes(pack(Envelope(env.call_id, out)))
        except OSError:  # the parent hung up (shutdown) while this call ran
            return


# ----------------------------------------------------------------------------------------
# Event-loop side


class _Worker:
    """One worker process and the event loop's end of its socket."""

    def __init__(self, proc: Any, sock: socket.socket) -> None:
        self.proc = proc
        self.sock = sock
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None
        #: calls in the order sent, which is the order the worker runs them
        self.pending: dict[int, tuple[asyncio.Future[Any], float]] = {}
        self.task: asyncio.Task[None] | None = None
        self.dead = False
        #: when the worker last answered (or got work while idle): a worker with calls
        #: pending and no answer for longer than the running call's deadline is hung
        self.progress_mono = time.monotonic()

    async def connect(self) -> None:
        self.reader, self.writer = await asyncio.open_unix_connection(sock=self.sock)

    def fail_all(self, exc: BaseException) -> None:
        self.dead = True
        for fut, _ in self.pending.values():
            if not fut.done():
                fut.set_exception(exc)
        self.pending.clear()

    def kill(self) -> None:
        with contextlib.suppress(Exception):
            self.proc.kill()  # SIGKILL also ends a SIGSTOPped process
        if self.writer is not None:
            with contextlib.suppress(Exception):
                self.writer.close()


class WorkerPool:
    """``n`` tracking workers (:meth:`pin` assigns a sensor to the least-loaded one) and, with
    ``search_lane``, one more process for sensors that have no track (:meth:`move_lane`).

    Every call has a deadline (``call_deadline_s``; room loads ``load_deadline_s``, spawning
    ``START_DEADLINE_S``) counted from when the worker could start it (its previous answer),
    not from when it was queued: a busy worker on a loaded machine answers late but keeps
    answering. One that runs a call past its deadline is hung (stopped, deadlocked,
    swapping): it is killed and replaced, its sensors are re-pinned to the live workers and
    reload their rooms there on their next frame, so they resume without waiting for the new
    process.
    """

    START_DEADLINE_S = 120.0

    def __init__(
        self,
        n: int,
        *,
        method: str = "default",
        options: dict[str, Any] | None = None,
        call_deadline_s: float = 2.0,
        load_deadline_s: float = 60.0,
        search_lane: bool = True,
        search_kernel: Literal["numpy", "lane", "all"] = "numpy",
    ) -> None:
        self.n = max(1, n)
        self.search_lane = search_lane
        #: ``pipeline.search_kernel``: which workers load the compiled search kernel.
        self.search_kernel = search_kernel
        #: Index of the search-lane process (None without one).
        self.lane: int | None = self.n if search_lane else None
        self.total = self.n + (1 if search_lane else 0)
        self.method = method
        self.options = dict(options or {})
        self.call_deadline_s = call_deadline_s
        self.load_deadline_s = load_deadline_s
        self._ctx = mp.get_context("spawn")  # never fork a process that runs an event loop
        self._workers: list[_Worker | None] = [None] * self.total
        self._pins: dict[str, int] = {}
        self._searching: set[str] = set()
        #: Per worker, a value no other worker (or earlier process of this one) ever had: a
        #: sensor compares it with the one it loaded its room under, also after a re-pin.
        self.generation = list(range(self.total))
        self._next_gen = self.total
        self._warming: set[int] = set()
        self._making: dict[int, asyncio.Task[_Worker]] = {}
        self._tasks: set[asyncio.Task[Any]] = set()
        self._watchdog: asyncio.Task[None] | None = None
        self._ids = itertools.count(1)
        self.restarts = 0
        self.hung = 0
        self.moves = 0
        self.closed = False

    async def _make(self, i: int) -> _Worker:
        parent, child = self._ctx.Pipe(duplex=True)  # a Unix socket pair
        proc = self._ctx.Process(
            target=worker_main,
            args=(child, self.method, self.options, LANE_NICE if i == self.lane else 0,
                  self.search_kernel == "all" or (self.search_kernel == "lane" and i == self.lane)),
            daemon=True,
            name=f"roompose-w{i}",
        )
        proc.start()
        child.close()
        sock = socket.socket(fileno=os.dup(parent.fileno()))
        parent.close()
        sock.setblocking(False)
        w = _Worker(proc, sock)
        await w.connect()
        w.task = asyncio.get_running_loop().create_task(self._read(i, w))
        self._workers[i] = w
        return w

    async def _read(self, i: int, w: _Worker) -> None:
        assert w.reader is not None
        try:
            while True:
                head = await w.reader.readexactly(4)
                (size,) = _HEADER.unpack(head)
                if size == -1:  # a >2 GB message (Connection's long form)
                    (size,) = struct.unpack("!Q", await w.reader.readexactly(8))
                env = unpack(await w.reader.readexactly(size))
                w.progress_mono = time.monotonic()
                entry = w.pending.pop(env.call_id, None)
                if entry is not None and not entry[0].done():
                    entry[0].set_result(env.body)
        except asyncio.CancelledError:
            raise
        except Exception:
            w.fail_all(WorkerGone(f"worker {i} died"))
            self._replace(i, w, "died")

    async def start(self) -> list[int]:
        """Spawn every worker and wait until each has imported the numeric core."""
        for i in range(self.total):
            await self._make(i)
        self._watchdog = asyncio.get_running_loop().create_task(self._watch())
        return list(
            await asyncio.gather(
                *(self.call_worker(i, Ping(), timeout=self.START_DEADLINE_S)
                  for i in range(self.total))
            )
        )

    def pin(self, sensor: str) -> int:
        """The tracking worker of ``sensor`` (assigned on first use, least-loaded)."""
        if sensor not in self._pins:
            load = [0] * self.n
            for w in self._pins.values():
                load[w] += 1
            # A replacement still starting cannot take frames yet: prefer the live workers.
            live = [i for i in range(self.n) if i not in self._warming] or list(range(self.n))
            self._pins[sensor] = min(live, key=lambda i: load[i])
        return self._pins[sensor]

    def worker_of(self, sensor: str) -> int:
        """Where ``sensor``'s frames go now: the search lane while it searches, else its pin."""
        if self.lane is not None and sensor in self._searching:
            return self.lane
        return self.pin(sensor)

    def searching(self, sensor: str) -> bool:
        return sensor in self._searching

    def forget(self, sensor: str) -> None:
        """``sensor`` holds no state anywhere any more (a room switch): back to its pin."""
        self._searching.discard(sensor)

    async def move_lane(self, sensor: str, search: bool, doc: dict[str, Any] | None) -> bool:
        """Move ``sensor`` with its localizer state to the search lane (``search``) or back to
        its tracking worker. False when its state could not follow (the caller reloads)."""
        if self.lane is None or search == (sensor in self._searching):
            return True
        src = self.worker_of(sensor)
        state = await self.call_worker(src, ExportTrack(sensor))
        if search:
            self._searching.add(sensor)
        else:
            self._searching.discard(sensor)
        if not isinstance(state, LocalizerState):
            return False
        dst = self.worker_of(sensor)
        ok = await self.call_worker(dst, ImportTrack(sensor, state))
        if not ok:
            ok = await self.call_worker(dst, ImportTrack(sensor, state, doc), timeout=self.load_deadline_s)
        self.moves += 1
        return bool(ok)

    def _deadline(self, req: Any) -> float:
        if isinstance(req, Ping):
            return self.START_DEADLINE_S
        if isinstance(req, LoadRoom | ImportTrack) and (req.doc is not None):
            return self.load_deadline_s
        return self.call_deadline_s

    async def _watch(self) -> None:
        """Every 50 ms: a worker whose running call (its oldest) is past its deadline is hung."""
        while not self.closed:
            await asyncio.sleep(0.05)
            now = time.monotonic()
            for i, w in enumerate(self._workers):
                if w is None or w.dead or not w.pending:
                    continue
                _fut, deadline = next(iter(w.pending.values()))
                if now - w.progress_mono > deadline:
                    self.hung += 1
                    self._replace(i, w, f"missed its {deadline:g} s deadline")

    def _replace(self, i: int, w: _Worker, why: str) -> None:
        """Kill worker ``i`` (if ``w`` is still it) and start a fresh one in the background."""
        if self._workers[i] is not w or self.closed:
            return
        log.error("worker %d %s; replacing it", i, why)
        w.kill()
        w.fail_all(WorkerGone(f"worker {i} {why}"))
        self._workers[i] = None
        self.restarts += 1
        self.generation[i] = self._next_gen
        self._next_gen += 1
        for sensor in [s for s, k in self._pins.items() if k == i]:
            del self._pins[sensor]
        if i == self.lane:
            self._searching.clear()  # they reload on their tracking workers
        self._warming.add(i)
        loop = asyncio.get_running_loop()
        making = loop.create_task(self._make(i))
        self._making[i] = making
        task = loop.create_task(self._warm(i, making))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _warm(self, i: int, making: asyncio.Task[_Worker]) -> None:
        try:
            w = await making
            await self._call(i, w, Ping())
        except Exception:
            log.error("replacement worker %d did not start", i)
        finally:
            if self._making.get(i) is making:
                del self._making[i]
            self._warming.discard(i)

    async def _call(self, i: int, w: _Worker, req: Any, timeout: float | None = None) -> Any:
        """``req`` on worker ``w``; the watchdog enforces the deadline (see the class doc)."""
        assert w.writer is not None
        if w.dead:
            raise WorkerGone(f"worker {i} died")
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        cid = next(self._ids)
        if not w.pending:
            w.progress_mono = time.monotonic()  # idle until now: its clock starts here
        w.pending[cid] = (fut, timeout or self._deadline(req))
        try:
            w.writer.write(_frame(pack(Envelope(cid, req))))
            out = await fut
        finally:
            w.pending.pop(cid, None)
        if isinstance(out, Failed):
            raise WorkerError(f"worker {i}: {out.error}")
        return out

    async def call_worker(self, i: int, req: Any, *, timeout: float | None = None) -> Any:
        if self.closed:
            raise WorkerGone("the worker pool is shut down")
        w = self._workers[i]
        if w is None or w.dead:
            making = self._making.get(i)
            if making is None or (making.done() and i not in self._warming):
                making = self._making[i] = asyncio.get_running_loop().create_task(self._make(i))
            try:
                w = await making
            except Exception:
                raise WorkerGone(f"worker {i} could not be started") from None
        return await self._call(i, w, req, timeout)

    async def call(self, sensor: str, req: Any) -> Any:
        """``req`` on the worker that holds ``sensor`` now."""
        return await self.call_worker(self.worker_of(sensor), req)

    def pid_of(self, i: int) -> int | None:
        w = self._workers[i]
        return None if w is None else w.proc.pid

    def pids(self) -> list[int]:
        return [int(w.proc.pid) for w in self._workers if w is not None and w.proc.pid]

    async def close(self) -> None:
        self.closed = True
        if self._watchdog is not None:
            self._watchdog.cancel()
        for task in [*self._tasks, *self._making.values()]:
            task.cancel()
        workers = [w for w in self._workers if w is not None]
        self._workers = [None] * self.total
        for w in workers:
            if w.task is not None:
                w.task.cancel()
            w.fail_all(WorkerGone("the worker pool is shut down"))
            if w.writer is not None:
                with contextlib.suppress(Exception):
                    w.writer.close()  # EOF: the worker's loop ends after its current frame

        # Join in a thread: an in-flight frame finishes (milliseconds) or the process is killed.
        def _join() -> None:
            for w in workers:
                w.proc.join(timeout=5)
                if w.proc.is_alive():
                    w.proc.kill()
                    w.proc.join(timeout=5)

        with contextlib.suppress(Exception):
            await asyncio.to_thread(_join)
