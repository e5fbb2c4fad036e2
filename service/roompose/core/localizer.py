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
``ambiguous`` instead of guessing. These rules live in ``core.track_state``: this module
computes each frame's evidence and hands it to ``track_state.transition``.

Prediction: from wheel odometry when the caller passes the vehicle's cumulative odometry pose
with each scan (``update(scan, odom=...)``; ``roompose.core.motion``), else constant velocity
from the previous poses. With odometry the fit's prior is the odometry's prediction, so a
corridor's unobserved direction follows the wheels and its variance grows frame by frame.

Poses are the vehicle's at the scan's ``stamp_ms`` (beam 0); internally everything is the
sensor's pose (``T_room_sensor``, (3,) x m, y m, θ rad), converted with the mounting transform
``mount`` (``T_vehicle_sensor``, default identity). Options: ``core.localizer_options``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from roompose.core.align import correlative, gn
from roompose.core.deskew import deskew
from roompose.core.fields import RoomField, build_field
from roompose.core.geom import advance, compose, inverse, twist_between, twist_between_floats
from roompose.core.geom import inv_sym3 as inv3
from roompose.core.localizer_options import LocalizerOptions
from roompose.core.motion import predict_from_odometry
from roompose.core.prefilter import BeamTable, FilteredPoints, prefilter
from roompose.core.room import Room
from roompose.core.room_search import Fit, Prior, RoomSearch, SearchArea, box_around, position_std
from roompose.core.track_state import (
    Ambiguous,
    Blind,
    Coasted,
    Event,
    Fitted,
    InitialPose,
    NoRoom,
    NotFound,
    OdometryChecked,
    Rejected,
    Relocalized,
    Track,
    TrackState,
    Transition,
    may_coast,
    status_without_pose,
    transition,
)
from roompose.core.types import FloatArray, Pose2D, PoseEstimate, PoseStatus, Scan, wrap_angle
from roompose.core.uncertainty import crlb, degeneracy, major_position_std, quality, safe_inverse
from roompose.errors import ConfigError

__all__ = ["Localizer", "LocalizerOptions"]

# Regularisation of a singular covariance's inverse (numerical, not a tuning choice).
_PINV_EPS = 1e-18




def _inv3_general(a: FloatArray) -> FloatArray:
    """Inverse of a general 3x3 matrix by its adjugate (np.linalg.inv costs ~20 µs here)."""
    return _inv3_rows(a.tolist())


