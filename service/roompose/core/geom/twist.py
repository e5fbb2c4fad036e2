"""The SE(2) exponential and logarithm of a constant body twist ξ = (vx, vy, ω).

A sensor moving with body twist ξ for t seconds ends at exp(t·ξ) relative to where it
started; the logarithm is the twist that moves one pose to another in a given time.
``advance`` is on the tracker's per-frame hot path, so it is written out in plain floats.
"""

from __future__ import annotations

import math

import numpy as np

from roompose.core.types import FloatArray, wrap_angle


def exp_se2(twist: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """exp(t·ξ) for each time t (n,): returns (x, y, theta) arrays (vectorised)."""
    vx, vy, w = float(twist[0]), float(twist[1]), float(twist[2])
    th = w * t
    # V(θ)·v with the series form near θ = 0 to stay exact and finite.
    small = abs(w) * float(np.max(np.abs(t), initial=0.0)) < 1e-6
    if small:
        a = t
        b = 0.5 * w * t * t
    else:
        a = np.sin(th) / w
        b = (1.0 - np.cos(th)) / w
    x = a * vx - b * vy
    y = b * vx + a * vy
    return x, y, th


def _log_floats(x: float, y: float, th: float) -> tuple[float, float, float]:
    """The logarithm in plain floats, the one implementation ``log_se2`` and the twist
    functions share."""
    if abs(th) < 1e-9:
        return x, y, th
    a = math.sin(th) / th
    b = (1.0 - math.cos(th)) / th
    det = a * a + b * b
    return (a * x + b * y) / det, (-b * x + a * y) / det, th


def log_se2(rel: FloatArray) -> FloatArray:
    """The twist ξ with exp(ξ) = rel (rel = (x, y, θ))."""
    return np.array(_log_floats(float(rel[0]), float(rel[1]), float(rel[2])))


def twist_between(a: FloatArray, b: FloatArray, dt: float) -> FloatArray:
    """Constant body twist (3,) that moves pose a to pose b in dt seconds: log(a⁻¹ ⊕ b) / dt."""
    return np.array(twist_between_floats(a, b, dt))


def advance(pose: FloatArray, twist: FloatArray, dt: float) -> FloatArray:
    """pose ⊕ exp(dt·twist), written out in scalars (the tracker's hot path)."""
    vx, vy, w = twist.tolist()
    th = w * dt
    if abs(th) < 1e-9:
        a, b = dt, 0.5 * w * dt * dt
    else:
        a, b = math.sin(th) / w, (1.0 - math.cos(th)) / w
    lx, ly = a * vx - b * vy, b * vx + a * vy
    px, py, pth = pose.tolist()
    c, s = math.cos(pth), math.sin(pth)
    return np.array([px + c * lx - s * ly, py + s * lx + c * ly, math.remainder(pth + th, 2.0 * math.pi)])


def twist_between_floats(a: FloatArray, b: FloatArray, dt: float) -> tuple[float, float, float]:
    """``twist_between`` as three floats (the tracker calls it on every frame, where each
    3-vector numpy call costs more than the arithmetic)."""
    if dt <= 0:
        return 0.0, 0.0, 0.0
    ax, ay, ath = a.tolist()
    bx, by, bth = b.tolist()
    # a⁻¹ ⊕ b written out as core.geom.se2's inverse and compose compute it (the same bits).
    ca, sa = math.cos(ath), math.sin(ath)
    ix, iy, ith = -(ca * ax + sa * ay), sa * ax - ca * ay, wrap_angle(-ath)
    ci, si = math.cos(ith), math.sin(ith)
    vx, vy, w = _log_floats(ix + ci * bx - si * by, iy + si * bx + ci * by, wrap_angle(ith + bth))
    return vx / dt, vy / dt, w / dt
