"""The one small linear solver: symmetric 3x3 systems by the adjugate, in plain floats.

np.linalg costs ~20 µs per call at this size, more than a whole Gauss–Newton iteration of
the tracker, so the normal equations of every 3-parameter fit go through here.
"""

from __future__ import annotations

import math

import numpy as np

from roompose.core.types import FloatArray

Sym3 = tuple[float, float, float, float, float, float]
"""Upper triangle (a, b, c, d, e, f) of [[a b c] [b d e] [c e f]]."""


def _adjugate(h: Sym3) -> tuple[float, float, float, float, float, float, float]:
    """Upper triangle (A, B, C, D, E, F) of the adjugate and the determinant."""
    a, b, c, d, e, f = h
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    return A, B, C, D, E, F, a * A + b * B + c * C


def _regular(h: Sym3, det: float, rel_tol: float) -> bool:
    """Positive definite enough to solve: a finite det above ``rel_tol``·a·d·f (and > 0)."""
    return math.isfinite(det) and det > 0.0 and det >= rel_tol * abs(h[0] * h[3] * h[5])


def sym3(m: FloatArray) -> Sym3:
    """Upper triangle of a symmetric 3x3 matrix (or of the left 3x3 block of a 3xk one)."""
    (a, b, c), (_, d, e), (_, _, f) = m[0:3, 0:3].tolist()
    return a, b, c, d, e, f


def solve_sym3(
    h: Sym3, g: tuple[float, float, float], rel_tol: float = 0.0
) -> tuple[float, float, float] | None:
    """x with H x = g for a symmetric positive-definite H; None when H is (near) singular."""
    A, B, C, D, E, F, det = _adjugate(h)
    if not _regular(h, det, rel_tol):
        return None
    g0, g1, g2 = g
    # Divided, not multiplied by 1/det: one rounding per component instead of two.
    return (
        (A * g0 + B * g1 + C * g2) / det,
        (B * g0 + D * g1 + E * g2) / det,
        (C * g0 + E * g1 + F * g2) / det,
    )


def inv_sym3(m: FloatArray, rel_tol: float = 1e-12) -> FloatArray | None:
    """Inverse (3x3) of a symmetric positive-definite 3x3 matrix; None when (near) singular."""
    h = sym3(m)
    A, B, C, D, E, F, det = _adjugate(h)
    if not _regular(h, det, rel_tol):
        return None
    k = 1.0 / det
    return np.array([[A * k, B * k, C * k], [B * k, D * k, E * k], [C * k, E * k, F * k]])
