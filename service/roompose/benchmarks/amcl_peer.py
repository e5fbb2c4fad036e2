"""A second peer for the real-data benchmark: Nav2's AMCL through the PyPI ``amcl`` bindings.

The bindings are GPL-3.0: a measuring stick only, never a dependency. They are not in
``requirements.lock`` or any extra; the benchmark uses them when they are installed
(``pip install amcl``) and reports the row as skipped otherwise.

How they are wired (read from the bindings' source, ``src/amcl.cpp`` of version 0.1.2, and
checked on the first scans of every log the benchmark runs: ``realdata._amcl_row``):

- ``create_occupancy_grid_from_list(rows, scale, origin_x, origin_y)`` takes rows along y and
  columns along x; the origin is the *centre* of cell (0, 0) (the bindings add half the map to
  it, as Nav2's ``convertMap`` does, and AMCL rounds a position to the nearest cell of
  that lattice): :func:`occupancy_rows`.
- 0 is free, 100 occupied, anything else unknown. The laser model is Nav2's beam model (ray
  casting through the grid; the bindings offer no likelihood field), so the map's points are
  drawn one cell wider (3 x 3): a wall drawn from scan points 5-8 cm apart otherwise has gaps
  a ray passes through. A ray then stops one cell (2.5 cm) before the wall's points.
- ``set_map`` recreates the laser model, so ``set_laser_pose`` comes after it.
- ``update(scan, odom)`` runs the motion model on the increment since the last cumulative
  odometry pose, the beam model and a resampling on every call (no ``update_min_d`` gate);
  the first call after ``set_initial_pose`` takes its odometry pose as the reference (no
  motion).
- ``get_pose_mean`` is the weighted mean of all particles (Nav2 publishes its best cluster's).

Configured as Nav2 ships it (``nav2_params.yaml``: 500-2000 particles, 60 beams, z_short 0.05,
z_max 0.05, lambda_short 0.1, no random recovery particles) except in three places, all in the
peer's favour, measured over the eight logs' runs with odometry (``roompose bench --only
realdata``, docs/realdata.md "A second peer"):

- the motion noise: Nav2's default α = 0.2 is a generic robot's; here AMCL gets the α₁-α₄ of
  roompose's own odometry model (``core.motion.MotionNoise``), so both localizers assume the
  same odometry. With α = 0.2 it lost intel within a few scans (its odd scans are 2 m apart:
  a 0.9 m spread per step);
- the beam model: with 5 cm cells, Nav2's z_hit 0.5, z_rand 0.5, sigma_hit 0.2 m left a median
  80-572 mm; z_hit 0.95, z_rand 0.05 with sigma_hit 0.1 m gave 60-138 mm (two runs), better
  on every log than the same with 0.05 m (68-198 mm). The grid's cells are then finer than
  Nav2's usual map (``CELL_M``).

The bindings seed their random numbers from the machine (``std::random_device``), so AMCL's
figures vary from run to run by a few millimetres (intel 60.6, 64.1 and 59.8 mm in three runs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import binary_dilation

from roompose.core.motion import MotionNoise
from roompose.core.room import Room
from roompose.core.types import FloatArray, Pose2D, Scan

#: m: cell size of the occupancy grid. Finer than a SLAM map's usual 5 cm, in AMCL's favour:
#: in the bench, with 5 cm cells its median was 59.8-132 mm, with 2.5 cm 51.3-97.2 mm (fhw
#: 132 -> 94.3 mm; seattle 59.8 -> 64.1 mm, the one log not better), for more CPU (edmonton
#: 74 -> 268 ms per scan).
CELL_M = 0.025
#: m: free margin around the map's points.
MARGIN_M = 1.0
PARTICLES = (500, 2000)
#: z_hit, z_short, z_max, z_rand, sigma_hit (m), lambda_short, chi_outlier (unused by the beam
#: model), max_beams: Nav2's, with the sharper hit model of the module's docstring.
BEAM_MODEL = (0.95, 0.05, 0.05, 0.05, 0.1, 0.1, 0.05, 60)


def available() -> bool:
    """Whether the ``amcl`` bindings are installed."""
    try:
        import amcl  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True, slots=True)
class OccupancyRows:
    """An occupancy grid as the bindings take it: ``rows`` (ny, nx) of 0 (free) or 100
    (occupied), row j along y; ``origin_xy`` is the centre of cell (0, 0)."""

    rows: NDArray[np.int16]
    cell_m: float
    origin_xy: tuple[float, float]


def occupancy_rows(points_xy: FloatArray, cell_m: float = CELL_M, margin_m: float = MARGIN_M,
                   dilate: int = 1) -> OccupancyRows:
    """The grid of a map's points (n, 2): a point falls in the cell whose centre is nearest;
    each occupied cell also marks its neighbours within ``dilate`` cells."""
    lo = points_xy.min(axis=0) - margin_m
    hi = points_xy.max(axis=0) + margin_m
    nx, ny = (np.ceil((hi - lo) / cell_m).astype(int) + 1).tolist()
    ij = np.floor((points_xy - lo) / cell_m + 0.5).astype(np.intp)
    occ = np.zeros((ny, nx), dtype=bool)
    occ[ij[:, 1], ij[:, 0]] = True
    if dilate > 0:
        occ = binary_dilation(occ, np.ones((2 * dilate + 1, 2 * dilate + 1), dtype=bool))
    return OccupancyRows(np.where(occ, 100, 0).astype(np.int16), cell_m, (float(lo[0]), float(lo[1])))


class AmclPeer:
    """Nav2's AMCL over one map, fed scans and cumulative odometry poses in sequence."""

    def __init__(self, room: Room, noise: MotionNoise | None = None, origin_as_centre: bool = False) -> None:
        """``origin_as_centre`` passes the map's centre as the grid's origin: the wrong
        convention, for the benchmark's wiring check only."""
        import amcl

        assert room.points is not None
        self._amcl: Any = amcl
        g = occupancy_rows(room.points[:, :2])
        ox, oy = g.origin_xy
        if origin_as_centre:
            ny, nx = g.rows.shape
            ox, oy = ox + nx * g.cell_m / 2, oy + ny * g.cell_m / 2
        self._grid = amcl.create_occupancy_grid_from_list(g.rows.tolist(), g.cell_m, ox, oy)
        self.noise = noise or MotionNoise()

    def start(self, pose: Pose2D, sigma_xy: float, sigma_theta: float) -> None:
        a = self._amcl
        n = self.noise
        self._pf = a.AMCL(PARTICLES[0], PARTICLES[1], 0.0, 0.0,
                          a.MotionParameters(n.alpha1, n.alpha2, n.alpha3, n.alpha4, n.alpha5),
                          a.LaserParameters(*BEAM_MODEL), "differential")
        self._pf.set_map(self._grid)
        self._pf.set_laser_pose(a.Vector3D(0.0, 0.0, 0.0))  # after set_map, which resets it
        self._pf.set_initial_pose(a.Vector3D(pose.x, pose.y, pose.theta),
                                  a.create_diagonal_covariance(sigma_xy**2, sigma_xy**2, sigma_theta**2))

    def update(self, scan: Scan, odom: Pose2D) -> FloatArray:
        """The pose (3,) after this scan and the odometry pose at its stamp."""
        r = np.asarray(scan.ranges, dtype=np.float64)
        # No return: beyond the maximum range, which the beam model counts as a max reading.
        r = np.where(np.isfinite(r) & (r > 0.0), r, scan.range_max + 1.0)
        beams = self._amcl.create_laser_scan_from_list(np.column_stack([r, scan.angles()]).tolist(),
                                                       float(scan.range_max))
        self._pf.update(beams, self._amcl.Vector3D(odom.x, odom.y, odom.theta))
        p = self._pf.get_pose_mean()
        return np.array([p.x, p.y, p.theta])


__all__ = ["AmclPeer", "OccupancyRows", "available", "occupancy_rows"]