def _inv3_rows(rows: list[list[float]]) -> FloatArray:
    """``_inv3_general`` of a 3x3 matrix given as its rows in plain floats."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = rows
    m00, m01, m02 = b1 * c2 - b2 * c1, a2 * c1 - a1 * c2, a1 * b2 - a2 * b1
    m10, m11, m12 = b2 * c0 - b0 * c2, a0 * c2 - a2 * c0, a2 * b0 - a0 * b2
    m20, m21, m22 = b0 * c1 - b1 * c0, a1 * c0 - a0 * c1, a0 * b1 - a1 * b0
    det = a0 * m00 + a1 * m10 + a2 * m20
    if det == 0.0 or not math.isfinite(det):
        pinv: FloatArray = np.asarray(np.linalg.pinv(np.array(rows, dtype=np.float64)), dtype=np.float64)
        return pinv
    k = 1.0 / det
    out: FloatArray = np.array([[m00, m01, m02], [m10, m11, m12], [m20, m21, m22]], dtype=np.float64)
    out *= k
    return out


Mat2 = tuple[tuple[float, float], tuple[float, float]]


def _sandwich2(a: Mat2, b: Mat2) -> Mat2:
    """A B Aᵀ of 2x2 matrices in plain floats."""
    (a00, a01), (a10, a11) = a
    (b00, b01), (b10, b11) = b
    m00, m01 = a00 * b00 + a01 * b10, a00 * b01 + a01 * b11
    m10, m11 = a10 * b00 + a11 * b10, a10 * b01 + a11 * b11
    return ((m00 * a00 + m01 * a01, m00 * a10 + m01 * a11),
            (m10 * a00 + m11 * a01, m10 * a10 + m11 * a11))


def _wrap(d: FloatArray) -> FloatArray:
    """A pose difference (3,) with its heading wrapped to (−π, π]."""
    out = d.copy()
    out[2] = math.remainder(float(out[2]), 2 * math.pi)
    return out


def _mahalanobis2(d: FloatArray, cov: FloatArray) -> float:
    info = inv3(cov)
    if info is None:
        info = safe_inverse(cov, _PINV_EPS)
    return float(d @ info @ d)


class Localizer:
    """``roompose.core.methods.FrameLocalizer`` for the default method.

    ``Localizer(room, options=LocalizerOptions(...))`` or ``Localizer(room, **flat_options)``
    (``LocalizerOptions.from_mapping``: flat names or group blocks).
    """

    def __init__(self, room: Room, options: LocalizerOptions | None = None, **flat: Any) -> None:
        self.room = room
        if options is not None and flat:
            raise ConfigError("pass the localizer options as LocalizerOptions or as names, not both")
        self.options = options if options is not None else LocalizerOptions.from_mapping(flat)
        o = self.options
        self.field: RoomField = build_field(room, res=o.grid.field_res,
                                            reflector_radius=o.grid.reflector_radius)
        self._fit_opt = gn.FitOptions(sigma_range=o.sensor.sigma_range)
        self.room_search = RoomSearch(room, self.field, o, self._fit_opt)
        self.grids = self.room_search.grids
        self._mount = np.asarray(o.sensor.mount, dtype=np.float64)  # T_vehicle_sensor
        self._mount_inv = inverse(self._mount)
        self._mounted = bool(np.any(self._mount != 0.0))
        t = o.tracking
        # The room's own accuracy (a map drawn with SLAM poses, a drawing's tolerance) bounds
        # what any fit to it can know: below it the covariance would claim more than the map.
        acc = room.accuracy
        sxy = max(t.model_sigma_xy, acc.xy_m if acc is not None else 0.0)
        sth = max(t.model_sigma_theta, acc.theta_rad if acc is not None else 0.0)
        self._floor = np.diag([sxy**2, sxy**2, sth**2])
        self._table: BeamTable | None = None
        self.reset()

    # -- FrameLocalizer -------------------------------------------------------------------
    def reset(self) -> None:
        self._state = TrackState()
        self._new_frame(None)

    def set_initial_pose(
        self, x: float, y: float, theta: float, sigma_xy: float = 0.25, sigma_theta: float = 0.1
    ) -> None:
        T_room_sensor = compose(np.array([x, y, theta], dtype=np.float64), self._mount)
        self._state = dataclasses.replace(
            self._state, initial=InitialPose(T_room_sensor, float(sigma_xy), float(sigma_theta)),
            track=None, unconfirmed_frames=0, failed_searches=0)

    @property
    def state(self) -> TrackState:
        """What the tracker remembers between frames (read only)."""
        return self._state

    def update(self, scan: Scan, odom: Pose2D | None = None) -> PoseEstimate:
        """Localize one frame. ``odom``: the vehicle's cumulative odometry pose at
        ``scan.stamp_ms`` (any odometry frame, consistent from call to call), or None."""
        t0 = time.perf_counter()
        self._new_frame(odom if odom is not None and all(
            math.isfinite(v) for v in (odom.x, odom.y, odom.theta)) else None)
        try:
            est = self._update(scan)
        except (ValueError, FloatingPointError, IndexError, ZeroDivisionError, np.linalg.LinAlgError) as exc:
            # Localizers never raise on bad frames (architecture.md); report instead.
            est = PoseEstimate(None, None, "lost", stamp_ms=scan.stamp_ms, reason=f"error: {exc}")
        if self._odom is not None and not self._odometry_trusted:
            self._recheck_odometry(est)
            est.extras["odometry_distrusted"] = 1.0
            if est.reason is None:
                est.reason = (f"odometry ignored: it contradicted the scan on "
                              f"{self.options.integrity.odometry_distrust_frames} frames in a row")
        est.extras["compute_ms"] = 1000.0 * (time.perf_counter() - t0)
        if self._by_odometry:
            est.extras["odometry"] = 1.0
            # Reported so an operator sees wheels and scans parting ways (slip, a bad mount).
            est.extras["odometry_disagree_frames"] = float(self._state.odometry_disagreements)
        return est

    # -- state ----------------------------------------------------------------------------
    def _new_frame(self, odom: Pose2D | None) -> None:
        """Reset what one frame computes on its way (not state: nothing of it outlives it)."""
        self._odom = odom  # this frame's odometry pose, if any
        # Whether this frame's prediction may use it (the scan overruled it for long: not)
        self._odometry_trusted = not self._state.odometry_distrusted
        self._track_before = self._state.track  # the track as this frame found it
        self._by_odometry = False  # this frame's prediction came from odometry
        self._last_pred: tuple[FloatArray, FloatArray] | None = None  # prediction (3,), (3, 3)
        self._reloc_fit: Fit | None = None  # this frame's relocalized fit
        self._rejected: str | None = None  # why this frame's tracking fit was rejected
        # The state before this frame's first odometry check (None: not checked yet): a frame
        # gives one verdict, however many of its fits are checked.
        self._odometry_before: TrackState | None = None

    def _apply(self, event: Event) -> Transition:
        out = transition(self._state, event, self.options.integrity)
        self._state = out.state
        return out

    def _track(self) -> Track:
        tr = self._state.track
        assert tr is not None
        return tr

    def _vehicle(self, T_room_sensor: FloatArray) -> Pose2D:
        if self._mounted:
            return Pose2D.from_array(compose(T_room_sensor, self._mount_inv))
        x, y, th = T_room_sensor.tolist()
        return Pose2D(x, y, wrap_angle(th))

    # -- per frame ------------------------------------------------------------------------
    def _update(self, scan: Scan) -> PoseEstimate:
        stamp = scan.stamp_ms
        if self.field.empty:
            out = self._apply(NoRoom())
            assert out.status is not None
            return PoseEstimate(None, None, out.status, stamp_ms=stamp, reason="room has no walls or points")
        if self._table is None or not self._table.matches(scan):
            self._table = BeamTable.for_scan(scan)
        fp = prefilter(scan, table=self._table)
        if fp.xy.shape[0] < self.options.sensor.min_returns:
            return self._no_fit(stamp, f"too few valid returns ({fp.xy.shape[0]})")
        if self._state.track is not None:
            last_matched = self._track().matched_share
            est = self._track_frame(scan, fp)
            if est is None:
                return self._after_rejected_fit(scan, fp)
            if est.matched_ratio < self.options.search.matched_drop_ratio * last_matched:
                return self._better_elsewhere(scan, fp, est)
            return est
        return self._relocalize(scan, fp)

    def _after_rejected_fit(self, scan: Scan, fp: FilteredPoints) -> PoseEstimate:
        """The scan does not fit the prediction. If it fits the room well near the last pose (a
        kidnap, a wheel slip, a wrong initial pose), take that on this frame; else coast while
        allowed, then search the room."""
        kept = self._state
        last = kept.track
        rejected = self._rejected
        assert rejected is not None  # ``_track_frame`` returns None only with its reason set
        found = self._relocalize(scan, fp, hinted_only=True)
        if found.pose is not None and not found.ambiguous and (
                self._by_odometry or found.matched_ratio >= self.options.search.sparse_min_matched):
            confirmed = self._confirm_relocalized(last, scan.stamp_ms)
            if confirmed is not None:
                return confirmed
            self._keep_velocity(last)
            found.reason = f"relocalized after a rejected fit: {rejected}"
            return found
        # A pose the search found but that matches too little to be taken is no evidence: the
        # track (and its count of unconfirmed frames) stays the one the frame was rejected from,
        # so the frame coasts on that track's prediction, not from the pose just refused.
        self._state = kept
        if self._may_coast(scan.stamp_ms):
            return self._coast(scan.stamp_ms, f"frame rejected: {rejected}")
        return self._relocalize(scan, fp)

    def _better_elsewhere(self, scan: Scan, fp: FilteredPoints, est: PoseEstimate) -> PoseEstimate:
        """A tracked fit that lost much of the last frame's match: the frame is searched, and a
        distinct pose matching clearly more of the points (``rival_margin``) replaces the fit
        (a kidnap whose fit slid into a look-alike basin nearby); otherwise the fit stands."""
        kept = self._state
        here = est.pose
        assert here is not None
        s = self.options.search

        def better(found: PoseEstimate) -> bool:
            # Another pose, or the same basin's optimum the fit did not reach: a prior that
            # disagrees with the scan (odometry that stopped while the vehicle drove) holds the
            # fit centimetres off, where it matches far less (12-50 cm, 63 % against 100 %).
            return found.pose is not None and not found.ambiguous \
                and found.matched_ratio > est.matched_ratio + s.rival_margin \
                and (math.hypot(found.pose.x - here.x, found.pose.y - here.y) > s.distinct_xy_m
                     or (self._by_odometry and self._apart(found, est)))

        found = self._relocalize(scan, fp, hinted_only=True)
        if not better(found):
            # The hint's refit starts where the tracking fit did and, unambiguous, ends the
            # search in the fit's own basin again (a kidnap along an aisle: the long walls
            # match, the end walls do not). So the fit's neighbourhood is searched at its
            # heading, whatever the refit says: first its candidates' plain fits, and only
            # if one of them is distinct and matches clearly more, the relocalization proper
            # (joint fits, ambiguity, the state's transition). Most frames that lost part of
            # their match lost it to people or pallets and stop after the plain fits.
            self._state = kept
            tr = self._track()
            area = SearchArea(box_around(tr.T_room_sensor, s.slide_search_m),
                              float(tr.T_room_sensor[2]), s.slide_search_halfwidth)
            if any(q.matched_ratio > est.matched_ratio + s.rival_margin
                   and self.room_search.distinct(q.pose, tr.T_room_sensor)
                   for q in self.room_search.quick_fits(fp, area, None)):
                found = self._relocalize(scan, fp, hinted_only=True, areas=[area])
        if better(found):
            # A better pose the odometry's prediction allows is this frame's tracking fit from
            # a better start; one it does not is the scan disagreeing with the wheels.
            confirmed = self._confirm_relocalized(kept.track, scan.stamp_ms)
            if confirmed is not None:
                return confirmed
            found.reason = (f"relocalized: the tracked fit matched {est.matched_ratio:.0%}, "
                            f"this pose {found.matched_ratio:.0%}")
            return found
        self._state = kept
        return est

    def _apart(self, a: PoseEstimate, b: PoseEstimate) -> bool:
        """Whether two estimates of one scan are statistically different poses (the difference
        of their reported poses beyond the odometry gate of their summed covariances)."""
        if a.pose is None or b.pose is None or a.covariance is None or b.covariance is None:
            return False
        d = _wrap(a.pose.as_array() - b.pose.as_array())
        return self._beyond_odometry_gate(d, a.covariance + b.covariance)

    def _beyond_odometry_gate(self, d: FloatArray, cov: FloatArray) -> bool:
        """Whether a pose difference ``d`` (3,) is beyond ``odometry_gate_chi2`` of ``cov``."""
        return _mahalanobis2(d, cov) > self.options.validation.odometry_gate_chi2

    def _confirm_relocalized(self, last: Track | None, stamp: int) -> PoseEstimate | None:
        """A same-frame relocalization that passes the tracking validation against the
        prediction (odometry only) is a tracking fit found from a better start: report it so."""
        fit, pred = self._reloc_fit, self._last_pred
        if fit is None or pred is None or last is None or not self._by_odometry:
            return None
        res, twist = fit
        jump = _wrap(res.pose - pred[0])
        pstd = position_std(pred[1])
        if self._validate(res, jump, pred[1], pstd, math.sqrt(float(pred[1][2, 2]))) is not None:
            return None
        # Held to the tracking fit's rule: a young track whose last frame was carried by the
        # prediction has no fitted frame behind this one, so this frame does not confirm it.
        return self._accept_fit(res, stamp, twist, young=not last.confirmed,
                                unconfirmed=not last.confirmed and last.doubtful)

    def _recheck_odometry(self, est: PoseEstimate) -> None:
        """While the prediction ignores the odometry, a frame the scan vouched for tells
        whether the odometry's increment agrees with the scan's motion again."""
        before, tr = self._track_before, self._state.track
        if est.status != "tracking" or before is None or tr is None or tr is before \
                or before.odom is None or self._odom is None:
            return
        p = self.options.prediction
        if not 0 < tr.stamp_ms - before.stamp_ms <= 1000.0 * p.max_odometry_dt:
            return
        pred, pcov = predict_from_odometry(before.T_room_sensor, before.cov, before.odom, self._odom,
                                           self._mount, p.motion_noise)
        agrees = not self._beyond_odometry_gate(_wrap(tr.T_room_sensor - pred), pcov + tr.cov)
        self._apply(OdometryChecked(agrees))

    def _keep_velocity(self, last: Track | None) -> None:
        """A pose found near the last one also tells the velocity: without it the next frame
        would be predicted at a standstill and miss again (fast robots, sparse logs)."""
        tr = self._state.track
        if last is None or tr is None or np.any(tr.twist_sensor != 0.0):
            return
        dt = (tr.stamp_ms - last.stamp_ms) / 1000.0
        if 0.0 < dt <= self.options.prediction.max_predict_dt:
            tw = twist_between(last.T_room_sensor, tr.T_room_sensor, dt)
            if math.hypot(float(tw[0]), float(tw[1])) <= self.options.prediction.max_velocity:
                self._state = dataclasses.replace(
                    self._state, track=dataclasses.replace(tr, twist_sensor=tw))

    def _may_coast(self, stamp: int) -> bool:
        """Whether an unconfirmed frame may still be carried by the prediction."""
        tr = self._state.track
        carries = tr is not None and self._odometry_trusted and self._odom is not None \
            and tr.odom is not None
        std = major_position_std(self._predict(stamp)[1]) if carries else math.inf
        return may_coast(self._state, self.options.integrity, carries, std)

    def _no_fit(self, stamp: int, reason: str) -> PoseEstimate:
        if self._state.track is not None:
            self._apply(Blind(reason))
            if self._may_coast(stamp):
                return self._coast(stamp, reason)
        out = self._apply(NotFound())
        assert out.status is not None
        return PoseEstimate(None, None, out.status, stamp_ms=stamp, reason=reason)

    def _coast(self, stamp: int, reason: str) -> PoseEstimate:
        pred, pcov, twist, dt = self._predict(stamp)
        tr = self._track()
        # After a gap the last fitted pose stays the anchor, so the next search widens.
        carried = (Track(pred, pcov, stamp, twist, tr.confirmed, tr.matched_share, self._odom, doubtful=True)
                   if dt <= self.options.prediction.max_predict_dt or self._by_odometry else None)
        out = self._apply(Coasted(carried))
        assert out.status is not None
        return PoseEstimate(self._vehicle(pred), pcov, out.status, quality=0.0, stamp_ms=stamp, reason=reason)

    # -- prediction -----------------------------------------------------------------------
    def _predict(self, stamp: int) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Predicted ``T_room_sensor`` (3,), its covariance (3, 3), the de-skew twist (3,) and
        dt (s) since the track's stamp."""
        tr = self._track()
        p = self.options.prediction
        dt = max(0.0, (stamp - tr.stamp_ms) / 1000.0)
        if self._odometry_trusted and self._odom is not None and tr.odom is not None \
                and dt <= p.max_odometry_dt:
            pred, cov = predict_from_odometry(tr.T_room_sensor, tr.cov, tr.odom, self._odom, self._mount,
                                              p.motion_noise)
            self._by_odometry = True
            twist = twist_between(tr.T_room_sensor, pred, dt) if 0.0 < dt <= p.max_twist_dt else np.zeros(3)
            return pred, cov, twist, dt
        twist = np.zeros(3) if dt > p.max_velocity_dt else tr.twist_sensor
        pred = advance(tr.T_room_sensor, twist, dt)
        # Unmodelled acceleration over dt grows the prediction's covariance, and so does what
        # is not known of the velocity (along a corridor: all of it).
        qa = (0.5 * p.accel_sigma * dt * dt) ** 2 + p.min_position_noise_m2
        qw = (0.5 * p.alpha_sigma * dt * dt) ** 2 + p.min_heading_noise_rad2
        cov = tr.cov.copy()
        cov[0, 0] += qa
        cov[1, 1] += qa
        cov[2, 2] += qw
        if dt <= p.max_velocity_dt:
            cov[:2, :2] += self._vel_var(tr) * (dt * dt)
        return pred, cov, twist, dt

    def _vel_var(self, tr: Track) -> FloatArray:
        """(2, 2) room-frame velocity variance ((m/s)²) of the track."""
        if tr.vel_var is not None:
            return tr.vel_var
        v = self.options.prediction.initial_speed_sigma
        return np.diag([v * v, v * v])

    def _update_vel_var(self, tr: Track, pcov: FloatArray, post: FloatArray, dt: float) -> FloatArray:
        """The velocity variance after a fit: known where the fit pinned the position (finite
        differences of two pinned poses), unchanged where the prior carried it."""
        p = self.options.prediction
        if not 0.0 < dt <= p.max_velocity_dt:
            return self._vel_var(tr)
        pinv = inv3(pcov)
        if pinv is None:
            return self._vel_var(tr)
        # Share of each direction the scan observed: 0 where the posterior is the prior.
        # keep = (post @ pinv)[:2, :2], gain = I - keep; the 2x2 products in plain floats (one
        # numpy call per 2x2 product cost more than the whole update).
        (a0, a1, a2), (b0, b1, b2), _ = post.tolist()
        (i00, i01, _), (i10, i11, _), (i20, i21, _) = pinv.tolist()
        keep = ((a0 * i00 + a1 * i10 + a2 * i20, a0 * i01 + a1 * i11 + a2 * i21),
                (b0 * i00 + b1 * i10 + b2 * i20, b0 * i01 + b1 * i11 + b2 * i21))
        gain = ((1.0 - keep[0][0], -keep[0][1]), (-keep[1][0], 1.0 - keep[1][1]))
        (c00, c01, _), (c10, c11, _), _ = tr.cov.tolist()
        dt2 = dt * dt
        measured = (((a0 + c00) / dt2, (a1 + c01) / dt2), ((b0 + c10) / dt2, (b1 + c11) / dt2))
        vv = self._vel_var(tr).tolist()
        acc = (p.accel_sigma * dt) ** 2
        k = _sandwich2(keep, (tuple(vv[0]), tuple(vv[1])))
        g = _sandwich2(gain, measured)
        o00, o11 = k[0][0] + g[0][0] + acc, k[1][1] + g[1][1] + acc
        o01 = 0.5 * ((k[0][1] + g[0][1]) + (k[1][0] + g[1][0]))
        return np.array([[o00, o01], [o01, o11]])

    # -- tracking -------------------------------------------------------------------------
    def _track_frame(self, scan: Scan, fp: FilteredPoints) -> PoseEstimate | None:
        """Fit the frame from the prediction; None when the fit is rejected (``_rejected``)."""
        tr = self._track()
        pred, pcov, twist, dt = self._predict(scan.stamp_ms)
        self._last_pred = (pred, pcov)
        if not self._by_odometry and (dt > self.options.prediction.max_predict_dt
                                      or scan.stamp_ms <= tr.stamp_ms):
            # A gap, or a source without a usable clock (stamps that do not advance: some
            # logs print them with five digits): the motion since the last pose is unknown.
            return self._track_sparse(scan, fp, dt if scan.stamp_ms > tr.stamp_ms else math.inf)
        pstd = position_std(pcov)
        pstd_th = math.sqrt(float(pcov[2, 2]))
        res, searched, rival = self._fit_from_prediction(fp, tr, pred, pcov, twist, dt)
        jump = _wrap(res.pose - pred)
        joint_twist: FloatArray | None = None
        t = self.options.tracking
        if self.options.sensor.deskew and scan.duration() > 0 and (
            not res.converged
            or math.hypot(jump[0], jump[1]) > t.surprise_xy
            or abs(jump[2]) > t.surprise_theta
        ):
            best = self._surprise_fit(fp, tr, pred, twist, dt)
            if best is not None and best[0].matched_ratio >= res.matched_ratio - t.joint_keep_share:
                res, joint_twist = best
                jump = _wrap(res.pose - pred)
        self._rejected = self._validate(res, jump, pcov, pstd, pstd_th)
        if self._rejected is not None:
            self._apply(Rejected(self._rejected))
            return None
        tw = joint_twist if joint_twist is not None else self._fitted_twist(tr, res, dt)
        vel_var = None if self._by_odometry else self._update_vel_var(tr, pcov, res.covariance, dt)
        # A young track whose last frame was carried by the prediction has no fitted frame
        # behind this one: it stays unconfirmed whatever this fit matches. So is a fit that a
        # search moved out of the prediction's basin right after a frame the scan did not
        # confirm, unless odometry vouches for the prediction: nothing fitted supports that
        # basin yet (a dropout, then a look-alike 0.2 m off in the drive benchmark).
        from_search = searched and tr.doubtful and not self._by_odometry
        if rival is not None and not self.room_search.distinct(rival, res.pose):
            rival = None  # the joint fit above moved the pose onto the rival's basin
        return self._accept_fit(res, scan.stamp_ms, tw, young=not tr.confirmed or from_search,
                                unconfirmed=(not tr.confirmed and tr.doubtful) or from_search,
                                vel_var=vel_var, rival=rival)

    def _fit_from_prediction(self, fp: FilteredPoints, tr: Track, pred: FloatArray, pcov: FloatArray,
                             twist: FloatArray, dt: float) -> tuple[gn.FitResult, bool, FloatArray | None]:
        """The tracking fit with the prediction as its prior, seeded by a search when the
        prediction is loose, its pose made consistent with the twist it implies; whether the
        search moved it to another basin than the prediction's; and a rival pose (3,) the
        search found that explains the scan as well (``_seeded_fit``), if any."""
        t = self.options.tracking
        pinv = inv3(pcov)
        prior = (pred, pinv if pinv is not None else safe_inverse(pcov, _PINV_EPS))
        pstd = position_std(pcov)
        pstd_th = math.sqrt(float(pcov[2, 2]))
        # The robust fit's basin is about its start scale: a loose prediction (odometry over
        # metres, a gap) starts wider, or the fit locks onto the nearest look-alike structure.
        scale = max(t.track_scale, min(t.max_track_scale_m, t.track_scale_sigmas * pstd))
        res = self._fit_deskewed(fp, pred, twist, scale, prior)
        searched = False
        rival: FloatArray | None = None
        if self.grids is not None and (pstd > t.seed_std_m or pstd_th > t.seed_std_rad):
            plain = res
            res, rival = self._seeded_fit(fp, pred, pcov, prior, res)
            searched = res is not plain
        # A fit without a finite covariance is rejected by ``_validate``: nothing to refine.
        if self.options.sensor.deskew and 0.0 < dt <= self.options.prediction.max_twist_dt \
                and res.motion_sensitivity is not None and math.isfinite(float(res.covariance.sum())):
            used = twist if self._moving(twist, fp) else np.zeros(3)
            res.pose, res.covariance = self._consistent_pose(res, tr, used, dt)
        return res, searched, rival

    def _fitted_twist(self, tr: Track, res: gn.FitResult, dt: float) -> FloatArray:
        """The body twist (3,) from the last pose to the fit, shrunk by its own noise."""
        if not 0 < dt <= self.options.prediction.max_twist_dt:
            return np.zeros(3)
        vx, vy, w = twist_between_floats(tr.T_room_sensor, res.pose, dt)
        if math.hypot(vx, vy) > self.options.prediction.max_velocity:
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
        return np.array([vx, vy, w])

    def _surprise_fit(self, fp: FilteredPoints, tr: Track, pred: FloatArray, twist: FloatArray,
                      dt: float) -> Fit | None:
        """The motion changed within the scan (start of a turn, braking): the predicted twist
        is wrong, so fit the pose and the twist jointly from the prediction."""
        t = self.options.tracking
        hyps = [(pred, twist)]
        if abs(twist[2]) > t.turn_hypothesis_rate:
            # ... or the turn has just ended: also try the motion without it. (Without a turn
            # this hypothesis would repeat the first one.)
            still = np.array([twist[0], twist[1], 0.0])
            hyps.append((advance(tr.T_room_sensor, still, dt), still))
        best = self._joint_fits(fp, hyps, None)
        if self.grids is not None and (best is None or best[0].matched_ratio < t.joint_retry_share * tr.matched_share):
            # Still worse than the last frame: a heading error of a few degrees is outside the
            # fit's basin, and a small correlative search around the prediction finds the basin
            # again.
            cands = correlative.search(
                self.grids, deskew(fp.xy, fp.times, twist), region=box_around(pred, t.surprise_radius),
                theta_center=float(pred[2]), theta_halfwidth=t.surprise_halfwidth,
                n_points=self.options.search.reloc_points, max_candidates=t.surprise_candidates,
            )
            best = self._joint_fits(fp, [(c.pose, twist) for c in cands], best)
        return best

    def _joint_fits(self, fp: FilteredPoints, hyps: list[tuple[FloatArray, FloatArray]],
                    best: Fit | None) -> Fit | None:
        """Joint pose+twist fits from each (pose (3,), twist (3,)) hypothesis; the best so far."""
        t = self.options.tracking
        for init, tw0 in hyps:
            jres, jtw, _ = gn.fit_with_twist(
                self.field, fp.xy, fp.times, init, tw0, self._fit_opt, t.joint_scale_m,
                twist_sigma=t.joint_twist_sigma, twist_prior=tw0, iterations=t.joint_iterations,
            )
            if best is None or jres.matched_ratio > best[0].matched_ratio + t.joint_better_share:
                best = (jres, jtw)
        return best

    def _fit_deskewed(self, fp: FilteredPoints, init: FloatArray, twist: FloatArray, scale: float,
                      prior: Prior | None) -> gn.FitResult:
        # Below 1 mm of motion over the scan (at 5 m) the points are fitted as measured: the
        # closed-form pose/twist consistency step, which models the de-skew to first order,
        # then accounts for the whole motion (the caller passes it a zero de-skew twist).
        on = self.options.sensor.deskew
        pts = deskew(fp.xy, fp.times, twist) if on and self._moving(twist, fp) else fp.xy
        return gn.fit(self.field, pts, init, self._fit_opt, scale_start=scale, ranges=fp.ranges,
                      prior=prior, times=fp.times if on else None)

    def _moving(self, twist: FloatArray, fp: FilteredPoints) -> bool:
        """Whether the scan moves by more than ``still_motion_m`` (at ``still_lever_m``)."""
        s = self.options.sensor
        vx, vy, w = twist.tolist()
        return bool((math.hypot(vx, vy) + s.still_lever_m * abs(w)) * float(fp.times[-1]) > s.still_motion_m)

    @staticmethod
    def _consistent_pose(
        res: gn.FitResult, tr: Track, twist: FloatArray, dt: float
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
        x0, y0, th0 = p0.tolist()
        c, s = math.cos(th0), math.sin(th0)
        fb = twist_between_floats(tr.T_room_sensor, p0, dt)
        tb = twist.tolist()
        # World-frame twist difference f(p0) - f0 (the rotation is the same for both).
        dvx, dvy = fb[0] - tb[0], fb[1] - tb[1]
        df = (c * dvx - s * dvy, s * dvx + c * dvy, fb[2] - tb[2])
        k = K.tolist()
        inv_dt = 1.0 / dt
        kd = [[v * inv_dt for v in row] for row in k]
        Ai = _inv3_rows([[kd[i][j] + (1.0 if i == j else 0.0) for j in range(3)] for i in range(3)])
        # One Newton step from p0: a second one left the benchmark errors unchanged.
        r = [-(k[i][0] * df[0] + k[i][1] * df[1] + k[i][2] * df[2]) for i in range(3)]
        a = Ai.tolist()
        p = np.array([x0 + (a[0][0] * r[0] + a[0][1] * r[1] + a[0][2] * r[2]),
                      y0 + (a[1][0] * r[0] + a[1][1] * r[1] + a[1][2] * r[2]),
                      th0 + (a[2][0] * r[0] + a[2][1] * r[1] + a[2][2] * r[2])])
        # p ≈ A⁻¹ (p0 + K p_prev / dt + const): first-order propagation of both covariances.
        Kd = np.array(kd)
        cov = Ai @ (res.covariance + Kd @ tr.cov @ Kd.T) @ Ai.T
        return p, 0.5 * (cov + cov.T)

    def _validate(self, res: gn.FitResult, jump: FloatArray, pcov: FloatArray, pstd: float,
                  pstd_th: float) -> str | None:
        """Why a tracking fit is not accepted (None: it is)."""
        v = self.options.validation
        if not math.isfinite(float(res.covariance.sum())):
            return "the fit has no finite covariance"
        # With odometry the fit is also held to the odometry's prediction (below), so a view
        # that is mostly unmapped (pallets, an open door) may still confirm the pose.
        floor = v.odometry_min_matched if self._by_odometry else v.min_matched
        if res.matched_ratio < floor:
            return f"only {res.matched_ratio:.0%} of the points lie on the room"
        jumped = math.hypot(jump[0], jump[1]) > max(v.max_jump_xy, v.jump_sigmas * pstd) or abs(
            jump[2]) > max(v.max_jump_theta, v.jump_sigmas * pstd_th)
        agrees = True
        if self._by_odometry:
            # Odometry knows where the vehicle can be: the fit must agree with its prediction.
            # A fit that jumped away from it disagrees too (odometry that runs off by more than
            # max_jump_xy a frame counts towards distrusting it like any other).
            agrees = not jumped and not self._beyond_odometry_gate(jump, pcov + res.covariance)
            self._odometry_verdict(agrees)
        if jumped:
            return "the fit jumped away from the prediction"
        if not agrees:
            return "the fit disagrees with the odometry"
        return None

    def _odometry_verdict(self, agrees: bool) -> None:
        """Count this frame's verdict on the odometry: one per frame, however many fits are
        checked (a same-frame relocalization checked after the tracking fit replaces its
        verdict)."""
        if self._odometry_before is None:
            self._odometry_before = self._state
        else:
            b = self._odometry_before
            self._state = dataclasses.replace(
                self._state, odometry_disagreements=b.odometry_disagreements,
                odometry_agreements=b.odometry_agreements, odometry_distrusted=b.odometry_distrusted)
        self._apply(OdometryChecked(agrees))

    def _seeded_fit(self, fp: FilteredPoints, pred: FloatArray, pcov: FloatArray, prior: Prior,
                    res: gn.FitResult) -> tuple[gn.FitResult, FloatArray | None]:
        """With a loose prediction, also fit from the best correlative matches within 3σ of it;
        the best fit, and a distinct pose that scores as well (a rival), if any.

        The fits all carry the prediction's prior; each is scored by its matched points less
        half its squared Mahalanobis distance from the prediction (a log-likelihood with one
        unit per matched point), so a look-alike 4σ away must explain ~8 more points to win.
        Two distinct basins within ``tie_points`` of each other are both what the prediction
        and the scan allow (an aisle whose few cross structures repeat every few decimetres):
        nothing in this frame tells them apart, so the frame must not vouch for either.
        """
        assert self.grids is not None
        t = self.options.tracking
        r = min(self.options.search.hint_radius, max(t.seed_min_radius_m, t.seed_sigmas * position_std(pcov)))
        hw = min(math.pi, max(t.seed_min_halfwidth, t.seed_sigmas * math.sqrt(float(pcov[2, 2]))))
        cands = correlative.search(
            self.grids, fp.xy, region=box_around(pred, r), theta_center=float(pred[2]), theta_halfwidth=hw,
            n_points=self.options.search.reloc_points, max_candidates=t.seed_candidates,
            keep=t.seed_keep,
            # Not scaled with the heading range as the gap search is: a loose heading after an
            # initial pose would triple every tracking frame's search until the track settles.
            max_blocks=self.options.grid.search_blocks,
            # Basins as close as the distinct-pose threshold are what this search is for (a
            # corridor's look-alikes 0.4 m apart); the global search's 0.5 m would merge them.
            separation=(self.options.search.distinct_xy_m, self.options.search.distinct_theta),
        )
        scored = [(self._seed_score(res, pred, pcov), res)]
        for c in cands:
            if math.hypot(*(c.pose[:2] - res.pose[:2])) < t.seed_same_m:
                continue
            f = gn.fit(self.field, fp.xy, c.pose, self._fit_opt, scale_start=t.seed_scale_m,
                       ranges=fp.ranges, prior=prior)
            scored.append((self._seed_score(f, pred, pcov), f))
        best_score, best = scored[0]
        for sc, f in scored[1:]:
            if sc > best_score:
                best_score, best = sc, f
        tol = self.room_search.tie_points(best.n_points)
        for sc, f in scored:
            if f is not best and sc >= best_score - tol and np.all(np.isfinite(f.covariance)) \
                    and self.room_search.distinct(f.pose, best.pose):
                return best, f.pose.copy()
        return best, None

    @staticmethod
    def _seed_score(f: gn.FitResult, pred: FloatArray, pcov: FloatArray) -> float:
        return f.n_matched - 0.5 * _mahalanobis2(_wrap(f.pose - pred), pcov)

    def _accept_fit(self, res: gn.FitResult, stamp: int, twist: FloatArray, young: bool = False,
                    unconfirmed: bool = False, vel_var: FloatArray | None = None,
                    rival: FloatArray | None = None, after_doubt: bool = False,
                    spread: tuple[FloatArray, ...] = ()) -> PoseEstimate:
        """A validated fit becomes the track; ``track_state`` decides what it is reported as.
        ``spread``: other minima (each (3,)) the scan fits as well, widening the covariance."""
        sc = self._sensor_cov(res)
        for other in spread:
            d = _wrap(other - res.pose)
            sc = sc + np.outer(d, d)
        out = self._apply(Fitted(res.pose, sc, stamp, twist, res.matched_ratio, major_position_std(sc),
                                 self._odom, young, unconfirmed, vel_var, rival, after_doubt))
        assert out.status is not None and out.state.track is not None
        cov = out.state.track.cov.copy() if rival is not None else sc.copy()
        est = self._estimate(res, stamp, out.status, cov=cov, reason=out.reason)
        if out.status == "coasting":
            est.quality = 0.0
        return est

    def _track_sparse(self, scan: Scan, fp: FilteredPoints, dt: float) -> PoseEstimate | None:
        """Frames far apart (sparse logs, dropped frames): search around the last pose.

        A constant-velocity guess is meaningless after seconds, so the area the vehicle can
        have reached (``search_speed`` x dt) is searched, and the candidate that fits best and
        lies nearest to the last pose is taken.
        """
        tr = self._track()
        s = self.options.search
        scored = self.room_search.sparse_fits(fp, tr, dt)
        best = scored[0][1] if scored else None
        # Without a motion prior a wrong place can fit a partly unmapped view: ask for more.
        if best is None or best.matched_ratio < max(self.options.validation.min_matched, s.sparse_min_matched):
            self._rejected = "no pose within reach explains the scan"
            self._apply(Rejected(self._rejected))
            return None
        near = self.room_search.near_basins(fp, best)
        rival = self.room_search.rival(best, [f for _, f in scored[1:]] + near)
        if rival is not None:
            return self._accept_fit(best, scan.stamp_ms, np.zeros(3), rival=rival.pose)
        # Minima of the same view a few decimetres apart: the pose is known only to their
        # spread, which the pinned rule of ``track_state`` then judges.
        spread = tuple(f.pose for f in near)
        if tr.doubtful:
            return self._accept_fit(best, scan.stamp_ms, np.zeros(3), young=True, after_doubt=True,
                                    spread=spread)
        return self._accept_fit(best, scan.stamp_ms, np.zeros(3), young=not tr.confirmed, spread=spread)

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
    def _relocalize(self, scan: Scan, fp: FilteredPoints, hinted_only: bool = False,
                    areas: list[SearchArea] | None = None) -> PoseEstimate:
        """Search the room for the scan's pose: near the prior and hints first, then everywhere.

        ``hinted_only``: the track's frame just failed; search only around the prediction and
        the hints (no global search) and leave the track untouched when nothing is found.
        ``areas``: searched instead of the hints' areas, every one even when a fit already
        decides.
        """
        assert self.grids is not None
        ini = self._state.initial
        # The operator's pose also constrains what the room cannot (a long aisle).
        prior = None if ini is None else (ini.T_room_sensor, np.diag(
            [ini.sigma_xy_m**-2, ini.sigma_xy_m**-2, ini.sigma_theta_rad**-2]))
        fits, searches = self._initial_pose_attempts(scan, fp, prior)
        hint_fits, hint_searches = self._hint_attempts(scan, fp, prior, hinted_only)
        fits += hint_fits
        searches += hint_searches if areas is None else areas
        if not hinted_only:
            searches.append(SearchArea())
        near = None if ini is None else ini.T_room_sensor
        # With odometry after a rejected fit the wheels' areas are always searched: a hint's
        # fit that matches enough would otherwise decide unsearched, and the hints are the
        # prediction that just failed and the pose before it.
        forced = areas is not None or (hinted_only and self._by_odometry)
        best = self.room_search.run(scan, fp, fits, searches, near, prior,
                                    min_areas=len(searches) if forced else 0)
        if hinted_only and not self._by_odometry and best is not None and not best[1] \
                and self._beyond_reach(scan, best[0][0].pose):
            # Nothing bounds the motion but the clock: a pose the vehicle cannot have driven to
            # since the last fit is a kidnap, and the hint radius says nothing about where a
            # kidnapped vehicle is. So the whole room competes; a look-alike place near the old
            # pose wins only if it is the best in the room, and is ambiguous if it ties.
            self.room_search.search_area(scan, fp, fits, SearchArea(), prior)
            best = self.room_search.pick(fits, fp.xy, scan, near)
        bound = self._wheel_bound() if hinted_only else None
        if best is not None and bound is not None:
            # The bound holds for the answer, not only for the search window: the box's corners
            # and the refinement reach past it (1.8 m off a 1.3 m bound on the orebro log).
            _, reach_m, halfwidth = bound
            ds = [_wrap(best[0][0].pose - c) for c in self._wheel_centres(bound)]
            if all(math.hypot(d[0], d[1]) > reach_m or abs(d[2]) > halfwidth for d in ds):
                best = None
        return self._relocalized(scan, best, hinted_only)

    def _beyond_reach(self, scan: Scan, T_room_sensor: FloatArray) -> bool:
        """Whether a pose (3,) lies farther from the prediction and the device's own pose than
        the vehicle can have moved since the track's last fit (``sparse_base_m`` +
        ``search_speed`` × dt)."""
        tr = self._state.track
        if tr is None:
            return False
        s = self.options.search
        dt = max(0.0, (scan.stamp_ms - tr.stamp_ms) / 1000.0)
        reach_m = s.sparse_base_m + s.search_speed * dt
        hints = [self._predict(scan.stamp_ms)[0]]
        if scan.device_pose is not None:
            dp = scan.device_pose
            hints.append(compose(np.array([dp.x, dp.y, dp.theta]), self._mount))
        return all(math.hypot(*(T_room_sensor[:2] - h[:2])) > reach_m for h in hints)

    def _wheel_bound(self) -> tuple[FloatArray, float, float] | None:
        """Where the wheels say the vehicle is after a rejected fit: the prediction (3,), the
        reach in m and the heading half-width in rad (None without odometry). A slip of a metre
        or five of the prediction's σ, not a teleport; a real kidnap is found by the full search
        once coasting runs out."""
        if not self._by_odometry or self._last_pred is None:
            return None
        s = self.options.search
        pred, pc = self._last_pred
        reach_m = min(s.hint_radius, max(s.odometry_kidnap_radius_m,
                                         s.odometry_kidnap_sigmas * position_std(pc)))
        # ... and the heading too: a wrong heading turns every later odometry step the wrong
        # way, and the next prediction then agrees with a wrong fit.
        halfwidth = min(math.pi, max(s.odometry_kidnap_halfwidth,
                                     s.odometry_kidnap_sigmas * math.sqrt(float(pc[2, 2]))))
        return pred, reach_m, halfwidth

    def _wheel_centres(self, bound: tuple[FloatArray, float, float]) -> list[FloatArray]:
        """Where a rejected fit's same-frame search looks with odometry (each (3,)): the
        prediction (``bound``'s centre, from ``_wheel_bound``), and the last fitted pose when
        the wheels moved the prediction off it (slip or glitch: the vehicle stayed).

        The last pose is a hint of its own, not only a point inside the prediction's box: a
        hint's fit that matches enough ends the search, so the prediction's fit alone would
        decide (a 1 m glitch: 62 % matched, 0.77 m off, then tracked there)."""
        # The track as the frame found it: once a tracking fit is accepted (and then checked
        # against a search) the state's track is that fit, next to the prediction.
        tr = self._track_before
        pred = bound[0]
        if tr is None or not self.room_search.distinct(pred, tr.T_room_sensor):
            return [pred]
        return [pred, tr.T_room_sensor]

    def _initial_pose_attempts(self, scan: Scan, fp: FilteredPoints,
                               prior: Prior | None) -> tuple[list[Fit], list[SearchArea]]:
        """A tight initial pose is fitted; every initial pose is searched within 3σ."""
        ini = self._state.initial
        if ini is None:
            return [], []
        s = self.options.search
        p, sxy, sth = ini.T_room_sensor, ini.sigma_xy_m, ini.sigma_theta_rad
        fits = []
        if sxy <= s.prior_fit_xy_m and sth <= s.prior_fit_theta:
            fits.append(self.room_search.refine(scan, fp, p, max(s.prior_fit_min_scale_m, s.prior_sigmas * sxy), prior))
        r = min(max(s.prior_sigmas * sxy, s.prior_min_radius_m), s.hint_radius)
        area = SearchArea(box_around(p, r), float(p[2]), min(math.pi, max(s.prior_sigmas * sth, s.prior_min_halfwidth)))
        return fits, [area]

    def _hint_attempts(self, scan: Scan, fp: FilteredPoints, prior: Prior | None,
                       hinted_only: bool) -> tuple[list[Fit], list[SearchArea]]:
        """The device's reflector pose and the track's (or last known) pose, fitted and searched
        around (±``hint_radius``; with odometry after a rejected fit, where the wheels reach)."""
        hints: list[FloatArray] = []
        if scan.device_pose is not None:
            dp = scan.device_pose
            hints.append(compose(np.array([dp.x, dp.y, dp.theta]), self._mount))
        tr = self._state.track
        if tr is not None:
            hints.append(self._predict(scan.stamp_ms)[0] if hinted_only else tr.T_room_sensor)
        elif self._state.last_known is not None:
            hints.append(self._state.last_known)
        s = self.options.search
        bound = self._wheel_bound() if hinted_only else None
        if bound is None:
            fits = [self.room_search.refine(scan, fp, h, s.hint_scale_m, prior) for h in hints]
            return fits, [SearchArea(box_around(h, s.hint_radius), 0.0, math.pi) for h in hints]
        # A scan that fits only far away (a self-similar place seen from a mostly unmapped
        # spot) coasts on the odometry instead. Where the wheels say, and where the vehicle
        # stood: wheels that spin or an odometry glitch move the prediction while the vehicle
        # stays, and the scan, not the wheels, decides (a 1 m glitch otherwise ended 0.36 m
        # off, tracked, between the two).
        centres = hints + self._wheel_centres(bound)[1:]  # the prediction is a hint already
        fits = [self.room_search.refine(scan, fp, h, s.hint_scale_m, prior) for h in centres]
        return fits, [SearchArea(box_around(h, bound[1]), float(h[2]), bound[2]) for h in centres]

    def _relocalized(self, scan: Scan, best: tuple[Fit, bool] | None, hinted_only: bool) -> PoseEstimate:
        """The search's outcome as an estimate and a transition of the track state."""
        stamp = scan.stamp_ms
        if best is None or (hinted_only and best[1]):
            if hinted_only:
                # Nothing decided: the caller coasts or searches the whole room. Both callers
                # read only that there is no pose (an ambiguity found here is not reported).
                return PoseEstimate(None, None, status_without_pose(self._state, self.options.integrity),
                                    stamp_ms=stamp)
            out = self._apply(NotFound())
            assert out.status is not None
            return PoseEstimate(None, None, out.status, stamp_ms=stamp,
                                reason="no pose in the room explains the scan")
        (res, twist), ambiguous = best
        self._reloc_fit = (res, twist)
        if ambiguous:
            # Without odometry the old track, whose frames already failed, would let the next
            # scan's fit near it pass for a continued track; with odometry it is evidence.
            out = self._apply(Ambiguous(drop_track=not self._by_odometry))
            assert out.status is not None
            return self._estimate(res, stamp, out.status, ambiguous=True,
                                  reason="ambiguous: the room's symmetry is not broken by the scan")
        out = self._apply(Relocalized(Track(res.pose.copy(), self._sensor_cov(res), stamp, twist, False,
                                            res.matched_ratio, self._odom)))
        assert out.status is not None
        return self._estimate(res, stamp, out.status, reason="global relocalization")
