"""The default localizer: a stateful per-sensor tracker with global relocalization.

Per frame: prefilter → predict (constant velocity from the previous poses) → de-skew with the
predicted twist → robust Gauss–Newton on the room field → make pose and twist consistent in
closed form (or, after a surprise, fit them jointly) → validate (matched share, jump from the
prediction) → covariance, Cramér–Rao bound, degeneracy, quality.

Statuses. ``tracking`` means one thing: this scan was fitted, the fit passed validation, and
the resulting position is known to ``max_tracking_std_m`` along its weakest axis. Everything
else says what it is:
``initializing`` (no pose yet) → ``tracking`` ⇄ ``coasting`` (the scan did not confirm the
pose: a rejected fit, too few returns, or a corridor that leaves the position along it to the
prediction; the pose is the prediction with the covariance it really has) → ``relocalizing``
(after ``bad_frames`` unconfirmed frames, or at once when the scan fits the room well
elsewhere; hinted around the last pose first, then global) → ``lost`` (after ``lost_after``
failed relocalizations; global search continues). A relocalized pose is only reported as
``tracking`` once the next frame tracks from it. In a room whose symmetry the scan cannot
break (no marker, corners or reflectors that tell the twins apart) the estimate is flagged
``ambiguous`` instead of guessing.

Prediction: from wheel odometry when the caller passes the vehicle's cumulative odometry pose
with each scan (``update(scan, odom=...)``; ``roompose.core.motion``), else constant velocity
from the previous poses. With odometry the fit's prior is the odometry's prediction, so a
corridor's unobserved direction follows the wheels and its variance grows frame by frame.

Poses are the vehicle's at the scan's ``stamp_ms`` (beam 0); internally everything is the
sensor's pose, converted with the mounting transform ``mount`` (default identity).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from roompose.core.align import correlative, gn
from roompose.core.deskew import deskew
from roompose.core.fields import RoomField, build_field, room_symmetries
from roompose.core.geom import advance, compose, inverse, twist_between
from roompose.core.geom import inv_sym3 as inv3
from roompose.core.motion import MotionNoise, predict_from_odometry
from roompose.core.prefilter import BeamTable, FilteredPoints, prefilter
from roompose.core.room import Room
from roompose.core.types import FloatArray, Pose2D, PoseEstimate, PoseStatus, Scan, wrap_angle
from roompose.core.uncertainty import crlb, degeneracy, major_position_std, quality, safe_inverse


@dataclass(frozen=True, slots=True)
class LocalizerOptions:
    sigma_range: float = 0.012
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)  # sensor pose in the vehicle frame
    field_res: float = 0.01  # finest nearest-feature grid (coarsened for big rooms)
    reflector_radius: float = 0.0  # > 0: reflector landmarks are posts of this radius
    deskew: bool = True
    min_matched: float = 0.45  # share of points on walls for a tracked frame
    reloc_min_matched: float = 0.55  # ... and for accepting a global solution
    max_jump_xy: float = 0.5  # m a fit may move away from the prediction
    max_jump_theta: float = math.radians(15.0)
    bad_frames: int = 2  # failed fits in a row before relocalizing
    lost_after: int = 4  # failed relocalizations in a row before reporting lost
    hint_radius: float = 10.0  # m searched around the last pose / a device hint first
    # Twin solutions closer than this many matched points (or this share) are ambiguous: in an
    # exactly symmetric room the twins differ by noise only (a few points), while a marker or a
    # corner seen by one of them and not the other moves a dozen or more.
    ambiguity_points: int = 6
    ambiguity_margin: float = 0.004
    track_scale: float = 0.08  # Tukey start scale when tracking (m)
    accel_sigma: float = 2.0  # m/s² of unmodelled acceleration (prediction noise)
    alpha_sigma: float = 6.0  # rad/s² (prediction noise)
    model_sigma_xy: float = 0.00018  # m: floor for unmodelled error per frame (room, footprint)
    model_sigma_theta: float = 0.00003  # rad
    reloc_points: int = 100
    max_velocity: float = 4.0  # m/s; faster implied motion is treated as a glitch
    surprise_xy: float = 0.025  # m: a fit this far from the prediction re-estimates the twist
    surprise_theta: float = math.radians(0.6)
    max_predict_dt: float = 0.6  # s: frames further apart are searched, not predicted
    search_speed: float = 0.6  # m/s assumed when searching after a gap
    search_turn_rate: float = 0.6  # rad/s assumed when searching after a gap
    sparse_min_matched: float = 0.6  # matched share needed after a gap
    surprise_radius: float = 0.3  # m searched around the prediction after a surprise
    surprise_halfwidth: float = math.radians(15.0)
    motion_noise: MotionNoise = field(default_factory=MotionNoise)  # odometry noise (AMCL α₁–α₅)
    max_odometry_dt: float = 60.0  # s: odometry bridges gaps up to this long (sparse logs)
    # A fitted pose whose position std along its weakest axis exceeds this is not vouched for
    # (``coasting``): the scan left that direction to the prediction (a corridor).
    max_tracking_std_m: float = 0.1
    # Unconfirmed frames carried by odometry before relocalizing, while the predicted position
    # std stays below ``max_coast_std_m`` (without odometry: ``bad_frames``).
    odometry_coast_frames: int = 8
    max_coast_std_m: float = 0.3
    # A prediction looser than this (m, rad) also seeds the fit from a correlative search.
    seed_std_m: float = 0.04
    seed_std_rad: float = math.radians(4.0)
    # Without a motion model (no odometry, no clock, a gap) a pose is unique only when no other
    # pose within reach matches within this share of the points.
    rival_margin: float = 0.05
    odometry_gate_chi2: float = 30.0  # χ²(3) at 1 - 1e-6: fit vs odometry prediction
    initial_speed_sigma: float = 1.0  # m/s: velocity std of a fresh track (no odometry)
    # Share of points on walls for a fit the odometry agrees with. Lower it for sites with much
    # unmapped clutter: on the edmonton log 0.3 tracks 95.9 % of the scans instead of 77.6 %,
    # but 2 of 170 are then reported tracking 0.30 m off (docs/realdata.md).
    odometry_min_matched: float = 0.45
    odometry_kidnap_radius_m: float = 1.0  # with odometry, same-frame relocalization reaches this far


@dataclass
class _Track:
    pose: FloatArray  # sensor pose at stamp
    cov: FloatArray
    stamp_ms: int
    twist: FloatArray = field(default_factory=lambda: np.zeros(3))
    confirmed: bool = False
    matched: float = 1.0  # matched share of the last fitted frame
    odom: Pose2D | None = None  # the vehicle's cumulative odometry pose at stamp
    vouched: bool = False  # the pose was reported ``tracking``
    rivals: tuple[FloatArray, ...] = ()  # other poses that explained the last scan as well
    doubtful: bool = False  # carried by prediction, or a twin was as good: the pose may be wrong
    # World-frame velocity variance (2x2, (m/s)²) of the constant-velocity model: large for a
    # fresh track, small along directions the scans observe, growing along those they do not.
    vel_var: FloatArray | None = None


def _inv3_general(a: FloatArray) -> FloatArray:
    """Inverse of a general 3x3 matrix by its adjugate (np.linalg.inv costs ~20 µs here)."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = a.tolist()
    m00, m01, m02 = b1 * c2 - b2 * c1, a2 * c1 - a1 * c2, a1 * b2 - a2 * b1
    m10, m11, m12 = b2 * c0 - b0 * c2, a0 * c2 - a2 * c0, a2 * b0 - a0 * b2
    m20, m21, m22 = b0 * c1 - b1 * c0, a1 * c0 - a0 * c1, a0 * b1 - a1 * b0
    det = a0 * m00 + a1 * m10 + a2 * m20
    if det == 0.0 or not math.isfinite(det):
        pinv: FloatArray = np.asarray(np.linalg.pinv(a), dtype=np.float64)
        return pinv
    k = 1.0 / det
    out: FloatArray = np.array([[m00, m01, m02], [m10, m11, m12], [m20, m21, m22]], dtype=np.float64)
    out *= k
    return out


