"""SE(2) poses (x, y, theta) as (3,) float64 arrays and rigid transforms of (N, 2) points.

``T_a_b`` is the pose of frame b in frame a; ``compose(T_a_b, T_b_c)`` is ``T_a_c`` and
``transform_points(T_a_b, pts_b)`` maps points given in frame b into frame a.
"""

from __future__ import annotations

import math

import numpy as np

from roompose.core.types import FloatArray, wrap_angle


def rot(theta: float) -> FloatArray:
    """The 2x2 rotation matrix of ``theta`` (rad)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]], dtype=np.float64)


def rotate_points(theta: float, pts: FloatArray) -> FloatArray:
    """Points (N, 2) turned by ``theta`` (rad) about the origin → (N, 2)."""
    return transform_points(np.array([0.0, 0.0, theta]), pts)


def transform_points(T_parent_frame: FloatArray, pts: FloatArray) -> FloatArray:
    """Map points (N, 2) from the frame ``T_parent_frame`` describes into its parent → (N, 2)."""
    c, s = math.cos(float(T_parent_frame[2])), math.sin(float(T_parent_frame[2]))
    px, py = pts[:, 0], pts[:, 1]
    out = np.empty((pts.shape[0], 2), dtype=np.float64)
    out[:, 0] = c * px - s * py + T_parent_frame[0]
    out[:, 1] = s * px + c * py + T_parent_frame[1]
    return out


def points_into(T_parent_frame: FloatArray, pts_parent: FloatArray) -> FloatArray:
    """The inverse map: parent-frame points (N, 2) expressed in the frame → (N, 2).

    Rᵀ(p − t) directly, rather than ``transform_points(inverse(T), p)``: one subtraction
    before the rotation keeps far-away points exact to the last bit of their offset.
    """
    c, s = math.cos(float(T_parent_frame[2])), math.sin(float(T_parent_frame[2]))
    dx = pts_parent[:, 0] - T_parent_frame[0]
    dy = pts_parent[:, 1] - T_parent_frame[1]
    out = np.empty((pts_parent.shape[0], 2), dtype=np.float64)
    out[:, 0] = c * dx + s * dy
    out[:, 1] = -s * dx + c * dy
    return out


def compose(a: FloatArray, b: FloatArray) -> FloatArray:
    """a ⊕ b: the pose b expressed in a's parent frame."""
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    return np.array(
        [a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(float(a[2] + b[2]))],
        dtype=np.float64,
    )


def inverse(a: FloatArray) -> FloatArray:
    """a⁻¹: the parent frame's pose in a's frame."""
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    return np.array(
        [-(c * a[0] + s * a[1]), s * a[0] - c * a[1], wrap_angle(-float(a[2]))], dtype=np.float64
    )


def between(a: FloatArray, b: FloatArray) -> FloatArray:
    """a⁻¹ ⊕ b: b relative to a."""
    return compose(inverse(a), b)


def compose_jacobian_left(a: FloatArray, b: FloatArray) -> FloatArray:
    """∂(a ⊕ b)/∂a (3x3): how the composed pose moves with the left operand."""
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    bx, by = float(b[0]), float(b[1])
    return np.array([[1.0, 0.0, -s * bx - c * by], [0.0, 1.0, c * bx - s * by], [0.0, 0.0, 1.0]])


def compose_jacobian_right(a: FloatArray) -> FloatArray:
    """∂(a ⊕ b)/∂b (3x3): the right operand's motion turned by a's heading."""
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def fit_se2(src: FloatArray, dst: FloatArray, weights: FloatArray | None = None) -> FloatArray:
    """Least-squares rigid transform mapping ``src`` (N, 2) onto ``dst`` (N, 2) (Kabsch / Umeyama)."""
    w = np.ones(src.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    ms = (w[:, None] * src).sum(axis=0)
    md = (w[:, None] * dst).sum(axis=0)
    a = src - ms
    b = dst - md
    sxx = float((w * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])).sum())
    sxy = float((w * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])).sum())
    th = math.atan2(sxy, sxx)
    r = rot(th)
    t = md - r @ ms
    return np.array([t[0], t[1], th], dtype=np.float64)
