"""A reference room from scans with known poses (``survey --use-logged-poses``, CARMEN bench).

Every valid return is mapped into the room frame with its scan's pose; the points are then
aggregated per grid cell (robust centre = mean of the cell's points, sigma = their spread,
floored), keeping cells seen by enough returns. The result is a ``roompose.room/1`` room with
``points`` only; the localizer estimates the local normals from them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from roompose.core.geom import transform_points
from roompose.core.prefilter import prefilter
from roompose.core.room import MAX_POINTS, MapAccuracy, Room
from roompose.core.types import FloatArray, Pose2D, Scan


def map_from_poses(
    scans: Sequence[Scan],
    poses: Sequence[Pose2D],
    name: str,
    cell: float = 0.05,
    min_hits: int = 1,
    sigma_floor: float = 0.005,
    max_range: float = 30.0,
    pose_sigma_xy_m: float = 0.02,
    pose_sigma_theta_rad: float = 0.003,
) -> Room:
    """Aggregate the scans' points at their poses into a points-only room.

    ``min_hits`` is 1: every cell a filtered return falls in is kept. ``prefilter`` has already
    dropped the isolated returns (mixed pixels at depth jumps) a hit count would catch, and a
    count of 2 mostly drops far walls: at 10 m a 1° scanner's returns are 17 cm apart, so a
    5 cm cell there is hit twice only where two scans overlap. On the edmonton log (1° beams)
    a count of 2 kept 3 103 of 14 632 cells, and at the logged poses a median 62 % of the odd
    scans' points lay within 10 cm of the map against 93 % with every cell (docs/realdata.md).

    The logged poses are estimates too (a SLAM solution): the map is no better than they are,
    and the room says so in its ``accuracy`` (``pose_sigma_xy_m``, ``pose_sigma_theta_rad``),
    which the localizer takes as the floor of every frame's covariance. 2 cm and 0.003 rad:
    the logged poses of the eight shared logs disagree locally by a median 14-29 mm (an odd
    scan ICP-aligned to its two even neighbours; docs/realdata.md, "The map").
    """
    if len(scans) != len(poses):
        raise ValueError("one pose per scan is needed")
    parts: list[FloatArray] = []
    for scan, pose in zip(scans, poses, strict=True):
        fp = prefilter(scan)
        keep = fp.ranges <= max_range
        xy = fp.xy[keep]
        parts.append(transform_points(pose.as_array(), xy))
    allp = np.vstack(parts) if parts else np.zeros((0, 2))
    if allp.shape[0] == 0:
        return Room(name=name, points=np.zeros((0, 3)), meta={"source": "logged-poses", "frames": len(scans)})
    mx, my, sigma, counts = _cells(allp, cell, sigma_floor)
    ok = counts >= min_hits
    pts = np.column_stack([mx[ok], my[ok], sigma[ok]])
    if pts.shape[0] > MAX_POINTS:
        # Keep the best-supported cells within the document's limit.
        order = np.argsort(-counts[ok])[:MAX_POINTS]
        pts = pts[np.sort(order)]
    return Room(
        name=name,
        points=pts,
        meta={"source": "logged-poses", "frames": len(scans), "cell_m": cell},
        accuracy=MapAccuracy(pose_sigma_xy_m, pose_sigma_theta_rad),
    )


def _cells(allp: FloatArray, cell: float, sigma_floor: float) -> tuple[FloatArray, FloatArray, FloatArray,
                                                                        NDArray[np.int64]]:
    """Per occupied ``cell`` of the points ``allp`` (n, 2): the mean x and y, the spread across
    the wall (floored) and the number of points, each (m,)."""
    ij = np.floor(allp / cell).astype(np.int64)
    ij -= ij.min(axis=0)
    key = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    sx = np.bincount(inv, allp[:, 0])
    sy = np.bincount(inv, allp[:, 1])
    sxx = np.bincount(inv, allp[:, 0] ** 2)
    syy = np.bincount(inv, allp[:, 1] ** 2)
    sxy = np.bincount(inv, allp[:, 0] * allp[:, 1])
    mx, my = sx / counts, sy / counts
    a = sxx / counts - mx**2
    d = syy / counts - my**2
    b = sxy / counts - mx * my
    # Spread across the wall: the smaller eigenvalue of the cell's 2x2 covariance (the larger
    # one is just the cell's extent along the wall).
    lam = 0.5 * (a + d) - np.sqrt(np.maximum(0.25 * (a - d) ** 2 + b * b, 0.0))
    sigma = np.maximum(np.sqrt(np.maximum(lam, 0.0)), sigma_floor)
    return mx, my, sigma, counts.astype(np.int64)
