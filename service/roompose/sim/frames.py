"""Frames with ground truth: the simulator's public product.

Frame k starts at ``t = t0 + k * scan_period`` (8 Hz), its device stamp is
``stamp0_ms + round(1000 t)``, and it is simulated from a random generator seeded with
``(seed, k)`` — so any frame can be rebuilt on its own (the emulator computes frames at
wall-clock time; tests recompute the truth of a stamp).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from roompose.core.room import Room
from roompose.core.types import FloatArray, Pose2D, Scan
from roompose.sim.geometry import Scene
from roompose.sim.people import People
from roompose.sim.sensor import Measurement, SensorModel, measure
from roompose.sim.trajectory import Trajectory


@dataclass(frozen=True)
class SimFrame:
    """One simulated frame and its ground truth.

    ``scan`` is what the device reports (ranges NaN where there is no return, rssi, the
    device's own reflector observations and pose). ``truth_start`` is the sensor pose at
    ``scan.stamp_ms`` (beam 0), ``truth_end`` at the last beam. ``true_ranges``, ``mixed`` and
    ``hit_kind`` expose the noise-free centre ranges, the mixed-pixel beams and what each beam
    hit (``roompose.sim.sensor.HIT_*``) for tests and benchmarks.
    """

    scan: Scan
    truth_start: Pose2D
    truth_end: Pose2D
    t: float
    index: int
    true_ranges: FloatArray
    mixed: np.ndarray
    hit_kind: np.ndarray

    def to_truth_json(self) -> dict[str, Any]:
        """One JSONL line of ground truth: the pose at ``stamp_ms`` on top, the end pose nested."""
        s, e = self.truth_start, self.truth_end
        out: dict[str, Any] = {
            "index": self.index,
            "stamp_ms": self.scan.stamp_ms,
            "t": round(self.t, 6),
            "x": round(s.x, 6),
            "y": round(s.y, 6),
            "theta": round(s.theta, 6),
            "end": {"x": round(e.x, 6), "y": round(e.y, 6), "theta": round(e.theta, 6)},
        }
        dp = self.scan.device_pose
        if dp is not None:
            out["device"] = {"x": round(dp.x, 6), "y": round(dp.y, 6), "theta": round(dp.theta, 6),
                             "reflectors_used": dp.reflectors_used}
        return out


class FrameSimulator:
    """Simulates frame k of a room, trajectory, sensor model, people and seed on demand."""

    def __init__(self, room: Room | Scene, trajectory: Trajectory, *, seed: int = 0,
                 model: SensorModel | None = None, people: int | People = 0, t0: float = 0.0,
                 stamp0_ms: int = 0) -> None:
        self.scene = room if isinstance(room, Scene) else Scene.from_room(room)
        self.trajectory = trajectory
        self.seed = int(seed)
        self.model = model or SensorModel()
        crowd = people if isinstance(people, People) else People(int(people), seed=self.seed)
        self.people = crowd.bind(self.scene)
        self.t0 = float(t0)
        self.stamp0_ms = int(stamp0_ms)

    def time_of(self, k: int) -> float:
        return self.t0 + k * self.model.scan_period

    def stamp_of(self, k: int) -> int:
        return self.stamp0_ms + round(1000.0 * self.time_of(k))

    def index_for_stamp(self, stamp_ms: int) -> int:
        return round(((stamp_ms - self.stamp0_ms) / 1000.0 - self.t0) / self.model.scan_period)

    def truth(self, k: int) -> tuple[Pose2D, Pose2D]:
        t = self.time_of(k)
        p = self.trajectory.pose_at(np.array([t, t + self.model.time_increment * (self.model.beams - 1)]))
        return Pose2D.from_array(p[0]), Pose2D.from_array(p[1])

    def frame(self, k: int) -> SimFrame:
        m = self.model
        t = self.time_of(k)
        tb: FloatArray = t + m.time_increment * np.arange(m.beams, dtype=np.float64)
        poses = self.trajectory.pose_at(tb)
        crowd = self.people.circles_at(tb) if self.people.count else None
        rng = np.random.default_rng([self.seed, k])
        meas: Measurement = measure(self.scene, poses, m, rng, crowd)
        stamp = self.stamp_of(k)
        dev = meas.device_pose
        if dev is not None:
            dev = type(dev)(dev.x, dev.y, dev.theta, dev.reflectors_used, dev.mean_deviation,
                            dev.nav_mode, stamp)
        scan = Scan(
            ranges=meas.ranges, angle_start=m.angle_start, angle_step=m.angle_step,
            stamp_ms=stamp, time_increment=m.time_increment, range_min=m.min_range,
            range_max=m.max_range, rssi=meas.rssi, device_pose=dev, reflectors=meas.reflectors,
        )
        return SimFrame(
            scan=scan, truth_start=Pose2D.from_array(poses[0]),
            truth_end=Pose2D.from_array(poses[-1]), t=t, index=k,
            true_ranges=meas.true_ranges, mixed=meas.mixed, hit_kind=meas.hit_kind,
        )


def simulate_frames(room: Room | Scene, trajectory: Trajectory, n_frames: int | None = None, *,
                    seed: int = 0, model: SensorModel | None = None, people: int | People = 0,
                    t0: float = 0.0, stamp0_ms: int = 0) -> list[SimFrame]:
    """Frames 0..n_frames-1 (default: the trajectory's own frame count)."""
    sim = FrameSimulator(room, trajectory, seed=seed, model=model, people=people, t0=t0,
                         stamp0_ms=stamp0_ms)
    if n_frames is None:
        n_frames = trajectory.frame_count(sim.model.scan_period)
        if n_frames is None:
            raise ValueError("an endless trajectory needs n_frames")
    return [sim.frame(k) for k in range(int(n_frames))]

