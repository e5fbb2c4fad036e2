"""Uncertainty of one frame's pose: covariance, Cramér–Rao bound, degeneracy and quality.

- The covariance is the fit's own (sandwich) estimate, floored by the bound and by a small
  model term, so it is never more optimistic than the geometry allows.
- The Cramér–Rao bound follows Censi (2007): per point J = [nx, ny, r·sin β] / cos β with β the
  incidence angle, information Σ JᵀJ / σ² (computed in ``align.gn`` on the matched points).
- Degeneracy: the position information's smallest eigenvalue; a long aisle leaves the
  direction along it unconstrained, reported with its axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roompose.core.types import FloatArray

#: Position standard deviation (m) along the weakest axis above which a frame is degenerate.
DEGENERATE_STD_M = 0.05
#: Heading standard deviation (rad) above which a frame is degenerate.
DEGENERATE_STD_RAD = math.radians(1.0)


@dataclass(frozen=True, slots=True)
class Degeneracy:
    degenerate: bool
    weakest_std: float  # m, along the weakest position axis
    axis: float  # rad, direction of the weakest position axis in the room frame
    heading_std: float


def safe_inverse(info: FloatArray, floor: float = 1e-12) -> FloatArray:
    """Covariance from an information matrix; unconstrained directions become very large."""
    w, v = np.linalg.eigh(0.5 * (info + info.T))
    w = np.maximum(w, floor)
    out: FloatArray = (v / w) @ v.T
    return out


def crlb(info: FloatArray) -> FloatArray:
    """The Cramér–Rao bound (covariance) of a frame from its Censi information."""
    from roompose.core.geom import inv_sym3 as inv3

    inv = inv3(info)
    return inv if inv is not None else safe_inverse(info)


def _major_variance(cov: FloatArray) -> tuple[float, float, float, float, float]:
    """Largest eigenvalue of the symmetric x, y block of a 3x3 covariance in closed form, with
    the block's entries a, b, d and the θ variance."""
    (a, b, _), (_, d, _), (_, _, hvar) = cov.tolist()
    tr, det = a + d, a * d - b * b
    return 0.5 * tr + math.sqrt(max(0.25 * tr * tr - det, 0.0)), a, b, d, hvar


def major_position_std(cov: FloatArray) -> float:
    """Position standard deviation (m) along the weakest axis of a 3x3 covariance."""
    return math.sqrt(max(_major_variance(cov)[0], 0.0))


def degeneracy(bound: FloatArray) -> Degeneracy:
    """Weakest direction of a frame's bound (covariance; x, y block with θ marginalised)."""
    lam, a, b, d, hvar = _major_variance(bound)
    axis = 0.5 * math.atan2(2.0 * b, a - d)
    std = math.sqrt(max(lam, 0.0))
    hstd = math.sqrt(max(hvar, 0.0))
    return Degeneracy(std > DEGENERATE_STD_M or hstd > DEGENERATE_STD_RAD, std, axis, hstd)


def quality(matched_ratio: float, rms: float, degenerate: bool, ambiguous: bool) -> float:
    """A score in [0, 1]: share of matched points, damped by the residual level and by flags."""
    if not math.isfinite(rms):
        return 0.0
    q = max(0.0, min(1.0, matched_ratio)) * math.exp(-((rms / 0.03) ** 2))
    if degenerate:
        q *= 0.5
    if ambiguous:
        q *= 0.5
    return float(max(0.0, min(1.0, q)))


def nees(err: FloatArray, cov: FloatArray) -> float:
    """Normalised estimation error squared of one estimate."""
    return float(err @ np.linalg.solve(cov, err))
