"""Wrong odometry against the default localizer: is a frame ever ``tracking`` off the truth?

Three test rooms (the box hall, the L-shaped room, the paper's hall; ``tests/helpers/localize``'s
ray caster, not the simulator), eight random start poses each, and four odometry faults from
frame 5 of 12 (8 Hz, 1440 beams):

- ``stuck``: the vehicle drives at 1 m/s along its heading, the odometry reports it standing;
- ``over``: the same drive, the odometry reports three times the distance;
- ``glitch``: the vehicle stands, the odometry jumps 1 m forward once;
- ``glitch-side``: the vehicle stands, the odometry jumps 1 m sideways once.

Prints, per scenario, the frames reported ``tracking`` more than 5 cm from the truth (frame,
metres), and the totals. About 30 s on the 2-core machine.

Usage (from the repository's root): ``PYTHONPATH=service:. python scripts/odometry_faults.py``.
"""

from __future__ import annotations

import math

import numpy as np
from tests.helpers.localize import (
    PERIOD,
    PERIOD_MS,
    box_hall,
    inside_poses,
    lshape,
    make_scan,
    paper_hall,
    position_error_m,
)

from roompose.core.localizer import Localizer
from roompose.core.types import Pose2D

FRAMES = 12
FAULT_FRAME = 5
SPEED_M_S = 1.0
WRONG_M = 0.05
FAULTS = ("stuck", "over", "glitch", "glitch-side")


def run_scenario(room_name: str, start: np.ndarray, fault: str, rng: np.random.Generator) -> list[tuple[int, float]]:
    """The frames (index, error m) reported ``tracking`` more than ``WRONG_M`` off."""
    rooms = {"box": box_hall, "lshape": lshape, "paper": paper_hall}
    room = rooms[room_name]()
    loc = Localizer(room, field_res=0.05)
    loc.set_initial_pose(float(start[0]), float(start[1]), float(start[2]), 0.05, 0.03)
    heading = np.array([math.cos(start[2]), math.sin(start[2]), 0.0])
    v = SPEED_M_S if fault in ("stuck", "over") else 0.0
    odo = np.zeros(3)  # odometry frame: x along the start heading
    wrong = []
    for k in range(FRAMES):
        truth = start + heading * v * PERIOD * k
        if k > 0 and v:
            factor = 1.0 if k < FAULT_FRAME else (0.0 if fault == "stuck" else 3.0)
            odo[0] += v * PERIOD * factor
        if k == FAULT_FRAME and fault == "glitch":
            odo[0] += 1.0
        if k == FAULT_FRAME and fault == "glitch-side":
            odo[1] += 1.0
        twist = np.array([v, 0.0, 0.0]) if v else None
        est = loc.update(make_scan(room, truth, rng, twist=twist, stamp_ms=PERIOD_MS * k),
                         odom=Pose2D(float(odo[0]), float(odo[1]), float(odo[2])))
        if est.status == "tracking":
            err = position_error_m(est.pose, truth)
            if err > WRONG_M:
                wrong.append((k, round(err, 3)))
    return wrong


def main() -> None:
    scenarios = bad_scenarios = bad_frames = 0
    for room_name, make_room in (("box", box_hall), ("lshape", lshape), ("paper", paper_hall)):
        for seed in range(8):
            rng = np.random.default_rng(100 + seed)
            start = inside_poses(make_room(), 1, rng, clearance=1.2)[0]
            for fault in FAULTS:
                wrong = run_scenario(room_name, start, fault, rng)
                scenarios += 1
                bad_scenarios += bool(wrong)
                bad_frames += len(wrong)
                print(f"{room_name:6s} start {seed} {fault:11s} tracking > {WRONG_M} m off: {wrong}", flush=True)
    print(f"{scenarios} scenarios, {scenarios * FRAMES} frames: {bad_scenarios} scenarios and "
          f"{bad_frames} frames reported tracking > {WRONG_M} m off")


if __name__ == "__main__":
    main()
