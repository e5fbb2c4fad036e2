"""Corners along a scan: curvature, peak candidates, feature vectors, classifier, refinement.

Phase 2, steps 2–4 of the paper: compute the curvature of the boundary along the scan (points
in beam order), find its peaks by simple signal processing, describe each peak by a feature
vector, classify it with a small neural network (corner / marker corner / not a corner) and
refine every accepted corner on the raw points by intersecting lines fitted to the two walls
that meet there (the paper's "four coloured lines").

The classifier is a scikit-learn ``MLPClassifier`` during training; the room document stores
it as plain arrays (layer weights, biases, feature scaling) and inference is a numpy forward
pass, so an uploaded room never unpickles anything.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import find_peaks

from roompose.core.types import FloatArray
from roompose.errors import InputError

IntArray = NDArray[np.int64]

#: Class labels of the classifier.
NONE, CORNER, MARKER = 0, 1, 2
CLASS_NAMES = ("none", "corner", "marker")

FEATURE_NAMES = (
    "kappa_05",  # |turning angle| over ±5 cm of arc (rad)
    "kappa_10",  # ... ±10 cm
    "kappa_20",  # ... ±20 cm
    "sign",  # +1 turning left (concave as seen from the sensor), −1 right
    "len_frac",  # shorter arm / the arm length available at this range (0..1)
    "rms_min",  # line-fit RMS of the better / worse arm (m)
    "rms_max",
    "len_min",  # length of the shorter / longer arm (m, capped at 0.6 m: features stay
    # comparable between near and far corners, so a model trained on one drive generalises)
    "len_max",
    "arm_angle",  # angle between the two fitted lines (rad, 0..pi/2 folded)
    "shift",  # distance from the raw peak to the refined corner (m)
    "to_break",  # arc distance to the nearest range discontinuity (m, capped)
    "break_near",  # 1 if the peak sits on a discontinuity whose other side is nearer
    "incidence_min",  # smaller |cos| of beam vs arm normal (grazing arms are unreliable)
    "refined_ok",  # 1 if the two lines intersect sensibly
)
N_FEATURES = len(FEATURE_NAMES)


@dataclass(frozen=True, slots=True)
class CornerParams:
    """Signal-processing settings (metres / radians)."""

    scale: float = 0.10  # arc half-window of the main curvature
    peak_height: float = 0.5  # |turning angle| a peak must exceed (~29°)
    jump_abs: float = 0.15  # consecutive points further apart than max(jump_abs, jump_rel·r) ...
    jump_rel: float = 0.06  # ... split the boundary into segments
    arm_length: float = 0.6  # points used on each side of a corner for the line fits ...
    arm_rel: float = 0.12  # ... growing with range, since far walls are sampled sparsely
    arm_gap: float = 0.04  # points this close to the corner are skipped (mixed returns)
    min_arm_points: int = 4
    smooth: int = 2  # half-width of the moving average applied before curvature


@dataclass(frozen=True)
class Boundary:
    """Ordered scan points split into continuous segments, with arc length along them."""

    xy: FloatArray  # (n, 2) raw points, beam order
    smooth: FloatArray  # (n, 2) lightly smoothed copy used for curvature
    arc: FloatArray  # (n,) cumulative arc length of the smoothed points (jumps excluded)
    seg: IntArray  # (n,) segment id
    seg_start: IntArray  # (n,) first index of each point's segment
    seg_end: IntArray  # (n,) last index of each point's segment
    near_side: NDArray[np.bool_]  # (n,) point ends a segment at a jump towards farther returns


@dataclass(frozen=True)
class Candidates:
    """Curvature peaks of one scan with their features and refined positions."""

    index: IntArray  # (k,) index into the boundary points
    peak: FloatArray  # (k, 2) the raw peak point (sensor frame)
    refined: FloatArray  # (k, 2) line-intersection corner, NaN where refinement failed
    kappa: FloatArray  # (k,) signed turning angle at the main scale
    arm_dir: FloatArray  # (k, 2) direction angle of each arm's fitted line (rad, mod pi)
    features: FloatArray  # (k, N_FEATURES)
    arm_len: FloatArray  # (k, 2) length of each arm's straight part (m)

    @property
    def n(self) -> int:
        return int(self.index.shape[0])

    def take(self, mask: NDArray[np.bool_]) -> Candidates:
        return Candidates(self.index[mask], self.peak[mask], self.refined[mask], self.kappa[mask],
                          self.arm_dir[mask], self.features[mask], self.arm_len[mask])


def empty_candidates() -> Candidates:
    return Candidates(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                      np.zeros((0, 2)), np.zeros((0, N_FEATURES)), np.zeros((0, 2)))


# --------------------------------------------------------------------------------------------
# Boundary and curvature


def boundary(xy: FloatArray, params: CornerParams = CornerParams()) -> Boundary:
    """Split beam-ordered points at range discontinuities and smooth them within segments."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    n = len(xy)
    if n == 0:
        z = np.zeros(0, np.int64)
        return Boundary(xy, xy, np.zeros(0), z, z, z, np.zeros(0, bool))
    r = np.hypot(xy[:, 0], xy[:, 1])
    step = np.hypot(*(np.diff(xy, axis=0).T)) if n > 1 else np.zeros(0)
    thr = np.maximum(params.jump_abs, params.jump_rel * np.minimum(r[:-1], r[1:]))
    brk = step > thr  # break between i and i+1
    seg = np.concatenate([[0], np.cumsum(brk)]).astype(np.int64)
    starts = np.flatnonzero(np.concatenate([[True], brk]))
    ends = np.flatnonzero(np.concatenate([brk, [True]]))
    seg_start = starts[seg]
    seg_end = ends[seg]
    # Moving average within each segment: the window is clipped at segment ends.
    k = params.smooth
    csum = np.vstack([np.zeros((1, 2)), np.cumsum(xy, axis=0)])
    i = np.arange(n)
    lo = np.maximum(i - k, seg_start)
    hi = np.minimum(i + k, seg_end)
    sm = (csum[hi + 1] - csum[lo]) / (hi - lo + 1)[:, None]
    d = np.hypot(*(np.diff(sm, axis=0).T)) if n > 1 else np.zeros(0)
    d = np.where(brk, 0.0, d)
    arc = np.concatenate([[0.0], np.cumsum(d)])
    # A segment end next to a jump towards a *farther* return is an occluding edge (the near
    # side); the far side's end is where the occluded wall disappears.
    near = np.zeros(n, dtype=bool)
    if n > 1:
        bi = np.flatnonzero(brk)
        near[bi] = r[bi] < r[bi + 1]
        near[bi + 1] = r[bi + 1] < r[bi]
    return Boundary(xy, sm, arc, seg, seg_start, seg_end, near)