class Localizer:
    """``roompose.core.methods.FrameLocalizer`` for the default method."""

    def __init__(self, room: Room, **options: object) -> None:
        self.room = room
        self.options = LocalizerOptions(**options)  # type: ignore[arg-type]
        self.field: RoomField = build_field(
            room, res=self.options.field_res, reflector_radius=self.options.reflector_radius
        )
        # Big rooms repeat themselves (rack aisles): the global search there uses farther
        # returns (cross aisles, outer walls tell the rows apart), more blocks and candidates.
        xmin, ymin, xmax, ymax = room.bounds()
        big = (xmax - xmin) * (ymax - ymin) > 2000.0
        self.grids = (
            correlative.build_score_grids(self.field, max_range=70.0 if big else 30.0)
            if not self.field.empty else None
        )
        # Turns that map the room onto itself: their twins are reported, never guessed between.
        self.symmetries = room_symmetries(room, self.field)
        self._fit_opt = gn.FitOptions(sigma_range=self.options.sigma_range)
        self._mount = np.asarray(self.options.mount, dtype=np.float64)
        self._mount_inv = inverse(self._mount)
        self._mounted = bool(np.any(self._mount != 0.0))
        o = self.options
        self._floor = np.diag([o.model_sigma_xy**2, o.model_sigma_xy**2, o.model_sigma_theta**2])
        self._table: BeamTable | None = None
        self._blocks = 30_000 if big else 3_000
        self._candidates = 16 if big else 4
        self.reset()

    # -- FrameLocalizer -------------------------------------------------------------------
    def reset(self) -> None:
        self._track: _Track | None = None
        self._prior: tuple[FloatArray, float, float] | None = None
        self._bad = 0
        self._fails = 0
        self._ever = False
        self._last_known: FloatArray | None = None  # hint for relocalization after a loss
        self._last_stamp: int | None = None
        self._odom: Pose2D | None = None  # the current frame's odometry pose, if any
        self._odom_disagree = 0  # frames in a row whose fit the odometry contradicted
        # This frame's prediction (pose, covariance) and relocalized fit (fit, twist), if any.
        self._last_pred: tuple[FloatArray, FloatArray] | None = None
        self._reloc_fit: tuple[gn.FitResult, FloatArray] | None = None
        self._reloc_stamp = 0
        self._by_odometry = False  # the current frame's prediction came from odometry
        self._rejected: str | None = None  # why the current frame's tracking fit was rejected

    def set_initial_pose(
        self, x: float, y: float, theta: float, sigma_xy: float = 0.25, sigma_theta: float = 0.1
    ) -> None:
        sensor = compose(np.array([x, y, theta], dtype=np.float64), self._mount)
        self._prior = (sensor, float(sigma_xy), float(sigma_theta))
        self._track = None
        self._bad = 0
        self._fails = 0

    def update(self, scan: Scan, odom: Pose2D | None = None) -> PoseEstimate:
        """Localize one frame. ``odom``: the vehicle's cumulative odometry pose at
        ``scan.stamp_ms`` (any odometry frame, consistent from call to call), or None."""
        t0 = time.perf_counter()
        self._odom = odom if odom is not None and all(
            math.isfinite(v) for v in (odom.x, odom.y, odom.theta)) else None
        self._by_odometry = False
        self._last_pred = None
        self._reloc_fit = None
        try:
            est = self._update(scan)
        except (ValueError, FloatingPointError, IndexError, ZeroDivisionError, np.linalg.LinAlgError) as exc:
            # Localizers never raise on bad frames (architecture.md); report instead.
            est = PoseEstimate(None, None, "lost", stamp_ms=scan.stamp_ms, reason=f"error: {exc}")
        est.extras["compute_ms"] = 1000.0 * (time.perf_counter() - t0)
        if self._by_odometry:
            est.extras["odometry"] = 1.0
            # Reported so an operator sees wheels and scans parting ways (slip, a bad mount).
            est.extras["odometry_disagree_frames"] = float(self._odom_disagree)
        self._last_stamp = scan.stamp_ms
        return est

    # -- internals ------------------------------------------------------------------------
    def _vehicle(self, sensor_pose: FloatArray) -> Pose2D:
        if self._mounted:
            return Pose2D.from_array(compose(sensor_pose, self._mount_inv))
        x, y, th = sensor_pose.tolist()
        return Pose2D(x, y, wrap_angle(th))

    def _status_without_pose(self) -> PoseStatus:
        if self._fails >= self.options.lost_after:
            return "lost"
        return "relocalizing" if self._ever else "initializing"

    def _update(self, scan: Scan) -> PoseEstimate:
        stamp = scan.stamp_ms
        if self.field.empty:
            self._fails += 1
            return PoseEstimate(None, None, "lost", stamp_ms=stamp, reason="room has no walls or points")
        if self._table is None or not self._table.matches(scan):
            self._table = BeamTable.for_scan(scan)
        fp = prefilter(scan, table=self._table)
        if fp.xy.shape[0] < 20:
            return self._no_fit(stamp, f"too few valid returns ({fp.xy.shape[0]})")
        if self._track is not None:
            est = self._track_frame(scan, fp)
            if est is not None:
                return est
            # The scan does not fit the prediction. If it fits the room well near the last
            # pose (a kidnap, a wheel slip, a wrong initial pose), take that on this frame.
            last = self._track
            rejected = self._rejected
            found = self._relocalize(scan, fp, hinted_only=True)
            if found.pose is not None and not found.ambiguous and (
                    self._by_odometry or found.matched_ratio >= self.options.sparse_min_matched):
                confirmed = self._confirm_relocalized(last)
                if confirmed is not None:
                    return confirmed
                self._keep_velocity(last)
                found.reason = f"relocalized after a rejected fit: {rejected or 'no fit'}"
                return found
            if self._may_coast(stamp):
                return self._coast(stamp, f"frame rejected: {self._rejected or 'no fit'}")
        return self._relocalize(scan, fp)

    def _confirm_relocalized(self, last: _Track | None) -> PoseEstimate | None:
        """A same-frame relocalization that passes the tracking validation against the
        prediction (odometry only) is a tracking fit found from a better start: report it so."""
        fit, pred = self._reloc_fit, self._last_pred
        if fit is None or pred is None or last is None or not self._by_odometry:
            return None
        res, twist = fit
        jump = self._wrap(res.pose - pred[0])
        pstd = math.sqrt(max(float(pred[1][0, 0]), float(pred[1][1, 1])))
        if self._validate(res, jump, pred[1], pstd, math.sqrt(float(pred[1][2, 2]))) is not None:
            return None
        return self._accept_fit(res, self._reloc_stamp, twist)

    def _keep_velocity(self, last: _Track | None) -> None:
        """A pose found near the last one also tells the velocity: without it the next frame
        would be predicted at a standstill and miss again (fast robots, sparse logs)."""
        tr = self._track
        if last is None or tr is None or np.any(tr.twist != 0.0):
            return
        dt = (tr.stamp_ms - last.stamp_ms) / 1000.0
        if 0.0 < dt <= self.options.max_predict_dt:
            tw = twist_between(last.pose, tr.pose, dt)
            if math.hypot(float(tw[0]), float(tw[1])) <= self.options.max_velocity:
                tr.twist = tw

    def _may_coast(self, stamp: int) -> bool:
        """Whether an unconfirmed frame may still be carried by the prediction."""
        if self._track is None:
            return False
        if self._bad < self.options.bad_frames:
            return True
        if self._odom is None or self._track.odom is None:
            return False
        _, pcov, _, _ = self._predict(stamp)
        std = major_position_std(pcov)
        return self._bad < self.options.odometry_coast_frames and std <= self.options.max_coast_std_m

    def _no_fit(self, stamp: int, reason: str) -> PoseEstimate:
        if self._track is not None:
            self._bad += 1
            if self._may_coast(stamp):
                return self._coast(stamp, reason)
            self._track = None
        self._fails += 1
        return PoseEstimate(None, None, self._status_without_pose(), stamp_ms=stamp, reason=reason)

    def _predict(self, stamp: int) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Predicted sensor pose (3,), its covariance (3x3), the de-skew twist (3,) and dt (s)."""
        tr = self._track
        assert tr is not None
        dt = max(0.0, (stamp - tr.stamp_ms) / 1000.0)
        if self._odom is not None and tr.odom is not None and dt <= self.options.max_odometry_dt:
            pred, cov = predict_from_odometry(tr.pose, tr.cov, tr.odom, self._odom, self._mount,
                                              self.options.motion_noise)
            self._by_odometry = True
            twist = twist_between(tr.pose, pred, dt) if 0.0 < dt <= 0.5 else np.zeros(3)
            return pred, cov, twist, dt
        twist = np.zeros(3) if dt > 1.0 else tr.twist
        pred = advance(tr.pose, twist, dt)
        # Unmodelled acceleration over dt grows the prediction's covariance, and so does what
        # is not known of the velocity (along a corridor: all of it).
        qa = (0.5 * self.options.accel_sigma * dt * dt) ** 2 + 1e-8
        qw = (0.5 * self.options.alpha_sigma * dt * dt) ** 2 + 1e-10
        cov = tr.cov.copy()
        cov[0, 0] += qa
        cov[1, 1] += qa
        cov[2, 2] += qw
        if dt <= 1.0:
            cov[:2, :2] += self._vel_var(tr) * (dt * dt)
        return pred, cov, twist, dt

    def _vel_var(self, tr: _Track) -> FloatArray:
        if tr.vel_var is not None:
            return tr.vel_var
        v = self.options.initial_speed_sigma
        return np.diag([v * v, v * v])

    def _update_vel_var(self, tr: _Track, pcov: FloatArray, post: FloatArray, dt: float) -> FloatArray:
        """The velocity variance after a fit: known where the fit pinned the position (finite
        differences of two pinned poses), unchanged where the prior carried it."""
        if not 0.0 < dt <= 1.0:
            return self._vel_var(tr)
        pinv = inv3(pcov)
        if pinv is None:
            return self._vel_var(tr)
        # Share of each direction the scan observed: 0 where the posterior is the prior.
        gain = np.eye(2) - (post @ pinv)[:2, :2]
        keep = np.eye(2) - gain
        measured = (post[:2, :2] + tr.cov[:2, :2]) / (dt * dt)
        acc = (self.options.accel_sigma * dt) ** 2
        out: FloatArray = keep @ self._vel_var(tr) @ keep.T + gain @ measured @ gain.T + acc * np.eye(2)
        return 0.5 * (out + out.T)

    def _fit_deskewed(
        self,
        fp: FilteredPoints,
        init: FloatArray,
        twist: FloatArray,
        scale: float,
        prior: tuple[FloatArray, FloatArray] | None,
    ) -> gn.FitResult:
        # Below 1 mm of motion over the scan (at 5 m) the points are fitted as measured: the
        # closed-form pose/twist consistency step, which models the de-skew to first order,
        # then accounts for the whole motion (the caller passes it a zero de-skew twist).
        pts = deskew(fp.xy, fp.times, twist) if self.options.deskew and self._moving(twist, fp) else fp.xy
        return gn.fit(self.field, pts, init, self._fit_opt, scale_start=scale, ranges=fp.ranges,
                      prior=prior, times=fp.times if self.options.deskew else None)

    @staticmethod
    def _moving(twist: FloatArray, fp: FilteredPoints) -> bool:
        vx, vy, w = twist.tolist()
        return bool((math.hypot(vx, vy) + 5.0 * abs(w)) * float(fp.times[-1]) > 1e-3)

    @staticmethod
    def _consistent_pose(
        res: gn.FitResult, tr: _Track, twist: FloatArray, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """Make the fitted pose agree with the twist it implies (closed-form de-skew refinement).

        The scan was de-skewed with ``twist``; the fit moves by -K·δ for a world-frame twist
        error δ (K = ``motion_sensitivity``). The consistent pose p solves
        p = p0 - K·(f(p) - f0), f(p) being the world twist of the arc prev → p; a Newton
        step with df/dp ≈ I/dt solves it. The result blends the fit with the previous pose, so
        its covariance is propagated from both.
        """
        K = res.motion_sensitivity
        assert K is not None
        p0 = res.pose
        # Scalar math on the 3-vectors: a numpy call per 3x3 operation costs more than the work.
        c, s = math.cos(float(p0[2])), math.sin(float(p0[2]))
        fb = twist_between(tr.pose, p0, dt).tolist()
        tb = twist.tolist()
        # World-frame twist difference f(p0) - f0 (the rotation is the same for both).
        dvx, dvy = fb[0] - tb[0], fb[1] - tb[1]
        df = (c * dvx - s * dvy, s * dvx + c * dvy, fb[2] - tb[2])
        Kd = K * (1.0 / dt)
        A = Kd + np.eye(3)
        Ai = _inv3_general(A)
        # One Newton step from p0: a second one left the benchmark errors unchanged.
        k = K.tolist()
        r = [-(k[i][0] * df[0] + k[i][1] * df[1] + k[i][2] * df[2]) for i in range(3)]
        p = p0 + Ai @ np.array(r)
        # p ≈ A⁻¹ (p0 + K p_prev / dt + const): first-order propagation of both covariances.
        cov = Ai @ (res.covariance + Kd @ tr.cov @ Kd.T) @ Ai.T
        return p, 0.5 * (cov + cov.T)

    def _track_frame(self, scan: Scan, fp: FilteredPoints) -> PoseEstimate | None:
        tr = self._track
        assert tr is not None
        pred, pcov, twist, dt = self._predict(scan.stamp_ms)
        self._last_pred = (pred, pcov)
        if not self._by_odometry and (dt > self.options.max_predict_dt or scan.stamp_ms <= tr.stamp_ms):
            # A gap, or a source without a usable clock (stamps that do not advance: some
            # logs print them with five digits): the motion since the last pose is unknown.
            return self._track_sparse(scan, fp, dt if scan.stamp_ms > tr.stamp_ms else math.inf)
        pinv = inv3(pcov)
        prior = (pred, pinv if pinv is not None else safe_inverse(pcov, 1e-18))
        pstd = math.sqrt(max(float(pcov[0, 0]), float(pcov[1, 1])))
        pstd_th = math.sqrt(float(pcov[2, 2]))
        # The robust fit's basin is about its start scale: a loose prediction (odometry over
        # metres, a gap) starts wider, or the fit locks onto the nearest look-alike structure.
        scale = max(self.options.track_scale, min(0.5, 2.5 * pstd))
        res = self._fit_deskewed(fp, pred, twist, scale, prior)
        if self.grids is not None and (pstd > self.options.seed_std_m
                                       or pstd_th > self.options.seed_std_rad):
            res = self._seeded_fit(fp, pred, pcov, twist, prior, res)
        if self.options.deskew and 0.0 < dt <= 0.5 and res.motion_sensitivity is not None:
            used = twist if self._moving(twist, fp) else np.zeros(3)
            res.pose, res.covariance = self._consistent_pose(res, tr, used, dt)
        jump = res.pose - pred
        jump[2] = math.remainder(float(jump[2]), 2 * math.pi)
        joint_twist: FloatArray | None = None
        if self.options.deskew and scan.duration() > 0 and (
            not res.converged
            or math.hypot(jump[0], jump[1]) > self.options.surprise_xy
            or abs(jump[2]) > self.options.surprise_theta
        ):
            # The motion changed within the scan (start of a turn, braking): the predicted
            # twist is wrong, so fit the pose and the twist jointly from here.
            hyps = [(pred, twist)]
            if abs(twist[2]) > 0.1:
                # ... or the turn has just ended: also try the motion without it. (Without a
                # turn this hypothesis would repeat the first one.)
                still = np.array([twist[0], twist[1], 0.0])
                hyps.append((advance(tr.pose, still, dt), still))
            best: tuple[gn.FitResult, FloatArray] | None = None

            def joint(hs: list[tuple[FloatArray, FloatArray]]) -> None:
                nonlocal best
                for init, tw0 in hs:
                    jres, jtw, _ = gn.fit_with_twist(
                        self.field, fp.xy, fp.times, init, tw0, self._fit_opt, 0.3,
                        twist_sigma=(2.0, 2.0), twist_prior=tw0, iterations=24,
                    )
                    if best is None or jres.matched_ratio > best[0].matched_ratio + 0.002:
                        best = (jres, jtw)

            joint(hyps)
            if self.grids is not None and (best is None or best[0].matched_ratio < 0.97 * tr.matched):
                # Still worse than the last frame: a heading error of a few degrees is outside
                # the fit's basin, and a small correlative search around the prediction finds
                # the basin again.
                r = self.options.surprise_radius
                pts = deskew(fp.xy, fp.times, twist)
                joint([(c.pose, twist) for c in correlative.search(
                    self.grids, pts, region=(pred[0] - r, pred[1] - r, pred[0] + r, pred[1] + r),
                    theta_center=float(pred[2]), theta_halfwidth=self.options.surprise_halfwidth,
                    n_points=self.options.reloc_points, max_candidates=2,
                )])
            if best is not None and best[0].matched_ratio >= res.matched_ratio - 0.01:
                res, joint_twist = best
                jump = res.pose - pred
                jump[2] = math.remainder(float(jump[2]), 2 * math.pi)
        self._rejected = self._validate(res, jump, pcov, pstd, pstd_th)
        if self._rejected is not None:
            self._bad += 1
            return None
        tw = np.zeros(3)
        if joint_twist is not None:
            tw = joint_twist
        elif 0 < dt <= 0.5:
            vx, vy, w = twist_between(tr.pose, res.pose, dt).tolist()
            if math.hypot(vx, vy) > self.options.max_velocity:
                vx = vy = w = 0.0
            # Shrink the finite-difference twist by its own noise (Wiener): poses a few tenths
            # of a millimetre apart would otherwise feed their noise back through the de-skew.
            (cxx, _, _), (_, cyy, _), (_, _, ctt) = res.covariance.tolist()
            var_v = 2.0 * (cxx + cyy) / (dt * dt)
            var_w = 2.0 * ctt / (dt * dt)
            v2 = vx * vx + vy * vy
            w2 = w * w
            if math.isfinite(var_v) and math.isfinite(var_w):
                kv = v2 / (v2 + var_v) if v2 > 0 else 0.0
                vx, vy = vx * kv, vy * kv
                w *= w2 / (w2 + var_w) if w2 > 0 else 0.0
            tw = np.array([vx, vy, w])
        vel_var = None if self._by_odometry else self._update_vel_var(tr, pcov, res.covariance, dt)
        # A young track whose last frame was carried by the prediction has no fitted frame
        # behind this one: it stays unconfirmed whatever this fit matches.
        est = self._accept_fit(res, scan.stamp_ms, tw, young=not tr.confirmed,
                               unconfirmed=not tr.confirmed and tr.doubtful)
        if self._track is not None:
            self._track.vel_var = vel_var
        return est

    def _validate(self, res: gn.FitResult, jump: FloatArray, pcov: FloatArray, pstd: float,
                  pstd_th: float) -> str | None:
        """Why a tracking fit is not accepted (None: it is)."""
        o = self.options
        if not math.isfinite(float(res.covariance.sum())):
            return "the fit has no finite covariance"
        # With odometry the fit is also held to the odometry's prediction (below), so a view
        # that is mostly unmapped (pallets, an open door) may still confirm the pose.
        floor = o.odometry_min_matched if self._by_odometry else o.min_matched
        if res.matched_ratio < floor:
            return f"only {res.matched_ratio:.0%} of the points lie on the room"
        if math.hypot(jump[0], jump[1]) > max(o.max_jump_xy, 3.0 * pstd) or abs(jump[2]) > max(
                o.max_jump_theta, 3.0 * pstd_th):
            return "the fit jumped away from the prediction"
        if self._by_odometry and self._mahalanobis2(jump, pcov + res.covariance) > o.odometry_gate_chi2:
            # Odometry knows where the vehicle can be: the fit must agree with its prediction.
            self._odom_disagree += 1
            return "the fit disagrees with the odometry"
        if self._by_odometry:
            self._odom_disagree = 0
        return None

    def _seeded_fit(
        self, fp: FilteredPoints, pred: FloatArray, pcov: FloatArray, twist: FloatArray,
        prior: tuple[FloatArray, FloatArray], res: gn.FitResult,
    ) -> gn.FitResult:
        """With a loose prediction, also fit from the best correlative matches within 3σ of it.

        The fits all carry the prediction's prior; each is scored by its matched points less
        half its squared Mahalanobis distance from the prediction (a log-likelihood with one
        unit per matched point), so a look-alike 4σ away must explain ~8 more points to win.
        """
        assert self.grids is not None
        o = self.options
        r = min(o.hint_radius, max(0.1, 3.0 * math.sqrt(max(float(pcov[0, 0]), float(pcov[1, 1])))))
        hw = min(math.pi, max(math.radians(2.0), 3.0 * math.sqrt(float(pcov[2, 2]))))
        cands = correlative.search(
            self.grids, fp.xy, region=(pred[0] - r, pred[1] - r, pred[0] + r, pred[1] + r),
            theta_center=float(pred[2]), theta_halfwidth=hw, n_points=o.reloc_points,
            max_candidates=3, max_blocks=3_000,
        )
        def score(f: gn.FitResult) -> float:
            return f.n_matched - 0.5 * self._mahalanobis2(self._wrap(f.pose - pred), pcov)

        best, best_score = res, score(res)
        for c in cands:
            if math.hypot(*(c.pose[:2] - res.pose[:2])) < 0.02:
                continue
            f = gn.fit(self.field, fp.xy, c.pose, self._fit_opt, scale_start=0.1, ranges=fp.ranges,
                       prior=prior)
            sc = score(f)
            if sc > best_score:
                best, best_score = f, sc
        return best

    @staticmethod
    def _wrap(d: FloatArray) -> FloatArray:
        out = d.copy()
        out[2] = math.remainder(float(out[2]), 2 * math.pi)
        return out

    @staticmethod
    def _mahalanobis2(d: FloatArray, cov: FloatArray) -> float:
        info = inv3(cov)
        if info is None:
            info = safe_inverse(cov, 1e-18)
        return float(d @ info @ d)

    def _accept_fit(self, res: gn.FitResult, stamp: int, twist: FloatArray,
                    young: bool = False, unconfirmed: bool = False) -> PoseEstimate:
        """A validated tracking fit becomes the track; ``tracking`` only if it pins the position.

        ``young``: the track starts from a relocalization this fit is the first to follow. A
        prediction from a relocalized pose agrees with the next scan by construction in
        self-similar places, so the fit must also match as well as a relocalization must.
        """
        sc = self._sensor_cov(res)
        weakest = major_position_std(sc)
        self._fails = 0
        if young and (unconfirmed or res.matched_ratio < self.options.reloc_min_matched):
            est = self._estimate(res, stamp, "coasting", cov=sc.copy(), reason=(
                "the relocalized pose is not confirmed: "
                + ("the last frame was not fitted" if unconfirmed
                   else f"the scan matches {res.matched_ratio:.0%}")))
            est.quality = 0.0
            # Still unconfirmed: the next frame is held to the same bar.
            self._track = _Track(res.pose.copy(), sc, stamp, twist, False, res.matched_ratio,
                                 self._odom, False)
            self._last_known = res.pose.copy()
            return est
        if weakest > self.options.max_tracking_std_m:
            # Fitted, but the scan pinned only some directions (a corridor, one wall): the
            # position along the rest is the prediction's, so the frame is not vouched for.
            est = self._estimate(res, stamp, "coasting", cov=sc.copy(), reason=(
                f"the scan leaves the position uncertain to {weakest:.2f} m along its weakest axis"))
            est.quality = 0.0
        else:
            self._bad = 0
            est = self._estimate(res, stamp, "tracking", cov=sc.copy())
        self._track = _Track(res.pose.copy(), sc, stamp, twist, True, res.matched_ratio, self._odom,
                             est.status == "tracking")
        self._last_known = res.pose.copy()
        self._ever = True
        return est

    def _track_sparse(self, scan: Scan, fp: FilteredPoints, dt: float) -> PoseEstimate | None:
        """Frames far apart (sparse logs, dropped frames): search around the last pose.

        A constant-velocity guess is meaningless after seconds, so the area the vehicle can
        have reached (``search_speed`` x dt) is searched, and the candidate that fits best and
        lies nearest to the last pose is taken.
        """
        tr = self._track
        assert tr is not None and self.grids is not None
        o = self.options
        # The reach: where the vehicle can have gone, widened by how unsure the last pose is
        # (after an ambiguous frame the twins' spread is in its covariance). Beyond the hint
        # radius the whole room is searched, so a "unique" pose is unique in the room.
        anchor_std = math.sqrt(max(float(tr.cov[0, 0]), float(tr.cov[1, 1]))) if tr.doubtful else 0.0
        r = min(o.hint_radius, 0.3 + o.search_speed * dt) + 3.0 * anchor_std
        hw = min(math.pi, 0.3 + o.search_turn_rate * dt
                 + (3.0 * math.sqrt(float(tr.cov[2, 2])) if tr.doubtful else 0.0))
        p = tr.pose
        region = (p[0] - r, p[1] - r, p[0] + r, p[1] + r) if r <= o.hint_radius else None
        cands = correlative.search(
            self.grids, fp.xy, region=region,
            theta_center=float(p[2]), theta_halfwidth=hw if region is not None else math.pi,
            n_points=max(o.reloc_points, 250), keep=0.85, max_candidates=10,
            max_blocks=3_000 if region is not None else self._blocks,
        )
        scored: list[tuple[float, gn.FitResult]] = []
        # The last frame's twins are followed too: the rival check must see them again.
        starts = [c.pose for c in cands] + list(tr.rivals)
        for start in starts:
            res = gn.fit(self.field, fp.xy, start, self._fit_opt, scale_start=0.3, ranges=fp.ranges)
            d = math.hypot(*(res.pose[:2] - p[:2]))
            dth = abs(math.remainder(float(res.pose[2] - p[2]), 2 * math.pi))
            if (region is not None and d > r + 0.5) or not np.all(np.isfinite(res.covariance)):
                continue
            # Near-ties go to the candidate nearer the last pose.
            scored.append((res.matched_ratio - 0.005 * d - 0.01 * dth, res))
        scored.sort(key=lambda sr: -sr[0])
        best = scored[0][1] if scored else None
        # Without a motion prior a wrong place can fit a partly unmapped view: ask for more.
        if best is None or best.matched_ratio < max(o.min_matched, o.sparse_min_matched):
            self._bad += 1
            self._rejected = "no pose within reach explains the scan"
            return None
        rival = self._rival(best, [f for _, f in scored[1:]])
        if rival is not None:
            # Another pose within reach explains the scan as well (a corridor's repeating
            # doors): without a motion prior nothing tells them apart, so the nearer one is
            # kept and the spread between them goes into the covariance.
            spread = self._wrap(rival.pose - best.pose)
            est = self._accept_fit(best, scan.stamp_ms, np.zeros(3))
            assert est.covariance is not None and self._track is not None
            self._track.cov = self._track.cov + np.outer(spread, spread)
            self._track.rivals = (rival.pose.copy(),)
            self._track.doubtful = True
            est.covariance = self._track.cov.copy()
            est.status, est.quality = "coasting", 0.0
            est.reason = (f"another pose {math.hypot(spread[0], spread[1]):.2f} m away explains "
                          "the scan as well")
            return est
        if tr.doubtful:
            # Found from a pose that was itself in doubt: a search result like a relocalized
            # one, vouched for once the next frame confirms it.
            est = self._accept_fit(best, scan.stamp_ms, np.zeros(3), young=True)
            if est.status == "tracking":
                est.status, est.reason = "relocalizing", "found again after an unconfirmed frame"
                assert self._track is not None
                self._track.confirmed = self._track.vouched = False
            return est
        return self._accept_fit(best, scan.stamp_ms, np.zeros(3), young=not tr.confirmed)

    def _rival(self, best: gn.FitResult, others: list[gn.FitResult]) -> gn.FitResult | None:
        """A distinct pose (> 0.3 m or 5° away) that matches about as many points as ``best``."""
        o = self.options
        tol = max(o.ambiguity_points, o.rival_margin * best.n_points)
        for f in others:
            dd = self._wrap(f.pose - best.pose)
            if (math.hypot(dd[0], dd[1]) > 0.3 or abs(dd[2]) > math.radians(5)) and \
                    f.n_matched >= best.n_matched - tol:
                return f
        return None

    def _coast(self, stamp: int, reason: str) -> PoseEstimate:
        pred, pcov, twist, dt = self._predict(stamp)
        tr = self._track
        assert tr is not None
        if dt <= self.options.max_predict_dt or self._by_odometry:
            self._track = _Track(pred, pcov, stamp, twist, tr.confirmed, tr.matched, self._odom,
                                 doubtful=True)
        # After a gap the last fitted pose stays the anchor, so the next search widens.
        return PoseEstimate(
            self._vehicle(pred), pcov, "coasting", quality=0.0, stamp_ms=stamp, reason=reason
        )

    def _sensor_cov(self, res: gn.FitResult) -> FloatArray:
        cov: FloatArray = res.covariance + self._floor
        return cov

    def _estimate(
        self, res: gn.FitResult, stamp: int, status: PoseStatus, ambiguous: bool = False,
        reason: str | None = None, cov: FloatArray | None = None,
    ) -> PoseEstimate:
        bound = crlb(res.crlb_information)
        deg = degeneracy(bound)
        if cov is None:
            cov = self._sensor_cov(res)
        est = PoseEstimate(
            pose=self._vehicle(res.pose),
            covariance=cov,
            status=status,
            quality=quality(res.matched_ratio, res.rms, deg.degenerate, ambiguous),
            matched_ratio=res.matched_ratio,
            stamp_ms=stamp,
            reason=reason,
            degenerate=deg.degenerate,
            crlb=bound,
            method="default",
            iterations=res.iterations,
            ambiguous=ambiguous,
        )
        est.extras["rms_m"] = res.rms
        if deg.degenerate:
            est.extras["degenerate_axis_rad"] = deg.axis
            est.extras["weakest_std_m"] = deg.weakest_std
        return est

    # -- global relocalization ------------------------------------------------------------
    def _reflector_matches(self, scan: Scan, pose: FloatArray) -> int:
        lms = self.room.reflectors()
        if not scan.reflectors or not lms:
            return 0
        obs = []
        for r in scan.reflectors:
            if r.x is not None and r.y is not None:
                obs.append((r.x, r.y))
            elif r.distance is not None and r.bearing is not None:
                obs.append((r.distance * math.cos(r.bearing), r.distance * math.sin(r.bearing)))
        if not obs:
            return 0
        o = np.asarray(obs)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        wx = c * o[:, 0] - s * o[:, 1] + pose[0]
        wy = s * o[:, 0] + c * o[:, 1] + pose[1]
        L = np.array([[lm.x, lm.y] for lm in lms])
        d = np.hypot(wx[:, None] - L[None, :, 0], wy[:, None] - L[None, :, 1]).min(axis=1)
        return int((d < 0.25).sum())

    def _relocalize(self, scan: Scan, fp: FilteredPoints, hinted_only: bool = False) -> PoseEstimate:
        """Search the room for the scan's pose: near the prior and hints first, then everywhere.

        ``hinted_only``: the track's frame just failed; search only around the prediction and
        the hints (no global search) and leave the track untouched when nothing is found.
        """
        stamp = scan.stamp_ms
        assert self.grids is not None
        pts = fp.xy
        fits: list[tuple[gn.FitResult, FloatArray]] = []

        prior_fit: tuple[FloatArray, FloatArray] | None = None
        if self._prior is not None:
            # The operator's pose also constrains what the room cannot (a long aisle).
            pp, psxy, psth = self._prior
            prior_fit = (pp, np.diag([psxy**-2, psxy**-2, psth**-2]))

        def refine(init: FloatArray, scale: float) -> tuple[gn.FitResult, FloatArray]:
            # The motion is unknown here: fit the pose and the twist during the scan jointly,
            # and keep the twist only when the scan shows it (a standing vehicle's twist is noise).
            if not self.options.deskew or scan.duration() <= 0.0:
                return gn.fit(self.field, pts, init, self._fit_opt, scale_start=scale,
                              ranges=fp.ranges, prior=prior_fit), np.zeros(3)
            res, tw, tcov = gn.fit_with_twist(self.field, pts, fp.times, init, None, self._fit_opt,
                                              scale, prior=prior_fit)
            # A single scan pins the twist to a few cm/s only: keep it when it is significant.
            try:
                chi2 = float(tw @ np.linalg.solve(tcov, tw))
            except np.linalg.LinAlgError:
                chi2 = 0.0
            if not chi2 > 25.0:
                res = gn.fit(self.field, pts, res.pose, self._fit_opt,
                             scale_start=self._fit_opt.scale_final, ranges=fp.ranges, prior=prior_fit)
                tw = np.zeros(3)
            return res, tw

        near_prior: FloatArray | None = None
        searches: list[dict[str, object]] = []
        if self._prior is not None:
            p, sxy, sth = self._prior
            near_prior = p
            if sxy <= 0.05 and sth <= math.radians(3):
                fits.append(refine(p, max(0.08, 3 * sxy)))
            r = min(max(3 * sxy, 0.3), self.options.hint_radius)
            searches.append(dict(region=(p[0] - r, p[1] - r, p[0] + r, p[1] + r),
                                 theta_center=float(p[2]), theta_halfwidth=min(math.pi, max(3 * sth, 0.1))))
        hints: list[FloatArray] = []
        if scan.device_pose is not None:
            dp = scan.device_pose
            hints.append(compose(np.array([dp.x, dp.y, dp.theta]), self._mount))
        if self._track is not None:
            hints.append(self._predict(stamp)[0] if hinted_only else self._track.pose)
        elif self._last_known is not None:
            hints.append(self._last_known)
        r = self.options.hint_radius
        turn: dict[str, float] = {}
        if hinted_only and self._by_odometry and self._last_pred is not None:
            # The wheels bound where the vehicle can be: a slip of a metre or five of the
            # prediction's σ, not a teleport. A scan that fits only far away (a self-similar
            # place seen from a mostly unmapped spot) coasts on the odometry instead; a real
            # kidnap is found by the full search once coasting runs out.
            pc = self._last_pred[1]
            r = min(r, max(self.options.odometry_kidnap_radius_m,
                           5.0 * math.sqrt(max(float(pc[0, 0]), float(pc[1, 1])))))
            # ... and the heading too: a wrong heading turns every later odometry step the
            # wrong way, and the next prediction then agrees with a wrong fit.
            turn = {"theta_center": float(self._last_pred[0][2]),
                    "theta_halfwidth": min(math.pi, max(math.radians(15.0),
                                                        5.0 * math.sqrt(float(pc[2, 2]))))}
        for h in hints:
            fits.append(refine(h, 0.3))
            searches.append(dict(region=(h[0] - r, h[1] - r, h[0] + r, h[1] + r), **turn))
        if not hinted_only:
            searches.append({})
        best = self._pick(fits, pts, scan, near_prior)
        searched_region = False
        for kw in searches:
            # Done when unambiguous; an ambiguity found near a hint is not resolved by
            # searching the whole room, so it is reported as it is.
            if best is not None and (not best[1] or searched_region):
                break
            searched_region = searched_region or "region" in kw
            region = kw.get("region")
            small = isinstance(region, tuple) and (region[2] - region[0]) * (region[3] - region[1]) <= 1000.0
            cands = correlative.search(
                self.grids, pts, n_points=self.options.reloc_points,
                max_blocks=3_000 if small else self._blocks,
                max_candidates=self._candidates, **kw,  # type: ignore[arg-type]
            )
            # A plain fit ranks the candidates; only the best few get the joint pose+twist fit.
            quick = [gn.fit(self.field, pts, c.pose, self._fit_opt, scale_start=0.3, ranges=fp.ranges,
                            prior=prior_fit) for c in cands]
            quick.sort(key=lambda f: -f.n_matched)
            for q in quick[:3]:
                fits.append(refine(q.pose, 0.1))
            best = self._pick(fits, pts, scan, near_prior)
        if best is None or (hinted_only and best[1]):
            if hinted_only:
                return PoseEstimate(None, None, self._status_without_pose(), stamp_ms=stamp,
                                    ambiguous=best is not None)
            self._track = None
            self._fails += 1
            return PoseEstimate(None, None, self._status_without_pose(), stamp_ms=stamp,
                                reason="no pose in the room explains the scan")
        (res, twist), ambiguous = best
        self._reloc_fit, self._reloc_stamp = (res, twist), stamp
        if ambiguous:
            status: PoseStatus = "relocalizing" if self._ever else "initializing"
            return self._estimate(res, stamp, status, ambiguous=True,
                                  reason="ambiguous: the room's symmetry is not broken by the scan")
        was_ever = self._ever
        self._fails = 0
        self._bad = 0
        self._prior = None
        self._track = _Track(res.pose.copy(), self._sensor_cov(res), stamp, twist, False,
                             res.matched_ratio, self._odom)
        self._ever = True
        status = "relocalizing" if was_ever else "initializing"
        self._last_known = res.pose.copy()
        return self._estimate(res, stamp, status, reason="global relocalization")

    def _pick(
        self,
        fits: list[tuple[gn.FitResult, FloatArray]],
        pts: FloatArray,
        scan: Scan,
        near: FloatArray | None,
    ) -> tuple[tuple[gn.FitResult, FloatArray], bool] | None:
        pairs = [ft for ft in fits if ft[0].matched_ratio >= self.options.reloc_min_matched
                 and bool(np.all(np.isfinite(ft[0].covariance)))]
        if not pairs:
            return None
        pairs.sort(key=lambda ft: -ft[0].matched_ratio)
        best = pairs[0][0]

        def distinct(f: gn.FitResult) -> bool:
            dth = abs(math.remainder(float(f.pose[2] - best.pose[2]), 2 * math.pi))
            return math.hypot(*(f.pose[:2] - best.pose[:2])) > 0.3 or dth > math.radians(5)

        group = [pairs[0]] + [
            ft for ft in pairs[1:]
            if best.n_matched - ft[0].n_matched
            < max(self.options.ambiguity_points, self.options.ambiguity_margin * best.n_points)
            and distinct(ft[0])
        ]
        # A symmetric room's twins fit exactly as well even when the search did not visit them.
        for sym in self.symmetries:
            twin = compose(sym, best.pose)
            if all(math.hypot(*(twin[:2] - ft[0].pose[:2])) > 0.3 for ft in group):
                tres = gn.fit(self.field, pts, twin, self._fit_opt,
                              scale_start=self._fit_opt.scale_final)
                group.append((tres, pairs[0][1]))
        if len(group) == 1:
            return pairs[0], False
        # Symmetry breakers: the device's reflectors, then the prior.
        refl = [self._reflector_matches(scan, ft[0].pose) for ft in group]
        if max(refl) > 0 and refl.count(max(refl)) == 1:
            return group[int(np.argmax(refl))], False
        if near is not None:
            d = [math.hypot(*(ft[0].pose[:2] - near[:2]))
                 + 2.0 * abs(math.remainder(float(ft[0].pose[2] - near[2]), 2 * math.pi))
                 for ft in group]
            order = np.argsort(d)
            if d[order[0]] < 0.5 * d[order[1]]:
                return group[int(order[0])], False
        return pairs[0], True
