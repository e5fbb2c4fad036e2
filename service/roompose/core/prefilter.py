"""Raw-scan filtering before the fit: mixed pixels, jump edges and isolated returns.

At a depth discontinuity a beam's footprint straddles the near and the far surface and the
device reports a range somewhere between (a "mixed pixel" or veiling point) that lies on no
wall. Beams next to a large range jump are therefore dropped, as are returns whose two
neighbours both disagree with them (dust, glass glints). Everything is vectorised over the
beam array; beam order is the scan's angular order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roompose.core.types import FloatArray, Scan


@dataclass(frozen=True, slots=True)
class FilterOptions:
    jump_abs: float = 0.08  # m: a range step larger than this ...
    jump_rel: float = 0.03  # ... and than this share of the range is a discontinuity
    oblique: float = 3.0  # allowed range change per beam, in units of r·Δφ
    drop_edges: bool = True


@dataclass(frozen=True, slots=True)
class FilteredPoints:
    xy: FloatArray  # (n, 2) sensor frame
    ranges: FloatArray
    times: FloatArray  # s after the stamp
    index: np.ndarray  # beam index
    n_valid: int  # valid returns before filtering


@dataclass(frozen=True, slots=True)
class BeamTable:
    """cos / sin of every beam angle of one scan geometry (reused frame after frame)."""

    n: int
    angle_start: float
    angle_step: float
    cos: FloatArray
    sin: FloatArray

    @staticmethod
    def for_scan(scan: Scan) -> BeamTable:
        a = scan.angle_start + scan.angle_step * np.arange(scan.n, dtype=np.float64)
        return BeamTable(scan.n, scan.angle_start, scan.angle_step, np.cos(a), np.sin(a))

    def matches(self, scan: Scan) -> bool:
        return (self.n == scan.n and self.angle_start == scan.angle_start
                and self.angle_step == scan.angle_step)


def prefilter(
    scan: Scan, options: FilterOptions | None = None, table: BeamTable | None = None
) -> FilteredPoints:
    """Valid, filtered returns of ``scan`` in the sensor frame. ``table`` caches the beam trig."""
    opt = options or FilterOptions()
    r_all = scan.ranges
    with np.errstate(invalid="ignore"):
        valid = (r_all >= scan.range_min) & (r_all <= scan.range_max)  # NaN compares False
    idx = np.flatnonzero(valid)
    n = idx.shape[0]
    r = r_all[idx].astype(np.float64, copy=False)
    if table is None or not table.matches(scan):
        table = BeamTable.for_scan(scan)
    times: FloatArray = idx.astype(np.float64) * float(scan.time_increment)
    if n < 3:
        xy = np.column_stack([r * table.cos[idx], r * table.sin[idx]])
        return FilteredPoints(xy, r, times, idx, n)
    # Neighbours in beam order; a missing beam between two valid ones also counts as a gap.
    gap = np.diff(idx) > 1
    step = np.abs(np.diff(r))
    # A smooth wall seen obliquely changes range by about r·Δφ·tan(incidence) per beam, so
    # coarse scanners (1° steps) get a proportionally larger threshold (tan 72° ≈ 3).
    near = np.minimum(r[:-1], r[1:])
    k = max(opt.jump_rel, opt.oblique * abs(scan.angle_step))
    jump = (step > opt.jump_abs) & (step > k * near)
    jump |= gap
    if scan.angle_step * scan.n >= 2 * np.pi - 1e-6:
        # A full revolution wraps: the last beam neighbours the first.
        wstep = abs(float(r[-1] - r[0]))
        wrap = bool(wstep > opt.jump_abs and wstep > k * min(r[-1], r[0]))
        wrap |= bool(idx[0] != 0 or idx[-1] != scan.n - 1)
    else:
        wrap = True
    left = np.empty(n, dtype=bool)
    right = np.empty(n, dtype=bool)
    left[0] = wrap
    left[1:] = jump  # discontinuity before point i
    right[:-1] = jump  # discontinuity after point i
    right[-1] = wrap
    keep = ~(left | right) if opt.drop_edges else ~(left & right)
    ki = idx[keep]
    rk = r[keep]
    xy = np.empty((ki.shape[0], 2))
    np.multiply(rk, table.cos.take(ki), out=xy[:, 0])
    np.multiply(rk, table.sin.take(ki), out=xy[:, 1])
    return FilteredPoints(xy, rk, times[keep], ki, n)