def curvature(b: Boundary, scale: float) -> FloatArray:
    """Signed turning angle at each point between chords reaching ``scale`` metres of arc back
    and forward (within its segment). NaN where either chord is shorter than scale/2."""
    n = len(b.xy)
    if n < 3:
        return np.full(n, np.nan)
    j = np.searchsorted(b.arc, b.arc - scale, side="left")
    k = np.searchsorted(b.arc, b.arc + scale, side="right") - 1
    j = np.maximum(j, b.seg_start)
    k = np.minimum(k, b.seg_end)
    u = b.smooth - b.smooth[j]
    v = b.smooth[k] - b.smooth
    lu = np.hypot(u[:, 0], u[:, 1])
    lv = np.hypot(v[:, 0], v[:, 1])
    ang = np.arctan2(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0], (u * v).sum(axis=1))
    ok = (lu >= 0.5 * scale) & (lv >= 0.5 * scale)
    return np.where(ok, ang, np.nan)


def find_peak_indices(kappa: FloatArray, b: Boundary, params: CornerParams) -> IntArray:
    """Local maxima of |κ| above the threshold that are also the maximum within ±scale of arc
    in their segment (non-maximum suppression over a window, vectorised with reduceat)."""
    mag = np.nan_to_num(np.abs(kappa), nan=0.0)
    idx, _ = find_peaks(np.concatenate([[0.0], mag, [0.0]]), height=params.peak_height)
    idx = idx - 1
    if len(idx) == 0:
        return np.zeros(0, np.int64)
    a = b.arc[idx]
    j = np.maximum(np.searchsorted(b.arc, a - params.scale, side="left"), b.seg_start[idx])
    k = np.minimum(np.searchsorted(b.arc, a + params.scale, side="right") - 1, b.seg_end[idx])
    padded = np.concatenate([mag, [0.0]])
    bounds = np.column_stack([j, k + 1]).ravel()
    wmax = np.maximum.reduceat(padded, bounds)[::2]
    keep = mag[idx] >= wmax
    # Equal maxima in one window (a flat top): keep the first.
    first = np.concatenate([[True], np.diff(idx[keep]) > 0])
    out = idx[keep]
    if len(out) > 1:
        same = (np.diff(b.arc[out]) <= params.scale) & (np.diff(b.seg[out]) == 0)
        first = np.concatenate([[True], ~same])
    return np.asarray(out[first], dtype=np.int64)


