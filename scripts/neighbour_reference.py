"""The odometry run's error against a second reference, on the shared CARMEN logs.

``roompose bench --only realdata`` scores every localized (odd) scan against its logged pose.
Where the logged poses disagree among themselves, that score is partly the log's: the bench's
"local consistency" aligns each odd scan by the peer's ICP to its two even neighbours at their
logged poses and reports how far it moves. This script puts that neighbour pose beside the
logged one for each scan of the bench's odometry run, and counts, of the scans more than
100 mm from their logged pose, those nearer the neighbour pose. Neither reference is the
truth: the neighbour pose carries the ICP's and the neighbours' own errors. What the two
together show is where a large error is the log disagreeing with itself.

Usage (from the repository's root): ``python scripts/neighbour_reference.py [LOG ...]``
(default: every log in ``shared/data/carmen``). Prints per log the error's median / p95 mm
against each reference and the split of the scans more than 100 mm off.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from roompose.benchmarks import realdata as rd
from roompose.core.types import PoseEstimate

BIG_M = 0.1


def _odometry_run(log: rd.LogData) -> dict[int, PoseEstimate]:
    """The bench protocol's odometry run on ``log``: each localized scan's estimate."""
    ours: dict[int, PoseEstimate] = {}

    def keep(run: str, k: int, est: PoseEstimate) -> None:
        if run == "odometry":
            ours[k] = est

    rd.protocol(log, with_peer=False, on_estimate=keep)
    return ours


def main(names: list[str]) -> None:
    for path in rd.carmen_logs():
        name = rd.log_name(path)
        if names and name not in names:
            continue
        log = rd.load_log(path)
        ours = _odometry_run(log)
        to_logged: list[float] = []
        to_neighbours: list[float] = []
        big = big_nearer = 0
        for k, est in ours.items():
            i = 2 * k + 1  # the run's k-th scan is the log's i-th
            if est.pose is None or i + 1 >= len(log.scans):
                continue
            nb = rd.neighbour_fit(log, i)
            if nb is None:
                continue
            truth = log.poses[i]
            a = math.hypot(est.pose.x - truth.x, est.pose.y - truth.y)
            b = math.hypot(est.pose.x - float(nb[0]), est.pose.y - float(nb[1]))
            to_logged.append(a)
            to_neighbours.append(b)
            if a > BIG_M:
                big += 1
                big_nearer += b < a
        la, nb_ = 1e3 * np.array(to_logged), 1e3 * np.array(to_neighbours)
        print(f"{name}: {la.size} scans; against the logged pose median {np.median(la):.1f} / "
              f"p95 {np.percentile(la, 95):.1f} mm, against the neighbour pose median "
              f"{np.median(nb_):.1f} / p95 {np.percentile(nb_, 95):.1f} mm; "
              f"{big} more than {1e3 * BIG_M:.0f} mm off the logged pose, {big_nearer} of them "
              f"nearer the neighbour pose")


if __name__ == "__main__":
    main(sys.argv[1:])
