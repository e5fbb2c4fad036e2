"""The localizer worker pool: one single-process executor per core, sensors pinned to one.

Pinning keeps a sensor's localizer state (its track) inside one process and its frames in
order; the event loop only ships compact arrays (float32 ranges, a few scalars) across the
boundary and gets a compact tuple back. The functions prefixed ``w_`` run in the workers.
"""

from __future__ import annotations

import asyncio
import contextlib
import copy
import logging
import multiprocessing as mp
import os
import signal
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import numpy as np

from roompose.core.types import DevicePose, Pose2D, PoseEstimate, ReflectorObservation, Scan
from roompose.runtime.orphan import die_with_parent

log = logging.getLogger("roompose.workers")

# ----------------------------------------------------------------------------------------
# Wire format between the event loop and the workers


def pack_scan(scan: Scan) -> tuple[Any, ...]:
    """A Scan as plain values; ranges as float32 (sub-0.1 mm at 250 m), half the bytes."""
    rssi = None if scan.rssi is None else np.asarray(scan.rssi, dtype=np.float32)
    dev = None
    if scan.device_pose is not None:
        d = scan.device_pose
        dev = (d.x, d.y, d.theta, d.reflectors_used, d.mean_deviation, d.nav_mode, d.timestamp_ms)
    refl = tuple(
        (r.x, r.y, r.distance, r.bearing, r.global_id, r.local_id, r.quality, r.size)
        for r in scan.reflectors
    )
    return (
        np.asarray(scan.ranges, dtype=np.float32),
        scan.angle_start,
        scan.angle_step,
        scan.stamp_ms,
        scan.time_increment,
        scan.range_min,
        scan.range_max,
        rssi,
        dev,
        refl,
    )


def unpack_scan(p: tuple[Any, ...]) -> Scan:
    ranges, a0, da, stamp, dt, rmin, rmax, rssi, dev, refl = p
    return Scan(
        ranges=np.asarray(ranges, dtype=np.float64),
        angle_start=float(a0),
        angle_step=float(da),
        stamp_ms=int(stamp),
        time_increment=float(dt),
        range_min=float(rmin),
        range_max=float(rmax),
        rssi=None if rssi is None else np.asarray(rssi, dtype=np.float64),
        device_pose=None if dev is None else DevicePose(*dev),
        reflectors=tuple(ReflectorObservation(*r) for r in refl),
    )


def pack_estimate(est: PoseEstimate, compute_s: float) -> tuple[Any, ...]:
    pose = None if est.pose is None else (est.pose.x, est.pose.y, est.pose.theta)
    cov = None if est.covariance is None else np.asarray(est.covariance, dtype=np.float64).tolist()
    return (
        pose,
        cov,
        est.status,
        float(est.quality),
        float(est.matched_ratio),
        int(est.stamp_ms),
        est.reason,
        bool(est.degenerate),
        bool(est.ambiguous),
        est.method,
        int(est.iterations),
        compute_s,
    )


def unpack_estimate(p: tuple[Any, ...]) -> tuple[PoseEstimate, float]:
    pose, cov, status, q, mr, stamp, reason, degen, amb, method, iters, compute_s = p
    est = PoseEstimate(
        pose=None if pose is None else Pose2D(*pose),
        covariance=None if cov is None else np.asarray(cov, dtype=np.float64),
        status=status,
        quality=q,
        matched_ratio=mr,
        stamp_ms=stamp,
        reason=reason,
        degenerate=degen,
        ambiguous=amb,
        method=method,
        iterations=iters,
    )
    return est, float(compute_s)


# ----------------------------------------------------------------------------------------
# Worker-process side: per-process state of the sensors pinned here


@dataclass
class _SensorSlot:
    localizer: Any
    checksum: str


_SLOTS: dict[str, _SensorSlot] = {}
#: Localizers with their room's precomputed fields, by (room checksum, mounting). A sensor gets
#: a shallow copy with its own track (``reset``): the fields are read-only and shared, so 32
#: sensors in one hall cost one set of fields, and switching back to a room costs nothing.
_PROTOTYPES: OrderedDict[tuple[str, tuple[float, float, float]], Any] = OrderedDict()
_MAX_PROTOTYPES = 8
_METHOD = {"name": "default"}
#: ``settings.localizer.options``, passed to every ``make_localizer`` of this worker
_OPTIONS: dict[str, Any] = {}