# --------------------------------------------------------------------------------------------
# Line fits and refinement


def fit_line(pts: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """Total-least-squares line: (centroid, unit direction, RMS orthogonal residual)."""
    c = pts.mean(axis=0)
    d = pts - c
    cov = d.T @ d / len(pts)
    w, v = np.linalg.eigh(cov)
    direction = v[:, 1]
    rms = math.sqrt(max(float(w[0]), 0.0))
    return c, direction, rms


def intersect_lines(c1: FloatArray, d1: FloatArray, c2: FloatArray, d2: FloatArray) -> FloatArray | None:
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < math.sin(math.radians(15.0)):
        return None  # nearly parallel: not a corner
    diff = c2 - c1
    t = (diff[0] * d2[1] - diff[1] * d2[0]) / den
    return np.asarray(c1 + t * d1, dtype=np.float64)


def _arm(b: Boundary, i: int, lo_arc: float, hi_arc: float) -> FloatArray:
    s, e = int(b.seg_start[i]), int(b.seg_end[i])
    a = b.arc[s : e + 1]
    m = (a >= lo_arc) & (a <= hi_arc)
    return np.asarray(b.xy[s : e + 1][m])


def _grow(arm: FloatArray, params: CornerParams, seed_length: float = 0.2) -> FloatArray:
    """The straight part of an arm (points ordered away from the corner): fit the points
    nearest the corner, then keep extending while the points stay on that line. An arm that
    ran past an undetected neighbouring corner would otherwise bend the fit."""
    if len(arm) <= params.min_arm_points:
        return arm
    d0 = np.hypot(arm[:, 0] - arm[0, 0], arm[:, 1] - arm[0, 1])
    m0 = max(params.min_arm_points, int(np.searchsorted(d0, seed_length)))
    c, d, rms = fit_line(arm[: min(m0, len(arm))])
    off = np.abs((arm[:, 0] - c[0]) * d[1] - (arm[:, 1] - c[1]) * d[0])
    thr = max(3.0 * rms, 0.03)
    bad = np.flatnonzero(off > thr)
    # Tolerate a single stray point; stop at the first pair of consecutive outliers.
    stop = len(arm)
    if len(bad) > 1:
        pairs = bad[:-1][np.diff(bad) == 1]
        if len(pairs):
            stop = int(pairs[0])
    return arm[: max(stop, params.min_arm_points)]


def _refine_at(
    b: Boundary, i: int, prev_arc: float, next_arc: float, params: CornerParams
) -> tuple[FloatArray | None, tuple[float, float], tuple[float, float], tuple[float, float], tuple[int, int], tuple[float, float]]:
    """Fit both arms around point i; returns corner, arm rms, arm lengths, arm directions, arm
    point counts and arm incidence cosines."""
    ai = float(b.arc[i])
    g = params.arm_gap
    lmax = max(params.arm_length, params.arm_rel * float(np.hypot(*b.xy[i])))
    left = _arm(b, i, max(ai - lmax, prev_arc + g), ai - g)
    right = _arm(b, i, ai + g, min(ai + lmax, next_arc - g))
    nan2 = (math.nan, math.nan)
    if len(left) < params.min_arm_points or len(right) < params.min_arm_points:
        ll = float(np.hypot(*(left[-1] - left[0]))) if len(left) > 1 else 0.0
        lr = float(np.hypot(*(right[-1] - right[0]))) if len(right) > 1 else 0.0
        return None, (1.0, 1.0), (ll, lr), nan2, (len(left), len(right)), (0.0, 0.0)
    left = _grow(left[::-1], params)[::-1]
    right = _grow(right, params)
    c1, d1, r1 = fit_line(left)
    c2, d2, r2 = fit_line(right)
    p = intersect_lines(c1, d1, c2, d2)
    len1 = float(np.hypot(*(left[-1] - left[0])))
    len2 = float(np.hypot(*(right[-1] - right[0])))
    inc = []
    for c, d in ((c1, d1), (c2, d2)):
        ray = c / max(float(np.hypot(*c)), 1e-9)
        inc.append(abs(float(ray[0] * -d[1] + ray[1] * d[0])))
    dirs = (math.atan2(d1[1], d1[0]) % math.pi, math.atan2(d2[1], d2[0]) % math.pi)
    return p, (r1, r2), (len1, len2), dirs, (len(left), len(right)), (inc[0], inc[1])


@dataclass(frozen=True)
class _Peak:
    """One curvature peak's refined corner (NaN if none), arms and feature row."""

    refined: FloatArray  # (2,)
    arm_dir: FloatArray  # (2,) rad, NaN without arms
    arm_len: FloatArray  # (2,) m
    features: FloatArray  # (N_FEATURES,)


def _peak(b: Boundary, i: int, all_pk: NDArray[np.intp], kap: dict[float, FloatArray],
          params: CornerParams) -> _Peak:
    """Refine the corner at boundary index i and compute its classifier features."""
    main = kap[params.scale]
    # Neighbouring peaks bound each other's arms (a wall between two corners).
    same = all_pk[(b.seg[all_pk] == b.seg[i])]
    before = same[same < i]
    after = same[same > i]
    prev_arc = float(b.arc[before[-1]]) if len(before) else -math.inf
    next_arc = float(b.arc[after[0]]) if len(after) else math.inf
    p, rms, lens, dirs, _cnts, inc = _refine_at(b, i, prev_arc, next_arc, params)
    lmax = max(params.arm_length, params.arm_rel * float(np.hypot(*b.xy[i])))
    # Distance to the nearest break along the arc.
    s, e = int(b.seg_start[i]), int(b.seg_end[i])
    to_break = min(float(b.arc[i] - b.arc[s]), float(b.arc[e] - b.arc[i]), 1.0)
    at_break = bool(b.near_side[s] and (b.arc[i] - b.arc[s]) < params.scale) or bool(
        b.near_side[e] and (b.arc[e] - b.arc[i]) < params.scale
    )
    refined = np.full(2, np.nan)
    arm_dir = np.full(2, np.nan)
    arm_len = np.zeros(2)
    shift = 1.0
    ok = 0.0
    ang = 0.0
    if p is not None and float(np.hypot(*(p - b.xy[i]))) < 0.25:
        refined[:] = p
        shift = float(np.hypot(*(p - b.xy[i])))
        ok = 1.0
    if not math.isnan(dirs[0]):
        arm_dir[:] = dirs
        arm_len[:] = lens
        dd = abs(dirs[0] - dirs[1]) % math.pi
        ang = min(dd, math.pi - dd)
    k05 = abs(float(np.nan_to_num(kap[0.05][i], nan=0.0)))
    k20 = abs(float(np.nan_to_num(kap[0.20][i], nan=0.0)))
    feats = np.array([
        k05, abs(main[i]), k20,
        math.copysign(1.0, main[i]), min(lens) / lmax, min(rms), max(rms),
        min(min(lens), 0.6), min(max(lens), 0.6), ang,
        shift, to_break, float(at_break), min(inc), ok,
    ], dtype=np.float64)
    return _Peak(refined, arm_dir, arm_len, feats)


def detect(
    xy: FloatArray, params: CornerParams = CornerParams(), *, circular: bool = False
) -> Candidates:
    """Curvature peaks of beam-ordered points (n, 2) with features and refined corners.

    ``circular``: the scan covers a full revolution, so the last point is followed by the first.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    n = len(xy)
    if n < 2 * params.min_arm_points + 3:
        return empty_candidates()
    pad = min(n, 400) if circular else 0
    ext = np.vstack([xy[n - pad :], xy, xy[:pad]]) if pad else xy
    b = boundary(ext, params)
    kap = {s: curvature(b, s) for s in (0.05, params.scale, 0.20)}
    main = kap[params.scale]
    all_pk = find_peak_indices(main, b, params)
    peaks = all_pk[(all_pk >= pad) & (all_pk < pad + n)]
    if len(peaks) == 0:
        return empty_candidates()
    per = [_peak(b, int(i), all_pk, kap, params) for i in peaks]
    return Candidates(peaks - pad, b.xy[peaks].copy(), np.array([q.refined for q in per]),
                      main[peaks].copy(), np.array([q.arm_dir for q in per]),
                      np.array([q.features for q in per]), np.array([q.arm_len for q in per]))


# --------------------------------------------------------------------------------------------
# Classification


def rule_labels(c: Candidates, noise: float = 0.02) -> IntArray:
    """Classifier-free corner test, for rooms without a trained ``corner_model`` (drawn rooms):
    two straight arms of useful length meeting at a clear angle, not on an occluding edge."""
    if c.n == 0:
        return np.zeros(0, np.int64)
    f = c.features
    ok = (
        (f[:, 14] > 0.5)
        & (f[:, 6] < noise)
        & (f[:, 7] >= 0.15)
        & (f[:, 9] > math.radians(30.0))
        & (f[:, 12] < 0.5)
        & (f[:, 10] < 0.1)
    )
    return np.where(ok, CORNER, NONE).astype(np.int64)


@dataclass(frozen=True)
class CornerClassifier:
    """A trained MLP as plain arrays; ``predict`` is a numpy forward pass."""

    mean: FloatArray
    scale: FloatArray
    weights: tuple[FloatArray, ...]
    biases: tuple[FloatArray, ...]
    classes: IntArray
    activation: str = "relu"

    def _forward(self, x: FloatArray) -> FloatArray:
        a = (np.asarray(x, dtype=np.float64) - self.mean) / self.scale
        last = len(self.weights) - 1
        for li, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            a = a @ w + b
            if li < last:
                a = np.maximum(a, 0.0) if self.activation == "relu" else np.tanh(a)
        return a

    def predict_proba(self, x: FloatArray) -> FloatArray:
        """(k, len(classes)) class probabilities."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, len(self.mean))
        z = self._forward(x)
        if z.shape[1] == 1:  # binary: one logistic unit
            p1 = 1.0 / (1.0 + np.exp(-np.clip(z[:, 0], -50, 50)))
            return np.column_stack([1.0 - p1, p1])
        z = z - z.max(axis=1, keepdims=True)
        e = np.exp(z)
        return np.asarray(e / e.sum(axis=1, keepdims=True))

    def predict(self, x: FloatArray) -> IntArray:
        if len(x) == 0:
            return np.zeros(0, np.int64)
        return np.asarray(self.classes[np.argmax(self.predict_proba(x), axis=1)], dtype=np.int64)

    def to_arrays(self) -> dict[str, Any]:
        """JSON-ready ``corner_model`` of the room document."""
        return {
            "kind": "mlp",
            "version": 1,
            "features": list(FEATURE_NAMES),
            "classes": [int(c) for c in self.classes],
            "activation": self.activation,
            "mean": self.mean.tolist(),
            "scale": self.scale.tolist(),
            "weights": [w.tolist() for w in self.weights],
            "biases": [b.tolist() for b in self.biases],
        }

    @staticmethod
    def from_arrays(doc: Mapping[str, Any]) -> CornerClassifier:
        """Rebuild from :meth:`to_arrays`; shapes are checked, nothing is executed."""
        try:
            if doc.get("kind") != "mlp":
                raise ValueError("corner_model.kind must be 'mlp'")
            if list(doc.get("features", [])) != list(FEATURE_NAMES):
                raise ValueError("corner_model.features do not match this version")
            mean = np.asarray(doc["mean"], dtype=np.float64)
            scale = np.asarray(doc["scale"], dtype=np.float64)
            ws = tuple(np.asarray(w, dtype=np.float64) for w in doc["weights"])
            bs = tuple(np.asarray(b, dtype=np.float64) for b in doc["biases"])
            classes = np.asarray(doc["classes"], dtype=np.int64)
            act = str(doc.get("activation", "relu"))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"$.corner_model: {exc}") from None
        if mean.shape != (N_FEATURES,) or scale.shape != (N_FEATURES,) or (scale <= 0).any():
            raise InputError("$.corner_model: mean/scale must have one positive entry per feature")
        if not ws or len(ws) != len(bs):
            raise InputError("$.corner_model: weights and biases must pair up")
        width = N_FEATURES
        for i, (w, b) in enumerate(zip(ws, bs, strict=True)):
            if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
                raise InputError(f"$.corner_model.weights[{i}]: shape {w.shape} does not chain")
            width = w.shape[1]
        if width not in (1, len(classes)) or len(classes) < 2:
            raise InputError("$.corner_model: output width does not match the classes")
        if act not in ("relu", "tanh"):
            raise InputError("$.corner_model.activation must be relu or tanh")
        for arr in (mean, scale, *ws, *bs):
            if not np.isfinite(arr).all():
                raise InputError("$.corner_model: non-finite values")
        return CornerClassifier(mean, scale, ws, bs, classes, act)


