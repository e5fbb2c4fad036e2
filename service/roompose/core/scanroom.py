"""A scan's returns in the room frame, for display: the operator page draws the latest scan
over the room it was localized in."""

from __future__ import annotations

import math

import numpy as np

from roompose.core.deskew import deskew
from roompose.core.geom import compose, transform_points, twist_between
from roompose.core.scanpoints import scan_to_points
from roompose.core.types import FloatArray, Scan

#: Poses further apart than this say nothing about the motion during one revolution.
MAX_TWIST_DT_S = 0.5


def scan_in_room(
    scan: Scan,
    T_room_vehicle: FloatArray,
    T_vehicle_sensor: FloatArray,
    max_points: int,
    *,
    T_room_vehicle_next: FloatArray | None = None,
    next_dt_s: float = 0.0,
) -> tuple[FloatArray, FloatArray, int, int]:
    """The valid returns of ``scan`` mapped into the room frame, evenly decimated.

    Poses are (3,) arrays (x m, y m, theta rad); ``T_room_vehicle`` is the pose at the scan's
    start (``stamp_ms``). With the pose of the following scan, ``next_dt_s`` seconds later
    (whose start is this scan's end), the returns are de-skewed by the constant twist between
    the two: the motion during exactly this revolution (a turning forklift smears an
    undistorted scan by decimetres). Without it every beam uses the start pose.

    Returns (points (k, 2) in metres with k ≤ ``max_points``, ``T_room_sensor`` (3,), the
    number of valid returns, the decimation step).
    """
    sp = scan_to_points(scan)
    n = len(sp.xy)
    step = max(1, math.ceil(n / max(1, max_points)))
    mount = np.asarray(T_vehicle_sensor, np.float64)
    T_room_sensor = compose(np.asarray(T_room_vehicle, np.float64), mount)
    xy = np.ascontiguousarray(sp.xy[::step])
    if T_room_vehicle_next is not None and 0.0 < next_dt_s <= MAX_TWIST_DT_S:
        next_sensor = compose(np.asarray(T_room_vehicle_next, np.float64), mount)
        xy = deskew(xy, sp.times[::step], twist_between(T_room_sensor, next_sensor, next_dt_s))
    return transform_points(T_room_sensor, xy), T_room_sensor, n, step
