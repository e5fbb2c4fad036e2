"""SE(2) helpers on (x, y, theta) arrays."""

from __future__ import annotations

import math

import numpy as np

from roompose.core.types import FloatArray, wrap_angle


def rot(theta: float) -> FloatArray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]], dtype=np.float64)


def transform_points(pose: FloatArray, pts: FloatArray) -> FloatArray:
    """Map points (n, 2) from the frame ``pose`` describes into its parent frame."""
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    out = np.empty_like(pts, dtype=np.float64)
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1] + pose[0]
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1] + pose[1]
    return out


def compose(a: FloatArray, b: FloatArray) -> FloatArray:
    """a ⊕ b: the pose b expressed in a's parent frame."""
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    return np.array(
        [a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(float(a[2] + b[2]))],
        dtype=np.float64,
    )


def inverse(a: FloatArray) -> FloatArray:
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    return np.array(
        [-(c * a[0] + s * a[1]), s * a[0] - c * a[1], wrap_angle(-float(a[2]))], dtype=np.float64
    )


def between(a: FloatArray, b: FloatArray) -> FloatArray:
    """a⁻¹ ⊕ b: b relative to a."""
    return compose(inverse(a), b)


def fit_se2(src: FloatArray, dst: FloatArray, weights: FloatArray | None = None) -> FloatArray:
    """Least-squares rigid transform mapping ``src`` (n, 2) onto ``dst`` (n, 2) (Kabsch / Umeyama)."""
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