def w_init(method: str, options: dict[str, Any] | None = None) -> None:
    _METHOD["name"] = method
    _OPTIONS.clear()
    _OPTIONS.update(options or {})
    die_with_parent()
    # Ctrl-C / SIGTERM reach the whole process group; the parent decides when workers stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # Import the numeric core now so the first frame does not pay for it.
    import roompose.core.methods  # noqa: F401


def w_ping() -> int:
    return os.getpid()


def w_load_room(
    sensor: str,
    checksum: str,
    doc: dict[str, Any] | None,
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> bool:
    """Give ``sensor`` a fresh localizer for the room ``checksum``; doc needed on a cache miss.

    Returns False when the worker does not know the room and no document was sent.
    """
    from roompose.core.methods import make_localizer
    from roompose.core.room import parse_room

    m = (float(mount[0]), float(mount[1]), float(mount[2]))
    key = (checksum, m)
    proto = _PROTOTYPES.get(key)
    if proto is None:
        if doc is None:
            return False
        opts: dict[str, Any] = dict(_OPTIONS)
        if any(key[1]):
            opts["mount"] = key[1]
        proto = make_localizer(parse_room(doc), _METHOD["name"], **opts)
        _PROTOTYPES[key] = proto
        while len(_PROTOTYPES) > _MAX_PROTOTYPES:
            _PROTOTYPES.popitem(last=False)
    else:
        _PROTOTYPES.move_to_end(key)
    loc = copy.copy(proto)
    loc.reset()
    _SLOTS[sensor] = _SensorSlot(loc, checksum)
    return True


def w_unload(sensor: str) -> None:
    _SLOTS.pop(sensor, None)


def w_initial_pose(
    sensor: str, x: float, y: float, theta: float, sigma_xy: float, sigma_theta: float
) -> bool:
    slot = _SLOTS.get(sensor)
    if slot is None:
        return False
    slot.localizer.set_initial_pose(x, y, theta, sigma_xy, sigma_theta)
    return True


def w_reset(sensor: str) -> bool:
    slot = _SLOTS.get(sensor)
    if slot is None:
        return False
    slot.localizer.reset()
    return True


def w_localize(
    sensor: str,
    packed: tuple[Any, ...],
    odom: tuple[float, float, float] | None = None,
) -> tuple[Any, ...] | None:
    """One frame through the sensor's localizer; None when the sensor has no room here.

    ``odom`` is the cumulative odometry pose (x, y, theta) at the scan's stamp, if known.
    """
    slot = _SLOTS.get(sensor)
    if slot is None:
        return None
    t0 = time.perf_counter()
    scan = unpack_scan(packed)
    est = (
        slot.localizer.update(scan)
        if odom is None
        else slot.localizer.update(scan, odom=Pose2D(*odom))
    )
    return pack_estimate(est, time.perf_counter() - t0)


def w_localize_timed(sensor: str, packed: tuple[Any, ...], queued_wall: float) -> tuple[Any, ...]:
    """Benchmark helper: time spent waiting in the executor queue plus the result."""
    start = time.time()
    return (start - queued_wall, w_localize(sensor, packed))


# ----------------------------------------------------------------------------------------
# Event-loop side


class WorkerGone(Exception):
    """The worker process died; its sensors must reload their rooms."""


class WorkerPool:
    """``n`` single-process executors; :meth:`pin` assigns a sensor to the least-loaded one.

    Every call has a deadline (``call_deadline_s``; room loads ``load_deadline_s``, spawning
    ``START_DEADLINE_S``). A worker that misses one is hung (stopped, deadlocked, swapping):
    it is killed and replaced, its sensors are re-pinned to the live workers and reload their
    rooms there on their next frame, so they resume without waiting for the new process.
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
    ) -> None:
        self.n = max(1, n)
        self.method = method
        self.options = dict(options or {})
        self.call_deadline_s = call_deadline_s
        self.load_deadline_s = load_deadline_s
        self._ctx = mp.get_context("spawn")  # never fork a process that runs an event loop
        self._execs: list[ProcessPoolExecutor | None] = [None] * self.n
        self._pins: dict[str, int] = {}
        #: Per worker, a value no other worker (or earlier process of this one) ever had: a
        #: sensor compares it with the one it loaded its room under, also after a re-pin.
        self.generation = list(range(self.n))
        self._next_gen = self.n
        self._warming: set[int] = set()
        self._tasks: set[asyncio.Task[Any]] = set()
        self.restarts = 0
        self.hung = 0
        self.closed = False

    def _make(self, i: int) -> ProcessPoolExecutor:
        ex = ProcessPoolExecutor(
            max_workers=1, mp_context=self._ctx, initializer=w_init, initargs=(self.method, self.options)
        )
        self._execs[i] = ex
        return ex

    async def start(self) -> list[int]:
        """Spawn every worker and wait until each has imported the numeric core."""
        for i in range(self.n):
            self._make(i)
        return list(
            await asyncio.gather(
                *(self.call_worker(i, w_ping, timeout=self.START_DEADLINE_S) for i in range(self.n))
            )
        )

    def pin(self, sensor: str) -> int:
        if sensor not in self._pins:
            load = [0] * self.n
            for w in self._pins.values():
                load[w] += 1
            # A replacement still starting cannot take frames yet: prefer the live workers.
            live = [i for i in range(self.n) if i not in self._warming] or list(range(self.n))
            self._pins[sensor] = min(live, key=lambda i: load[i])
        return self._pins[sensor]

    def worker_of(self, sensor: str) -> int:
        return self.pin(sensor)

    def _deadline(self, fn: Callable[..., Any]) -> float:
        return self.load_deadline_s if fn is w_load_room else self.call_deadline_s

    def _replace(self, i: int, ex: ProcessPoolExecutor, why: str) -> None:
        """Kill worker ``i`` (if ``ex`` is still it) and start a fresh one in the background."""
        if self._execs[i] is not ex or self.closed:
            return
        log.error("worker %d %s; replacing it", i, why)
        for proc in list((getattr(ex, "_processes", None) or {}).values()):
            with contextlib.suppress(Exception):
                proc.kill()  # SIGKILL also ends a SIGSTOPped process
        ex.shutdown(wait=False, cancel_futures=True)
        self.restarts += 1
        self.generation[i] = self._next_gen
        self._next_gen += 1
        for sensor in [s for s, w in self._pins.items() if w == i]:
            del self._pins[sensor]
        new = self._make(i)
        self._warming.add(i)
        task = asyncio.get_running_loop().create_task(self._warm(i, new))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _warm(self, i: int, ex: ProcessPoolExecutor) -> None:
        try:
            await asyncio.wait_for(
                asyncio.wrap_future(ex.submit(w_ping)), timeout=self.START_DEADLINE_S
            )
        except Exception:
            log.error("replacement worker %d did not start", i)
            return
        finally:
            self._warming.discard(i)

    async def call_worker(
        self, i: int, fn: Callable[..., Any], *args: Any, timeout: float | None = None
    ) -> Any:
        if self.closed:
            raise WorkerGone("the worker pool is shut down")
        ex = self._execs[i] or self._make(i)
        loop = asyncio.get_running_loop()
        try:
            # submit() itself raises BrokenProcessPool once the process is known dead.
            fut = ex.submit(fn, *args)
            return await asyncio.wait_for(
                asyncio.wrap_future(fut, loop=loop), timeout=timeout or self._deadline(fn)
            )
        except BrokenProcessPool:
            # Replace the dead process once; the callers reload their rooms (generation bump).
            self._replace(i, ex, "died")
            raise WorkerGone(f"worker {i} died") from None
        except TimeoutError:
            self.hung += 1
            self._replace(i, ex, f"missed its {timeout or self._deadline(fn):g} s deadline")
            raise WorkerGone(f"worker {i} missed its deadline") from None

    async def call(self, sensor: str, fn: Callable[..., Any], *args: Any) -> Any:
        return await self.call_worker(self.pin(sensor), fn, sensor, *args)

    def pids(self) -> list[int]:
        out: list[int] = []
        for ex in self._execs:
            procs = getattr(ex, "_processes", None) or {}
            out.extend(int(p) for p in procs)
        return out

    async def close(self) -> None:
        self.closed = True
        for task in list(self._tasks):
            task.cancel()
        execs = [ex for ex in self._execs if ex is not None]
        self._execs = [None] * self.n
        procs = [p for ex in execs for p in list((getattr(ex, "_processes", None) or {}).values())]
        for ex in execs:
            ex.shutdown(wait=False, cancel_futures=True)

        # Join in a thread: an in-flight frame finishes (milliseconds) or the process is killed.
        def _join() -> None:
            for p in procs:
                p.join(timeout=5)
                if p.is_alive():
                    p.kill()

        with contextlib.suppress(Exception):
            await asyncio.to_thread(_join)
