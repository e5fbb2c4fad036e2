"""Motion de-skew of one revolution.

A NAV-350 measures beam i at ``i × 125 ms / 1440`` after the scan's stamp; a vehicle doing
1.5 m/s and 60°/s moves 19 cm and turns 7.5° within one scan. With a constant body twist
(vx, vy, ω) of the sensor, the sensor pose at time t relative to its pose at the stamp is the
SE(2) exponential exp(t·ξ), so a point measured at t maps into the stamp's frame as
exp(t·ξ) ⊕ p. The localizer estimates ξ from its previous poses and refines it from each
fitted pose (iterating de-skew ↔ fit), so the pose refers to the stamp (beam 0).
"""

from __future__ import annotations

import math

import numpy as np

from roompose.core.types import FloatArray


def _deskew_exact(pts: FloatArray, times: FloatArray, vx: float, vy: float, w: float) -> FloatArray:
    """exp(t·ξ) ⊕ p with sin and cos evaluated at every point (any turn rate)."""
    a = w * times
    c, s = np.cos(a), np.sin(a)
    if abs(w) < 1e-9:
        tx, ty = vx * times, vy * times
    else:
        # The SE(2) exponential's translation: V(a)·v·t with V = [[sin a, −(1−cos a)],
        # [1−cos a, sin a]] / a, i.e. (sin a·v − (1−cos a)·v⊥) / ω.
        tx = (s * vx - (1.0 - c) * vy) / w
        ty = ((1.0 - c) * vx + s * vy) / w
    out = np.empty_like(pts)
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1] + tx
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1] + ty
    return out


# Flat numeric kernel, over 60 lines on purpose: the per-frame de-skew, fused for speed.
def deskew(pts: FloatArray, times: FloatArray, twist: FloatArray, *, series: bool = True) -> FloatArray:
    """Map sensor-frame points (n, 2) measured at ``times`` (n,) (s after the stamp) into the
    stamp's frame, given the sensor's constant body twist (3,): exp(t·ξ) ⊕ p per point.

    This is the SE(2) exponential of ``core.geom.twist`` fused with the point transform: the
    per-frame hot path of the tracker, kept flat for speed.

    Within one revolution |ω·t| stays small (7.5° at 60°/s), so sin and cos come from their
    Taylor series (error < 1e-9), which is several times cheaper than the transcendental calls.
    While turning, exp(t·ξ) ⊕ p is a rotation by ω·t about the instantaneous centre of rotation
    κ = i·v/ω (points as complex numbers), so the map is ``E·(p − κ) + κ`` with E = e^{iωt}:
    three complex operations instead of a dozen real ones for the translation part.

    ``series=False`` evaluates sin and cos at every point instead. The survey uses it: its
    frame-to-frame alignment magnifies differences in the last bits into millimetres of the
    reference room, and the exact form keeps a recording's survey building the same room.
    """
    vx, vy, w = float(twist[0]), float(twist[1]), float(twist[2])
    if vx == 0.0 and vy == 0.0 and w == 0.0:
        return pts
    n = pts.shape[0]
    tmax = float(times[-1]) if n else 0.0
    if not series or abs(w) * tmax >= 0.5:
        return _deskew_exact(pts, times, vx, vy, w)
    th = w * times
    th2 = th * th
    # κ is far away for a nearly straight drive: beyond 1e5 m its rounding (1e-11 m) would
    # still be harmless, but the translation form below is then the better conditioned one.
    centre = abs(w) * 1e5 > math.hypot(vx, vy)
    if centre and pts.flags.c_contiguous and pts.dtype == np.float64:
        E = np.empty(n, dtype=np.complex128)
        er, ei = E.real, E.imag
        # cos θ = 1 - θ²(1/2 - θ²(1/24 - θ²(1/720 - θ²/40320))), sin θ likewise (to θ⁷).
        u = th2 * (1.0 / 40320.0)
        np.subtract(1.0 / 720.0, u, out=u)
        u *= th2
        np.subtract(1.0 / 24.0, u, out=u)
        u *= th2
        np.subtract(0.5, u, out=u)
        u *= th2
        np.subtract(1.0, u, out=er)
        np.multiply(th2, 1.0 / 5040.0, out=u)
        np.subtract(1.0 / 120.0, u, out=u)
        u *= th2
        np.subtract(1.0 / 6.0, u, out=u)
        u *= th2
        np.subtract(1.0, u, out=u)
        np.multiply(th, u, out=ei)
        kappa = complex(-vy / w, vx / w)
        z = pts.view(np.complex128).reshape(n)
        E *= z - kappa
        E += kappa
        out: FloatArray = E.view(np.float64).reshape(n, 2)
        return out
    # sin θ / θ and (1 - cos θ) / θ² as series, so a = sin θ / ω and b = (1 - cos θ) / ω
    # stay finite for ω → 0.
    sinc = 1.0 - th2 * (1.0 / 6.0 - th2 * (1.0 / 120.0 - th2 / 5040.0))
    cosc = 0.5 - th2 * (1.0 / 24.0 - th2 * (1.0 / 720.0 - th2 / 40320.0))
    s = th * sinc
    c = 1.0 - th2 * cosc
    a = times * sinc
    b = (w * times) * times * cosc
    px, py = pts[:, 0], pts[:, 1]
    res = np.empty_like(pts)
    res[:, 0] = c * px - s * py + (a * vx - b * vy)
    res[:, 1] = s * px + c * py + (b * vx + a * vy)
    return res
