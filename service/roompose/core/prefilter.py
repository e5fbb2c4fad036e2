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

from roompose.core.scanpoints import ScanPoints, scan_to_points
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


def prefilter(scan: Scan, options: FilterOptions | None = None) -> FilteredPoints:
    opt = options or FilterOptions()
    sp: ScanPoints = scan_to_points(scan)
    n = sp.ranges.shape[0]
    if n < 3:
        return FilteredPoints(sp.xy, sp.ranges, sp.times, sp.index, n)
    r = sp.ranges
    # Neighbours in beam order; a missing beam between two valid ones also counts as a gap.
    gap = np.diff(sp.index) > 1
    step = np.abs(np.diff(r))
    # A smooth wall seen obliquely changes range by about r·Δφ·tan(incidence) per beam, so
    # coarse scanners (1° steps) get a proportionally larger threshold (tan 72° ≈ 3).
    near = np.minimum(r[:-1], r[1:])
    thr = np.maximum(opt.jump_rel, opt.oblique * abs(scan.angle_step)) * near
    jump = (step > opt.jump_abs) & (step > thr)
    jump |= gap
    if scan.angle_step * scan.n >= 2 * np.pi - 1e-6:
        # A full revolution wraps: the last beam neighbours the first.
        wstep = abs(float(r[-1] - r[0]))
        wthr = max(opt.jump_rel, opt.oblique * abs(scan.angle_step)) * min(r[-1], r[0])
        wrap = bool(wstep > opt.jump_abs and wstep > wthr)
        wrap |= bool(sp.index[0] != 0 or sp.index[-1] != scan.n - 1)
    else:
        wrap = True
    left = np.concatenate([[wrap], jump])  # discontinuity before point i
    right = np.concatenate([jump, [wrap]])  # discontinuity after point i
    bad = (left & right) | (left | right) if opt.drop_edges else (left & right)
    keep = ~bad
    return FilteredPoints(sp.xy[keep], r[keep], sp.times[keep], sp.index[keep], n)
