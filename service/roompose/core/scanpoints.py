"""Scan → Cartesian points in the sensor frame, with the beam index and time of each point."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roompose.core.types import FloatArray, Scan


@dataclass(frozen=True, slots=True)
class ScanPoints:
    """Valid returns of one scan. ``xy`` is (n, 2) in the sensor frame."""

    xy: FloatArray
    ranges: FloatArray
    angles: FloatArray
    times: FloatArray  # seconds after the scan's stamp_ms
    index: np.ndarray  # beam index of each point (int64)


def valid_mask(scan: Scan) -> np.ndarray:
    r = scan.ranges
    with np.errstate(invalid="ignore"):
        return np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)


def scan_to_points(scan: Scan) -> ScanPoints:
    """Vectorised polar → Cartesian for the valid beams of ``scan``."""
    m = valid_mask(scan)
    idx = np.flatnonzero(m)
    r = scan.ranges[idx].astype(np.float64)
    a = scan.angle_start + scan.angle_step * idx.astype(np.float64)
    xy = np.column_stack([r * np.cos(a), r * np.sin(a)])
    times = idx.astype(np.float64) * scan.time_increment
    return ScanPoints(xy=xy, ranges=r, angles=a, times=times, index=idx)
