"""The paper's phase 2 as a :class:`~roompose.core.methods.FrameLocalizer`.

Every frame: filter → curvature → peaks → classify → refine → geometric pose → optimiser
(brute force, Monte Carlo or SGD) → :class:`PoseEstimate` with the covariance read from the
error surface. The paper localizes every frame on its own; a previous good pose (or one set
with :meth:`PaperLocalizer.set_initial_pose`) is only used as an extra candidate when the
corners cannot give one, so a frame full of people does not lose the track.

For a drawn room (walls only) the reference points are sampled from the walls with their exact
normals and the reference corners are the polygon vertices; without a trained corner model the
classifier is replaced by the rule test of :func:`roompose.core.corners.rule_labels`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from roompose.core import corners as corner_mod
from roompose.core.align import paper as align
from roompose.core.filters import RoomStats, filter_points, room_stats
from roompose.core.geom import compose, compose_jacobian_left, inverse
from roompose.core.geometric import (
    GeometricPose,
    RoomGeometry,
    Scorer,
    geometric_pose,
    room_geometry,
)
from roompose.core.room import Room
from roompose.core.scanpoints import scan_to_points
from roompose.core.types import FloatArray, Pose2D, PoseEstimate, Scan
from roompose.errors import InputError

METHODS = ("bruteforce", "montecarlo", "sgd")
#: A frame needs this many usable points to be aligned at all.
MIN_POINTS = 60
#: Alignment accepted as tracking: this share of points on the room, error below this (m).
MIN_INLIERS = 0.5
MAX_ERROR = 0.04


def reference_field(room: Room, res: float = 0.02) -> align.ReferenceField:
    """The alignment field of a room: survey points when it has them, else sampled walls."""
    if room.points is not None and len(room.points) >= 10:
        pts = room.points[:, :2]
        return align.build_field(pts, None, room.points[:, 2], res=res)
    pts, nrm = align.sample_segments(room.segments(), spacing=0.01)
    if len(pts) == 0:
        raise InputError("the room has neither walls nor points to align against")
    return align.build_field(pts, nrm, None, res=res)


class PaperLocalizer:
    """``PaperLocalizer(room, method="bruteforce"|"montecarlo"|"sgd", **options)``.

    Options: ``steps`` and ``span`` of the brute-force grid (default 64³ over ±16 cm, ±3.2°),
    ``samples`` (Monte Carlo), ``cap`` (truncation, m), ``max_points`` (points per grid pose),
    ``seed``, ``res`` (field resolution, m), ``mount`` (the sensor's (x, y, theta) on the
    vehicle; poses are reported for the vehicle), ``sensor_id`` (ignored).
    """

    def __init__(self, room: Room, method: str = "bruteforce", **options: Any) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown paper method {method!r}; choose one of {', '.join(METHODS)}")
        self.room = room
        self.method = method
        self.cap = float(options.pop("cap", 0.05))
        self.seed = int(options.pop("seed", 0))
        res = float(options.pop("res", 0.02))
        self.steps = tuple(options.pop("steps", align.DEFAULT_STEPS))
        self.span = tuple(options.pop("span", align.DEFAULT_SPAN))
        self.samples = int(options.pop("samples", 4096))
        self.max_points = int(options.pop("max_points", 192))
        options.pop("sensor_id", None)
        # The sensor's pose on the vehicle (x, y, theta): scans are aligned as the sensor, the
        # pose reported is the vehicle reference point's.
        mount = options.pop("mount", None)
        self.mount = np.zeros(3) if mount is None else np.asarray(mount, dtype=np.float64).reshape(3)
        if options:
            raise ValueError(f"unknown PaperLocalizer options: {', '.join(sorted(options))}")
        self.field = reference_field(room, res)
        self.geometry: RoomGeometry = room_geometry(room)
        self.stats: RoomStats = room_stats(room)
        self.model: corner_mod.CornerClassifier | None = None
        if room.corner_model is not None:
            self.model = corner_mod.CornerClassifier.from_arrays(room.corner_model)
        self._prior: FloatArray | None = None
        self._frames = 0

    # FrameLocalizer -------------------------------------------------------------------------

    def set_initial_pose(
        self, x: float, y: float, theta: float, sigma_xy: float = 0.25, sigma_theta: float = 0.1
    ) -> None:
        self._prior = compose(np.array([x, y, theta], dtype=np.float64), self.mount)

    def _vehicle(self, sensor_pose: FloatArray, cov: FloatArray | None) -> tuple[Pose2D, FloatArray | None]:
        """Sensor pose (and covariance) → the vehicle reference point's."""
        if not self.mount.any():
            return Pose2D.from_array(sensor_pose), cov
        inv = inverse(self.mount)
        v = compose(sensor_pose, inv)
        if cov is None:
            return Pose2D.from_array(v), None
        jac = compose_jacobian_left(sensor_pose, inv)
        return Pose2D.from_array(v), jac @ cov @ jac.T

    def reset(self) -> None:
        self._prior = None

    def update(self, scan: Scan, odom: Pose2D | None = None) -> PoseEstimate:
        # The paper's method localizes each frame from the room alone; odometry is not used.
        del odom
        try:
            return self._update(scan)
        except Exception as exc:  # a localizer never raises for a bad frame
            return PoseEstimate(None, None, "lost", stamp_ms=int(scan.stamp_ms), method=self.method,
                                reason=f"internal error: {type(exc).__name__}: {exc}")

    # ----------------------------------------------------------------------------------------

    def _score(self, pts: FloatArray) -> Scorer:
        sub = align.subsample(pts, 256)

        def score(poses: FloatArray) -> FloatArray:
            # Each candidate is polished briefly first: a few centimetres of geometric error
            # would otherwise swamp the small asymmetries that tell the candidates apart.
            out = np.empty(len(poses))
            for q, p in enumerate(poses):
                pp, _, _ = align.gauss_newton(self.field, sub, p, iters=5, caps=(0.3, 0.15, 0.08))
                out[q] = math.sqrt(float(align.pose_errors(self.field, sub, pp[None, :], 0.1)[0]))
            return out

        return score

    def _labels(self, cands: corner_mod.Candidates) -> tuple[NDArray[np.int64], bool]:
        """Corner labels of the candidates, and whether the rule test had to help the MLP."""
        labels = corner_mod.classify(cands, self.model)
        if self.model is not None and int((labels != corner_mod.NONE).sum()) < 3:
            # The network was trained on one drive; where it finds too few corners (a part of
            # the room the survey saw only from afar), the rule test adds its corners.
            rule = corner_mod.classify(cands, None)
            return np.where(labels == corner_mod.NONE, rule, labels), True
        return labels, False

    def _start(self, geo_pose: FloatArray | None, score: Scorer) -> FloatArray | None:
        """Where the optimiser starts: the geometric pose, or the last pose if it scores
        clearly better (or there is no geometric pose)."""
        if geo_pose is None:
            return None if self._prior is None else self._prior.copy()
        if self._prior is not None:
            s = score(np.vstack([geo_pose, self._prior]))
            if s[1] < s[0] * 0.9:
                return self._prior.copy()
        return geo_pose

    def _update(self, scan: Scan) -> PoseEstimate:
        self._frames += 1
        stamp = int(scan.stamp_ms)
        sp = scan_to_points(scan)
        circular = scan.n * abs(scan.angle_step) >= 2 * math.pi - 1.5 * abs(scan.angle_step)
        filt = filter_points(sp, self.stats, circular=circular)
        pts = sp.xy[filt.keep]
        extras: dict[str, float] = {"points": float(len(pts))}
        if len(pts) < MIN_POINTS:
            return PoseEstimate(None, None, "lost", stamp_ms=stamp, method=self.method,
                                reason=f"no usable frame: {len(pts)} valid points", extras=extras)
        # Beam order is angle order: the last point neighbours the first on a full revolution,
        # whatever was filtered out in between (the boundary splits at gaps anyway).
        cands = corner_mod.detect(sp.xy[filt.corner_mask], circular=circular)
        labels, fallback = self._labels(cands)
        is_m = labels == corner_mod.MARKER
        # Marker corners are corners of the room too; the marker class also tells the walls apart.
        use = (labels == corner_mod.CORNER) | is_m
        score = self._score(pts)
        geo = geometric_pose(cands.refined[use], cands.arm_dir[use], self.geometry, score=score,
                             markers=cands.refined[is_m], arm_weights=cands.arm_len[use])
        extras.update(corners=float(use.sum()), peaks=float(cands.n), rule_fallback=float(fallback),
                      marker_seen=float(geo.marker_seen), people_points=float(filt.removed.get("foreground", 0)))
        start = self._start(geo.pose, score)
        if start is None:
            return PoseEstimate(None, None, "lost", stamp_ms=stamp, method=self.method,
                                reason=f"no geometric pose: {geo.reason}", extras=extras)
        start = self._guard(pts, start, extras)
        res = self._optimise(pts, start)
        geo_err = math.sqrt(float(align.pose_errors(self.field, pts, start[None, :], self.cap)[0]))
        extras.update(error=res.error, geometric_error=geo_err, evaluations=float(res.evaluations))
        return self._estimate(res, geo, geo_err, pts, start, stamp, extras)

    def _estimate(self, res: align.AlignResult, geo: GeometricPose, geo_err: float, pts: FloatArray,
                  start: FloatArray, stamp: int, extras: dict[str, float]) -> PoseEstimate:
        """The frame's estimate: the optimiser's pose if it fits, else the geometric pose if
        that holds up, else lost."""
        good = res.inlier_ratio >= MIN_INLIERS and res.error <= MAX_ERROR and not res.at_edge
        if good and res.error <= 1.02 * geo_err + 2e-4:
            self._prior = res.pose.copy()
            quality = float(np.clip(res.inlier_ratio * min(1.0, 0.02 / max(res.error, 1e-9)), 0.0, 1.0))
            vpose, vcov = self._vehicle(res.pose, res.covariance)
            return PoseEstimate(
                vpose, vcov, "tracking", quality=quality,
                matched_ratio=res.inlier_ratio, stamp_ms=stamp, method=self.method,
                iterations=res.evaluations, ambiguous=geo.ambiguous, extras=extras,
            )
        # The optimiser has nothing better: fall back to the geometric pose if it holds up.
        g_in = float((align.residuals(self.field, pts, start) < self.cap).mean())
        if geo.pose is not None and g_in >= MIN_INLIERS * 0.8:
            vpose, vcov = self._vehicle(start, np.diag([0.05**2, 0.05**2, math.radians(2.0) ** 2]))
            return PoseEstimate(
                vpose, vcov, "relocalizing", quality=0.3 * g_in, matched_ratio=g_in,
                stamp_ms=stamp, method=self.method, reason="optimiser found nothing better than the "
                "geometric pose", ambiguous=geo.ambiguous, extras=extras,
            )
        reason = geo.reason
        return PoseEstimate(
            None, None, "lost", stamp_ms=stamp, method=self.method, matched_ratio=res.inlier_ratio,
            reason=(f"alignment failed: {res.inlier_ratio:.0%} of points on the room, error "
                    f"{100 * res.error:.1f} cm" + (f"; {reason}" if reason else "")),
            extras=extras,
        )

    def _guard(self, pts: FloatArray, start: FloatArray, extras: dict[str, float]) -> FloatArray:
        """A geometric pose further off than the optimisers can reach (a corner matched to its
        neighbour half a metre away) is replaced by its polished version: the search then
        starts where the room actually fits."""
        sub = align.subsample(pts, 256)
        pol, _, ratio = align.gauss_newton(self.field, sub, start, iters=8, caps=(0.3, 0.15, 0.08))
        d = pol - start
        far = math.hypot(d[0], d[1]) > 0.5 * float(self.span[0]) or abs(d[2]) > 0.5 * float(self.span[2])
        if far and ratio > 0.5:
            e0, e1 = align.pose_errors(self.field, sub, np.vstack([start, pol]), 0.1)
            if e1 < e0:
                extras["geometric_corrected"] = 1.0
                return pol
        return start

    def _optimise(self, pts: FloatArray, start: FloatArray) -> align.AlignResult:
        steps = (int(self.steps[0]), int(self.steps[1]), int(self.steps[2]))
        span = (float(self.span[0]), float(self.span[1]), float(self.span[2]))
        if self.method == "bruteforce":
            return align.bruteforce(self.field, pts, start, steps=steps, span=span, cap=self.cap,
                                    max_points=self.max_points, keep_surface=False)
        if self.method == "montecarlo":
            return align.montecarlo(self.field, pts, start, samples=self.samples, steps=steps,
                                    span=span, cap=self.cap, max_points=self.max_points,
                                    seed=self.seed + self._frames)
        return align.sgd(self.field, pts, start, seed=self.seed + self._frames)
