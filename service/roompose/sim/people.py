"""People: circles (r ≈ 0.25 m) walking through the room, occluding walls and adding returns.

Each person walks a closed polyline of random free waypoints at constant speed, so the
positions are a pure function of time (the emulator can ask for any instant).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from roompose.core.types import FloatArray
from roompose.sim.geometry import Scene, segments_clear
from roompose.sim.trajectory import random_static_poses


@dataclass(frozen=True)
class People:
    """``count`` people of ``radius`` walking at ``speed`` (m/s); deterministic per seed.

    Call :meth:`bind` with the scene before use (``simulate_frames`` does it).
    """

    count: int = 0
    radius: float = 0.25
    speed: float = 1.0
    seed: int = 0
    waypoints: int = 6
    _paths: tuple[FloatArray, ...] = field(default=(), repr=False, compare=False)
    _cum: tuple[FloatArray, ...] = field(default=(), repr=False, compare=False)

    @property
    def bound(self) -> bool:
        return len(self._paths) == self.count

    def bind(self, scene: Scene) -> People:
        """Plan every person's walk in ``scene`` (a pure function of the seed)."""
        if self.count == 0 or self.bound:
            return self
        rng = np.random.default_rng([self.seed, 0x9E0])
        clearance = self.radius + 0.1
        paths: list[FloatArray] = []
        cums: list[FloatArray] = []
        for _ in range(self.count):
            pts = [random_static_poses(scene, 1, clearance, int(rng.integers(2**31)))[0, :2]]
            tries = 0
            while len(pts) < self.waypoints and tries < 200:
                tries += 1
                nxt = random_static_poses(scene, 1, clearance, int(rng.integers(2**31)))[0, :2]
                if segments_clear(pts[-1][None], nxt[None], scene, clearance)[0]:
                    pts.append(nxt)
            # Walk back along the same waypoints so the closed walk never crosses a wall.
            walk = np.array(pts + pts[-2:0:-1] if len(pts) > 1 else pts * 2, dtype=np.float64)
            closed = np.vstack([walk, walk[:1]])
            seg = np.hypot(*np.diff(closed, axis=0).T)
            paths.append(closed)
            cums.append(np.concatenate([[0.0], np.cumsum(seg)]))
        return People(self.count, self.radius, self.speed, self.seed, self.waypoints,
                      tuple(paths), tuple(cums))

    def circles_at(self, t: FloatArray) -> FloatArray:
        """Circles (n, count, 3) of every person at each time t (n,)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        out = np.empty((len(t), self.count, 3))
        if not self.bound:
            raise RuntimeError("People.bind(scene) must be called before circles_at")
        for j, (path, cum) in enumerate(zip(self._paths, self._cum, strict=True)):
            total = cum[-1]
            if total <= 0.0:
                out[:, j, 0:2] = path[0]
            else:
                s = np.remainder(self.speed * t + 0.37 * j * total, total)
                out[:, j, 0] = np.interp(s, cum, path[:, 0])
                out[:, j, 1] = np.interp(s, cum, path[:, 1])
        out[:, :, 2] = self.radius
        return out
