"""The default localizer's track state and its status rules, as one pure transition function.

``transition(state, event, rules) -> Transition`` is every rule of docs/localizer.md
("Statuses and pose integrity") in one place: the localizer computes what a frame established
(a fit, a rejection, a search result, ...) and this module alone decides what the frame is
reported as and what the tracker remembers. A frame's evidence arrives as one or more events,
in the order the localizer established them (a rejected fit, then a search on the same frame);
the last transition's status is the frame's.

The rules:

- ``tracking`` needs a validated fit (``Fitted``) whose weakest position std is at most
  ``max_tracking_std_m``; a wider fit is ``coasting`` (a corridor's unobserved direction).
- A relocalized pose (``Relocalized``) is ``relocalizing`` (``initializing`` before the first
  pose) and starts a young track: the next fitted frame confirms it only if it matches at least
  ``reloc_min_matched`` and the frame before it was fitted, not coasted; else ``coasting``.
- An unconfirmed frame (``Rejected``, ``Blind``) is ``coasting`` while ``may_coast`` holds:
  fewer than ``bad_frames`` in a row, or, carried by odometry, fewer than
  ``odometry_coast_frames`` while the predicted position std is at most ``max_coast_std_m``.
- A frame with no pose is ``lost`` after ``lost_after`` failed relocalizations in a row, else
  ``relocalizing`` (``initializing`` before the first pose).

Arrays in the state are never written after construction; a new state is built instead.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from roompose.core.localizer_options import IntegrityRules
from roompose.core.types import FloatArray, Pose2D, PoseStatus


def _zeros3() -> FloatArray:
    return np.zeros(3)


@dataclass(frozen=True, slots=True)
class Track:
    """The pose the tracker follows (the sensor's, at ``stamp_ms``)."""

    T_room_sensor: FloatArray
    """(3,) x m, y m, θ rad: the sensor's pose in the room frame."""
    cov: FloatArray
    """(3, 3) covariance of ``T_room_sensor`` (m², rad²)."""
    stamp_ms: int
    twist_sensor: FloatArray = field(default_factory=_zeros3)
    """(3,) vx m/s, vy m/s, ω rad/s in the sensor frame: the constant-velocity model."""
    confirmed: bool = False
    """A fitted frame has followed the relocalization that started the track."""
    matched_share: float = 1.0
    """Matched share of the last fitted frame."""
    odom: Pose2D | None = None
    """The vehicle's cumulative odometry pose at ``stamp_ms``."""
    rivals: tuple[FloatArray, ...] = ()
    """Other poses (3,) that explained the last scan as well."""
    doubtful: bool = False
    """Carried by prediction, or a twin was as good: the pose may be wrong."""
    vel_var: FloatArray | None = None
    """(2, 2) room-frame velocity variance ((m/s)²) of the constant-velocity model: large for a
    fresh track, small along directions the scans observe, growing along those they do not."""


@dataclass(frozen=True, slots=True)
class InitialPose:
    """An operator's or controller's pose to start from."""

    T_room_sensor: FloatArray
    """(3,) the sensor's pose in the room frame."""
    sigma_xy_m: float
    sigma_theta_rad: float


@dataclass(frozen=True, slots=True)
class TrackState:
    """Everything the localizer remembers between frames."""

    track: Track | None = None
    initial: InitialPose | None = None
    unconfirmed_frames: int = 0
    """Frames in a row the scan did not confirm (rejected fits, too few returns)."""
    failed_searches: int = 0
    """Relocalizations in a row that found nothing."""
    localized_once: bool = False
    """A pose has been found since the last reset: later searches are ``relocalizing``."""
    last_known: FloatArray | None = None
    """(3,) the last fitted or relocalized sensor pose: a search hint after a loss."""
    odometry_disagreements: int = 0
    """Frames in a row whose fit the odometry contradicted."""
    odometry_agreements: int = 0
    """Frames in a row whose fit the odometry agreed with."""
    odometry_distrusted: bool = False
    """The odometry contradicted the scan for ``odometry_distrust_frames`` frames in a row: the
    prediction ignores it until it agrees as long again."""


# -- events: what one frame established --------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Fitted:
    """A tracking fit passed validation (or a search result near the track did)."""

    T_room_sensor: FloatArray
    cov: FloatArray
    """(3, 3) the fit's covariance with the model floor."""
    stamp_ms: int
    twist_sensor: FloatArray
    matched_share: float
    weakest_std_m: float
    """Position std along the covariance's weakest axis."""
    odom: Pose2D | None = None
    young: bool = False
    """The track starts from a relocalization this fit is the first to follow."""
    unconfirmed: bool = False
    """... and the frame before this one was coasted, not fitted."""
    vel_var: FloatArray | None = None
    rival: FloatArray | None = None
    """(3,) another pose within reach that explains the scan as well (no motion prior)."""
    after_doubt: bool = False
    """Found by a search from a doubtful pose: vouched for once the next frame confirms it."""


@dataclass(frozen=True, slots=True)
class Rejected:
    """The tracking fit failed validation (or no pose within reach explained the scan)."""

    reason: str


@dataclass(frozen=True, slots=True)
class Blind:
    """The frame cannot be fitted at all (too few returns)."""

    reason: str


@dataclass(frozen=True, slots=True)
class Coasted:
    """The frame is carried by the prediction; ``track`` is the predicted one (None: after a
    gap the last fitted pose stays the anchor, so the next search widens)."""

    track: Track | None


@dataclass(frozen=True, slots=True)
class Relocalized:
    """A search found one unambiguous pose."""

    track: Track


@dataclass(frozen=True, slots=True)
class Ambiguous:
    """A search found twins it cannot tell apart: reported, no track started (``drop_track``:
    the old track, whose frames already failed, is no evidence any more and is given up; its
    pose stays ``last_known``)."""

    drop_track: bool = False


@dataclass(frozen=True, slots=True)
class NotFound:
    """A search of the room found nothing (``drop_track``: the track is given up)."""

    drop_track: bool = True


@dataclass(frozen=True, slots=True)
class NoRoom:
    """The room has no walls or points: nothing can ever be found."""


@dataclass(frozen=True, slots=True)
class OdometryChecked:
    """The fit was held to the odometry's prediction: ``agrees`` with it or not."""

    agrees: bool


Event = (Fitted | Rejected | Blind | Coasted | Relocalized | Ambiguous | NotFound | NoRoom
         | OdometryChecked)


@dataclass(frozen=True, slots=True)
class Transition:
    state: TrackState
    status: PoseStatus | None
    """None: the event does not decide the frame's status (a rejection, an odometry check)."""
    reason: str | None = None


# -- rules ---------------------------------------------------------------------------------------
def status_without_pose(state: TrackState, rules: IntegrityRules) -> PoseStatus:
    """The status of a frame that has no pose to report."""
    if state.failed_searches >= rules.lost_after:
        return "lost"
    return searching_status(state)


def searching_status(state: TrackState) -> PoseStatus:
    """A search's status: ``initializing`` until a first pose was found."""
    return "relocalizing" if state.localized_once else "initializing"


def may_coast(state: TrackState, rules: IntegrityRules, odometry_carries: bool,
              predicted_std_m: float) -> bool:
    """Whether an unconfirmed frame may still be carried by the prediction.

    ``odometry_carries``: this frame and the track both have odometry; ``predicted_std_m``: the
    prediction's position std along its weakest axis (read only when odometry carries).
    """
    if state.track is None:
        return False
    if state.unconfirmed_frames < rules.bad_frames:
        return True
    if not odometry_carries:
        return False
    return state.unconfirmed_frames < rules.odometry_coast_frames and predicted_std_m <= rules.max_coast_std_m


def transition(state: TrackState, event: Event, rules: IntegrityRules) -> Transition:
    """The next state, and the status the event gives the frame."""
    if isinstance(event, Fitted):
        return _fitted(state, event, rules)
    if isinstance(event, Rejected | Blind):
        return Transition(dataclasses.replace(state, unconfirmed_frames=state.unconfirmed_frames + 1),
                          None, event.reason)
    if isinstance(event, Coasted):
        nxt = state if event.track is None else dataclasses.replace(state, track=event.track)
        return Transition(nxt, "coasting")
    if isinstance(event, Relocalized):
        return Transition(_relocalized(state, event.track), searching_status(state))
    if isinstance(event, Ambiguous):
        nxt = dataclasses.replace(state, track=None) if event.drop_track else state
        return Transition(nxt, searching_status(state))
    if isinstance(event, NotFound):
        nxt = dataclasses.replace(state, failed_searches=state.failed_searches + 1,
                                  track=None if event.drop_track else state.track)
        return Transition(nxt, status_without_pose(nxt, rules))
    if isinstance(event, NoRoom):
        return Transition(dataclasses.replace(state, failed_searches=state.failed_searches + 1), "lost")
    return Transition(_odometry_checked(state, event.agrees, rules), None)


def _odometry_checked(state: TrackState, agrees: bool, rules: IntegrityRules) -> TrackState:
    """One frame's verdict on the odometry. When wheels and scan part ways for long (a stuck
    encoder, a wrong mount, wheels that spin) the scan wins: the prediction stops using the
    odometry, and takes it back once it has agreed with the scan as long again."""
    ok, bad = (state.odometry_agreements + 1, 0) if agrees else (0, state.odometry_disagreements + 1)
    n = rules.odometry_distrust_frames
    distrusted = bad >= n if not state.odometry_distrusted else ok < n
    return dataclasses.replace(state, odometry_disagreements=bad, odometry_agreements=ok,
                               odometry_distrusted=distrusted)


def _relocalized(state: TrackState, track: Track) -> TrackState:
    return dataclasses.replace(state, track=track, initial=None, unconfirmed_frames=0,
                               failed_searches=0, localized_once=True,
                               last_known=track.T_room_sensor.copy())


def _fitted(state: TrackState, ev: Fitted, rules: IntegrityRules) -> Transition:
    status: PoseStatus
    reason: str | None = None
    # A prediction from a relocalized pose agrees with the next scan by construction in
    # self-similar places: the young track is held to the relocalization's bar again.
    young_unconfirmed = ev.young and (ev.unconfirmed or ev.matched_share < rules.reloc_min_matched)
    pinned = ev.weakest_std_m <= rules.max_tracking_std_m
    confirmed = not young_unconfirmed
    if young_unconfirmed:
        status = "coasting"
        reason = "the relocalized pose is not confirmed: " + (
            "the last frame was not fitted" if ev.unconfirmed
            else f"the scan matches {ev.matched_share:.0%}")
    elif not pinned:
        # Fitted, but the scan pinned only some directions (a corridor, one wall): the position
        # along the rest is the prediction's, so the frame is not vouched for.
        status = "coasting"
        reason = f"the scan leaves the position uncertain to {ev.weakest_std_m:.2f} m along its weakest axis"
    elif ev.after_doubt:
        status, reason, confirmed = "relocalizing", "found again after an unconfirmed frame", False
    else:
        status = "tracking"
    cov, doubtful = ev.cov, False
    rivals: tuple[FloatArray, ...] = ()
    if ev.rival is not None:
        # Another pose within reach explains the scan as well: nothing tells them apart without
        # a motion prior, so the nearer one is kept, the spread between them goes into the
        # covariance, and the frame is not vouched for.
        spread = ev.rival - ev.T_room_sensor
        spread[2] = math.remainder(float(spread[2]), 2 * math.pi)
        cov = cov + np.outer(spread, spread)
        rivals, doubtful = (ev.rival.copy(),), True
        status = "coasting"
        reason = (f"another pose {math.hypot(spread[0], spread[1]):.2f} m away explains "
                  "the scan as well")
    track = Track(ev.T_room_sensor.copy(), cov, ev.stamp_ms, ev.twist_sensor, confirmed,
                  ev.matched_share, ev.odom, rivals, doubtful, ev.vel_var)
    nxt = TrackState(
        track, state.initial,
        0 if not young_unconfirmed and pinned else state.unconfirmed_frames,
        0, state.localized_once or not young_unconfirmed, ev.T_room_sensor.copy(),
        state.odometry_disagreements, state.odometry_agreements, state.odometry_distrusted)
    return Transition(nxt, status, reason)
