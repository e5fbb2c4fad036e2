"""Vehicle trajectories: where the sensor is at any instant.

Every trajectory is a pure function of time: ``pose_at(t)`` gives (n, 3) poses (x, y, theta in
the room frame) and ``velocity_at(t)`` the room-frame rates (vx, vy, omega). Being pure in t
is what lets the emulator evaluate the pose of each beam of each scan at wall-clock time, and
lets tests rebuild the truth of any frame from its stamp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from roompose.core.room import Room
from roompose.core.types import NAV350_SCAN_PERIOD_S, FloatArray
from roompose.errors import InputError
from roompose.sim.geometry import Scene, segments_clear


class Trajectory(Protocol):
    def pose_at(self, t: FloatArray) -> FloatArray:
        """Poses (n, 3) at times t (n,) in seconds."""
        ...

    def velocity_at(self, t: FloatArray) -> FloatArray:
        """Room-frame velocities (n, 3): vx, vy (m/s), omega (rad/s)."""
        ...

    def frame_count(self, period: float = NAV350_SCAN_PERIOD_S) -> int | None:
        """Frames the trajectory naturally spans (None: endless)."""
        ...


def _wrap(a: FloatArray) -> FloatArray:
    w = np.remainder(a + np.pi, 2.0 * np.pi) - np.pi
    return np.asarray(np.where(w == -np.pi, np.pi, w))


def random_static_poses(room: Room | Scene, n: int, clearance: float = 1.0, seed: int = 0) -> FloatArray:
    """``n`` poses uniformly inside the outer polygon, outside obstacles and at least
    ``clearance`` from every wall, with uniform headings. Deterministic for a seed."""
    scene = room if isinstance(room, Scene) else Scene.from_room(room)
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = scene.sample_bounds()
    out: list[FloatArray] = []
    have = 0
    for _ in range(200):
        m = max(64, 4 * (n - have))
        cand = np.column_stack([rng.uniform(x0, x1, m), rng.uniform(y0, y1, m)])
        ok = cand[scene.is_free(cand, clearance)]
        out.append(ok)
        have += len(ok)
        if have >= n:
            break
    pts = np.vstack(out)[:n] if out else np.zeros((0, 2))
    if len(pts) < n:
        raise InputError(f"room {scene.room.name!r} has no free space with {clearance} m clearance")
    theta = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([pts, _wrap(theta)])


@dataclass(frozen=True)
class StaticTrajectory:
    """The vehicle stands at each pose for ``frames_per_pose`` frames, then jumps to the next
    (the paper's "100 locations" protocol). Frame k is at poses[k // frames_per_pose]."""

    poses: FloatArray
    frames_per_pose: int = 1
    period: float = NAV350_SCAN_PERIOD_S

    def __post_init__(self) -> None:
        p = np.asarray(self.poses, dtype=np.float64).reshape(-1, 3)
        object.__setattr__(self, "poses", p)
        if len(p) == 0 or self.frames_per_pose < 1:
            raise InputError("a static trajectory needs at least one pose and frames_per_pose >= 1")

    def _index(self, t: FloatArray) -> np.ndarray:
        # A small epsilon so that t = k * period lands on frame k despite rounding.
        k = np.floor(np.asarray(t, dtype=np.float64) / self.period + 1e-6).astype(np.int64)
        return np.asarray(np.clip(k // self.frames_per_pose, 0, len(self.poses) - 1))

    def pose_at(self, t: FloatArray) -> FloatArray:
        return np.asarray(self.poses[self._index(np.atleast_1d(t))])

    def velocity_at(self, t: FloatArray) -> FloatArray:
        return np.zeros((np.atleast_1d(t).shape[0], 3))

    def frame_count(self, period: float = NAV350_SCAN_PERIOD_S) -> int | None:
        return len(self.poses) * self.frames_per_pose


@dataclass(frozen=True)
class TwistTrajectory:
    """Constant body-frame speed ``v`` (m/s, along the heading) and yaw rate ``omega`` (rad/s)
    from ``start``: a straight line or a circle, integrated exactly."""

    start: tuple[float, float, float]
    v: float
    omega: float
    duration: float | None = None

    def pose_at(self, t: FloatArray) -> FloatArray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        x0, y0, h0 = self.start
        h = h0 + self.omega * t
        if abs(self.omega) < 1e-12:
            x = x0 + self.v * t * math.cos(h0)
            y = y0 + self.v * t * math.sin(h0)
        else:
            r = self.v / self.omega
            x = x0 + r * (np.sin(h) - math.sin(h0))
            y = y0 - r * (np.cos(h) - math.cos(h0))
        return np.column_stack([x, y, _wrap(h)])

    def velocity_at(self, t: FloatArray) -> FloatArray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        h = self.start[2] + self.omega * t
        return np.column_stack([self.v * np.cos(h), self.v * np.sin(h), np.full_like(t, self.omega)])

    def frame_count(self, period: float = NAV350_SCAN_PERIOD_S) -> int | None:
        return None if self.duration is None else math.floor(self.duration / period + 1e-9)


@dataclass(frozen=True)
class DriveTrajectory:
    """A smooth endless drive at constant ``speed``.

    ``loop`` mode: a closed polygon of waypoints whose corners are rounded by tangent arcs of
    radius speed / yaw_rate, so the yaw rate is 0 on straights and ±yaw_rate in turns.
    ``shuttle`` mode (rooms too narrow to turn in, e.g. a corridor): forwards and backwards
    along one line with a cosine speed profile. ``duration`` only sets the natural frame count.
    """

    waypoints: FloatArray
    speed: float = 1.5
    yaw_rate: float = 1.047
    duration: float = 60.0
    mode: str = "loop"
    _pieces: FloatArray = field(init=False, repr=False, compare=False)
    _length: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        wp = np.asarray(self.waypoints, dtype=np.float64).reshape(-1, 2)
        object.__setattr__(self, "waypoints", wp)
        if self.speed <= 0 or self.yaw_rate <= 0:
            raise InputError("speed and yaw_rate must be positive")
        if self.mode == "loop":
            if len(wp) < 3:
                raise InputError("a loop drive needs at least 3 waypoints")
            pieces = _loop_pieces(wp, self.speed / self.yaw_rate)
            if pieces is None:
                raise InputError("waypoints too close for the turn radius speed / yaw_rate")
            object.__setattr__(self, "_pieces", pieces)
            object.__setattr__(self, "_length", float(pieces[-1, 0] + pieces[-1, 5]))
        elif self.mode == "shuttle":
            if len(wp) != 2:
                raise InputError("a shuttle drive needs exactly 2 waypoints")
            object.__setattr__(self, "_pieces", np.zeros((0, 6)))
            object.__setattr__(self, "_length", float(np.hypot(*(wp[1] - wp[0]))))
        else:
            raise InputError(f"unknown drive mode {self.mode!r}")

    @property
    def length(self) -> float:
        """Path length of one loop (or of one shuttle leg)."""
        return self._length

    @staticmethod
    def through_room(room: Room | Scene, speed: float = 1.5, yaw_rate: float = 1.047,
                     duration: float = 60.0, seed: int = 0, clearance: float = 1.0) -> DriveTrajectory:
        """A loop through free space that keeps ``clearance`` from every wall, or a shuttle
        along the longest clear line when no loop fits. Deterministic for a seed."""
        scene = room if isinstance(room, Scene) else Scene.from_room(room)
        rng = np.random.default_rng(seed)
        radius = speed / yaw_rate
        for clr in (clearance, 0.75 * clearance):
            cand = random_static_poses(scene, 96, clr, int(rng.integers(2**31)))[:, :2]
            vis = _visibility(cand, scene, clr)
            loop = _find_loop(cand, vis, scene, clr, radius, rng)
            if loop is not None:
                return DriveTrajectory(loop, speed, yaw_rate, duration, "loop")
        cand = random_static_poses(scene, 96, clearance, int(rng.integers(2**31)))[:, :2]
        vis = _visibility(cand, scene, clearance)
        d = np.hypot(cand[:, None, 0] - cand[None, :, 0], cand[:, None, 1] - cand[None, :, 1])
        d = np.where(vis, d, 0.0)
        i, j = np.unravel_index(int(np.argmax(d)), d.shape)
        if d[i, j] <= 0.0:
            raise InputError(f"room {scene.room.name!r} has no clear straight line to drive")
        return DriveTrajectory(cand[[i, j]], speed, yaw_rate, duration, "shuttle")

    def _s(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Arc length along the path and signed speed at times t."""
        if self.mode == "shuttle":
            w = 2.0 * self.speed / self._length  # peak speed of the cosine profile = speed
            return (0.5 * self._length * (1.0 - np.cos(w * t)),
                    0.5 * self._length * w * np.sin(w * t))
        return np.remainder(self.speed * t, self._length), np.full_like(t, self.speed)

    def pose_at(self, t: FloatArray) -> FloatArray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        s, _ = self._s(t)
        if self.mode == "shuttle":
            a, b = self.waypoints
            u = (b - a) / self._length
            h = math.atan2(u[1], u[0])
            return np.column_stack([a[0] + s * u[0], a[1] + s * u[1], np.full_like(s, h)])
        p = self._pieces
        i = np.clip(np.searchsorted(p[:, 0], s, side="right") - 1, 0, len(p) - 1)
        ds = s - p[i, 0]
        x0, y0, h0, k = p[i, 1], p[i, 2], p[i, 3], p[i, 4]
        h = h0 + k * ds
        straight = np.abs(k) < 1e-12
        ks = np.where(straight, 1.0, k)
        x = np.where(straight, x0 + ds * np.cos(h0), x0 + (np.sin(h) - np.sin(h0)) / ks)
        y = np.where(straight, y0 + ds * np.sin(h0), y0 - (np.cos(h) - np.cos(h0)) / ks)
        return np.column_stack([x, y, _wrap(h)])

    def velocity_at(self, t: FloatArray) -> FloatArray:
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        s, v = self._s(t)
        pose = self.pose_at(t)
        if self.mode == "shuttle":
            omega = np.zeros_like(t)
        else:
            p = self._pieces
            i = np.clip(np.searchsorted(p[:, 0], s, side="right") - 1, 0, len(p) - 1)
            omega = p[i, 4] * v
        return np.column_stack([v * np.cos(pose[:, 2]), v * np.sin(pose[:, 2]), omega])

    def frame_count(self, period: float = NAV350_SCAN_PERIOD_S) -> int | None:
        return math.floor(self.duration / period + 1e-9)


def _loop_pieces(wp: FloatArray, radius: float) -> FloatArray | None:
    """Rows of (s0, x0, y0, heading0, curvature, length): straights and corner arcs."""
    k = len(wp)
    prev = np.roll(wp, 1, axis=0)
    nxt = np.roll(wp, -1, axis=0)
    u_in = wp - prev
    u_out = nxt - wp
    len_in = np.hypot(u_in[:, 0], u_in[:, 1])
    if (len_in < 1e-6).any():
        return None
    u_in = u_in / len_in[:, None]
    u_out = u_out / np.roll(len_in, -1)[:, None]
    phi = np.arctan2(u_in[:, 0] * u_out[:, 1] - u_in[:, 1] * u_out[:, 0], (u_in * u_out).sum(axis=1))
    if (np.abs(phi) > math.radians(160.0)).any():
        return None
    tan_len = radius * np.tan(np.abs(phi) / 2.0)
    # Both arcs on an edge must fit on it.
    if (tan_len + np.roll(tan_len, 1) > len_in - 1e-6).any():
        return None
    arc_start = wp - tan_len[:, None] * u_in
    arc_end = wp + tan_len[:, None] * u_out
    rows: list[tuple[float, float, float, float, float, float]] = []
    s = 0.0
    for i in range(k):
        b_prev = arc_end[i - 1]
        h_in = math.atan2(u_in[i, 1], u_in[i, 0])
        seg = float(np.hypot(*(arc_start[i] - b_prev)))
        rows.append((s, float(b_prev[0]), float(b_prev[1]), h_in, 0.0, seg))
        s += seg
        if abs(phi[i]) > 1e-9:
            arc = radius * abs(float(phi[i]))
            rows.append((s, float(arc_start[i, 0]), float(arc_start[i, 1]), h_in,
                         math.copysign(1.0 / radius, float(phi[i])), arc))
            s += arc
    return np.array(rows, dtype=np.float64)


def _visibility(cand: FloatArray, scene: Scene, clearance: float) -> np.ndarray:
    n = len(cand)
    i, j = np.triu_indices(n, 1)
    ok = segments_clear(cand[i], cand[j], scene, clearance)
    vis = np.zeros((n, n), dtype=bool)
    vis[i[ok], j[ok]] = True
    return vis | vis.T


def _find_loop(cand: FloatArray, vis: np.ndarray, scene: Scene, clearance: float, radius: float,
               rng: np.random.Generator, attempts: int = 400, keep: int = 8) -> FloatArray | None:
    """Random triangles and quadrilaterals of mutually visible points whose rounded path
    clears the walls; the longest of the first ``keep`` feasible ones."""
    best: FloatArray | None = None
    best_len = 0.0
    found = 0
    n = len(cand)
    for _ in range(attempts):
        a = int(rng.integers(n))
        nb = np.flatnonzero(vis[a])
        if len(nb) < 2:
            continue
        b = int(rng.choice(nb))
        common = np.flatnonzero(vis[b] & vis[a])
        if len(common) == 0:
            continue
        c = int(rng.choice(common))
        idx = [a, b, c]
        quad = np.flatnonzero(vis[c] & vis[a] & ~np.isin(np.arange(n), idx))
        if len(quad) and rng.random() < 0.6:
            idx.append(int(rng.choice(quad)))
        wp = cand[idx]
        pieces = _loop_pieces(wp, radius)
        if pieces is None:
            continue
        total = float(pieces[-1, 0] + pieces[-1, 5])
        # Arcs cut corners: check the rounded path itself, sampled every 0.2 m.
        traj = DriveTrajectory(wp, 1.0, 1.0 / radius, 1.0, "loop")
        pts = traj.pose_at(np.arange(0.0, total, 0.2))[:, :2]
        if not scene.is_free(pts, clearance).all():
            continue
        found += 1
        if total > best_len:
            best, best_len = wp, total
        if found >= keep:
            break
    return best