def train_classifier(
    features: FloatArray, labels: IntArray, *, seed: int = 0, hidden: tuple[int, ...] = (16, 8),
    max_iter: int = 200,
) -> CornerClassifier:
    """Train the corner MLP (scikit-learn) and export it as arrays."""
    from sklearn.neural_network import MLPClassifier  # training only: inference is numpy

    x = np.asarray(features, dtype=np.float64)
    y = np.asarray(labels, dtype=np.int64)
    if len(np.unique(y)) < 2:
        raise ValueError("training a corner classifier needs at least two classes")
    mean = x.mean(axis=0)
    scale = x.std(axis=0)
    scale = np.where(scale > 1e-9, scale, 1.0)
    # L-BFGS: full-batch and quick on the few thousand peaks of a survey.
    clf = MLPClassifier(
        hidden_layer_sizes=hidden, activation="relu", solver="lbfgs", alpha=1e-3,
        max_iter=max_iter, random_state=seed, tol=1e-6,
    )
    import warnings

    from threadpoolctl import threadpool_limits

    # One BLAS thread: the matrices are tiny, and on a busy machine a threaded BLAS makes this
    # a hundred times slower.
    with warnings.catch_warnings(), threadpool_limits(1):
        warnings.simplefilter("ignore")  # convergence warnings: the iteration cap is deliberate
        clf.fit((x - mean) / scale, y)
    return CornerClassifier(
        mean=mean, scale=scale,
        weights=tuple(np.asarray(w, dtype=np.float64) for w in clf.coefs_),
        biases=tuple(np.asarray(b, dtype=np.float64) for b in clf.intercepts_),
        classes=np.asarray(clf.classes_, dtype=np.int64),
        activation="relu",
    )


def classify(c: Candidates, model: CornerClassifier | None) -> IntArray:
    """Labels (NONE / CORNER / MARKER) of the candidates; the rule test without a model.

    A candidate whose refinement failed is never a corner: there is no position to use.
    """
    if c.n == 0:
        return np.zeros(0, np.int64)
    lab = rule_labels(c) if model is None else model.predict(c.features)
    return np.where(c.features[:, 14] > 0.5, lab, NONE).astype(np.int64)
