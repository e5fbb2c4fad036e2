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
    index: np.ndarray  # 0 .. n-1 (intp)
    cos_sin: FloatArray  # (n, 2) cos, sin per beam: one take gives the unit vectors of the kept beams

    @staticmethod
    def for_scan(scan: Scan) -> BeamTable:
        i = np.arange(scan.n)
        a = scan.angle_start + scan.angle_step * i.astype(np.float64)
        c, s = np.cos(a), np.sin(a)
        return BeamTable(scan.n, scan.angle_start, scan.angle_step, c, s, i, np.column_stack([c, s]))

    def matches(self, scan: Scan) -> bool:
        return (self.n == scan.n and self.angle_start == scan.angle_start
                and self.angle_step == scan.angle_step)


def prefilter(
    scan: Scan, options: FilterOptions | None = None, table: BeamTable | None = None
) -> FilteredPoints:
    """Valid, filtered returns of ``scan`` in the sensor frame. ``table`` caches the beam trig."""
    opt = options or FilterOptions()
    r_all = scan.ranges
    valid = r_all >= scan.range_min  # NaN compares False (and does not warn)
    valid &= r_all <= scan.range_max
    if table is None or not table.matches(scan):
        table = BeamTable.for_scan(scan)
    # Every beam returns in a closed room: then the beam index is the position and there
    # are no gaps to look for.
    dense = bool(valid.all())
    if dense:
        idx = table.index
        r = r_all.astype(np.float64, copy=False)
    else:
        idx = np.flatnonzero(valid)
        r = r_all.take(idx).astype(np.float64, copy=False)
    n = idx.shape[0]
    inc = float(scan.time_increment)
    if n < 3:
        xy = np.column_stack([r * table.cos[idx], r * table.sin[idx]])
        return FilteredPoints(xy, r, idx * inc, idx, n)
    # Neighbours in beam order; a missing beam between two valid ones also counts as a gap.
    # A smooth wall seen obliquely changes range by about r·Δφ·tan(incidence) per beam, so
    # coarse scanners (1° steps) get a proportionally larger threshold (tan 72° ≈ 3).
    k = max(opt.jump_rel, opt.oblique * abs(scan.angle_step))
    step = np.abs(r[1:] - r[:-1])
    thr = np.minimum(r[:-1], r[1:])
    thr *= k
    np.maximum(thr, opt.jump_abs, out=thr)
    ext = np.empty(n + 1, dtype=bool)  # ext[i]: discontinuity between point i-1 and i
    np.greater(step, thr, out=ext[1:n])
    if not dense:
        ext[1:n] |= (idx[1:] - idx[:-1]) > 1
    if scan.angle_step * scan.n >= 2 * np.pi - 1e-6:
        # A full revolution wraps: the last beam neighbours the first.
        r0, r1 = float(r[0]), float(r[-1])
        wrap = abs(r1 - r0) > max(opt.jump_abs, k * min(r1, r0))
        wrap |= not dense and bool(idx[0] != 0 or idx[-1] != scan.n - 1)
    else:
        wrap = True
    ext[0] = ext[n] = wrap
    bad = (ext[:-1] | ext[1:]) if opt.drop_edges else (ext[:-1] & ext[1:])
    keep = np.flatnonzero(~bad)
    ki = keep if dense else idx.take(keep)
    rk = r.take(keep)
    xy = table.cos_sin.take(ki, axis=0)
    xy *= rk[:, None]
    times: FloatArray = np.asarray(ki * inc, dtype=np.float64)
    return FilteredPoints(xy, rk, times, ki, n)
