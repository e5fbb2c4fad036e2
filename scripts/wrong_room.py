"""A sensor given the wrong room: what the localizer reports, and why a see-through test of
each frame does not tell the two cases apart on maps drawn from scans.

Part 1 drives the service bench's drive (the paper hall, ``DriveTrajectory.through_room``,
seed 3) and localizes it against another built-in room, from the drive's first true pose as
its initial pose (σ 0.25 m / 0.1 rad, as the bench posts it), and against its own room as the
control. It prints each run's statuses and matched shares.

Part 2 measures, at a pose, the share of beams that pass through a mapped wall: each beam is
marched through the room's distance grid in half-cell steps up to 0.3 m short of its return,
and it passes through when a step lands within 0.75 of a cell of a wall sample. The share is
printed for both runs of part 1 and at the logged poses of the odd scans of every shared
CARMEN log, with the map drawn from the even scans as ``roompose bench --only realdata``
draws it.

Usage (from the repository's root): ``python scripts/wrong_room.py [ROOM]`` (default
``warehouse``).
"""

from __future__ import annotations

import collections
import math
import sys

import numpy as np

from roompose.benchmarks import realdata as rd
from roompose.core.fields import RoomField
from roompose.core.localizer import Localizer
from roompose.core.mapping import map_from_poses
from roompose.core.methods import make_localizer
from roompose.core.prefilter import prefilter
from roompose.core.room import Room
from roompose.core.types import FloatArray, Scan
from roompose.sim import DriveTrajectory, builtin_room, simulate_frames

FRAMES = 300
SEED = 3
BEAM_STRIDE = 4
SHORT_OF_RETURN_M = 0.3


def through_share(field: RoomField, scan: Scan, T_room_sensor: FloatArray) -> float:
    """Share of ``scan``'s beams (every ``BEAM_STRIDE``-th valid one) that pass through a mapped
    wall at ``T_room_sensor`` (3,)."""
    fp = prefilter(scan)
    xy, r = fp.xy[::BEAM_STRIDE], fp.ranges[::BEAM_STRIDE]
    keep = r > SHORT_OF_RETURN_M + 0.2
    xy, r = xy[keep], r[keep]
    if r.size == 0:
        return 0.0
    c, s = math.cos(T_room_sensor[2]), math.sin(T_room_sensor[2])
    u = xy / r[:, None]
    ux, uy = c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]
    step = 0.5 * field.res
    length = r - SHORT_OF_RETURN_M
    t = np.arange(1, math.ceil(float(length.max()) / step) + 1) * step
    h, w = field.shape
    ix = ((T_room_sensor[0] + ux[:, None] * t - field.origin[0]) / field.res).astype(np.intp)
    iy = ((T_room_sensor[1] + uy[:, None] * t - field.origin[1]) / field.res).astype(np.intp)
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h) & (t[None, :] < length[:, None])
    np.clip(ix, 0, w - 1, out=ix)
    np.clip(iy, 0, h - 1, out=iy)
    through = ((field.dist[iy, ix] < 0.75 * field.res) & inside).any(axis=1)
    return float(through.mean())


def _default(room: Room) -> Localizer:
    loc = make_localizer(room, "default")
    assert isinstance(loc, Localizer)
    return loc


def _pcts(v: list[float]) -> str:
    a = np.asarray(v)
    return "p5 / p50 / p95 / max " + " / ".join(f"{x:.2f}" for x in np.percentile(a, [5, 50, 95, 100]))


def sim_runs(other: str) -> None:
    hall = builtin_room("paper")
    sim = simulate_frames(hall, DriveTrajectory.through_room(hall, speed=1.0, seed=SEED), FRAMES, seed=SEED)
    for name in ("paper", other):
        loc = _default(builtin_room(name))
        p0 = sim[0].truth_start
        loc.set_initial_pose(p0.x, p0.y, p0.theta, 0.25, 0.1)
        statuses: collections.Counter[str] = collections.Counter()
        matched: list[float] = []
        through: list[float] = []
        for f in sim:
            est = loc.update(f.scan)
            statuses[est.status] += 1
            if est.status == "tracking" and est.pose is not None:
                matched.append(est.matched_ratio)
                through.append(through_share(loc.field, f.scan, est.pose.as_array()))
        print(f"paper-hall drive localized in {name!r}: {dict(statuses)}")
        if matched:
            print(f"  its `tracking` frames: matched {_pcts(matched)}; beams through walls {_pcts(through)}")


def logged_poses() -> None:
    for path in rd.carmen_logs():
        log = rd.load_log(path)
        room = map_from_poses(log.scans[0::2], log.poses[0::2], log.name)
        field = _default(room).field
        shares = [through_share(field, log.scans[k], log.poses[k].as_array())
                  for k in range(1, len(log.scans), 2)]
        print(f"{log.name}: beams through walls at the logged poses {_pcts(shares)}")


if __name__ == "__main__":
    sim_runs(sys.argv[1] if len(sys.argv) > 1 else "warehouse")
    logged_poses()
