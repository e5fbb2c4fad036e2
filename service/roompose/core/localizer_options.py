"""Options of the default localizer, grouped by the step they tune.

Every number the localizer decides with is a field here, with its unit and why it has the value
it has. ``LocalizerOptions.from_mapping`` builds the options from flat keyword names
(``min_matched=0.5``, what ``make_localizer(room, "default", **options)`` passes) or from group
blocks (``{"validation": {"min_matched": 0.5}}``, a settings file's ``localizer:`` block); every
field name is unique across the groups, so a flat name says which group it belongs to.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from roompose.core.motion import MotionNoise
from roompose.errors import ConfigError


@dataclass(frozen=True, slots=True)
class SensorOptions:
    """The sensor and its scan."""

    sigma_range: float = 0.012
    """m: range noise of one return (NAV-350 data sheet); weights the fit's residuals."""
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """(x m, y m, θ rad): ``T_vehicle_sensor``, the sensor's pose in the vehicle frame."""
    deskew: bool = True
    """Map each beam to the scan's stamp with the twist during the scan (off: fit as measured)."""
    min_returns: int = 20
    """Returns left after the prefilter below which a frame is not fitted (too few to pin 3 DOF
    robustly against clutter)."""
    still_motion_m: float = 1e-3
    """m of motion over the scan below which the points are fitted as measured (the closed-form
    pose/twist step then accounts for the motion to first order)."""
    still_lever_m: float = 5.0
    """m: range at which a turn's motion is counted for ``still_motion_m``."""


@dataclass(frozen=True, slots=True)
class FieldOptions:
    """The room's field and the score grids of the correlative search."""

    field_res: float = 0.01
    """m: finest nearest-feature grid (coarsened for big rooms to ≤ 3 M cells)."""
    reflector_radius: float = 0.0
    """m: > 0 models reflector landmarks as posts of this radius (off: no gain measured)."""
    big_room_m2: float = 2000.0
    """m²: rooms larger than this repeat themselves (rack aisles) and get the big search."""
    search_range_m: float = 30.0
    """m: returns used by the global search in ordinary rooms."""
    big_search_range_m: float = 70.0
    """m: ... in big rooms, where cross aisles and outer walls tell the rows apart."""
    search_blocks: int = 3_000
    """Branch-and-bound blocks per level of a search in an ordinary room or a small region."""
    search_blocks_halfwidth: float = math.pi / 3
    """rad: the search after a gap, over a wider heading range than ± this, gets proportionally
    more blocks, so each heading keeps its share (with 3 000 blocks over ±180° after a gap, the
    true pose of a real scan, 95 % of its points matched, was pruned for an 85 % look-alike)."""
    big_search_blocks: int = 30_000
    """... of a search over a big room (15/20 unhinted warehouse hits instead of 7/20)."""
    search_candidates: int = 4
    """Candidates a global search returns in an ordinary room."""
    big_search_candidates: int = 16
    """... in a big room."""
    small_region_m2: float = 1000.0
    """m²: a searched region up to this area is searched with ``search_blocks``."""


@dataclass(frozen=True, slots=True)
class PredictionOptions:
    """The motion prediction between frames (constant velocity, or odometry)."""

    accel_sigma: float = 2.0
    """m/s² of unmodelled acceleration (grows the prediction's covariance)."""
    alpha_sigma: float = 6.0
    """rad/s² of unmodelled angular acceleration."""
    min_position_noise_m2: float = 1e-8
    """m²: floor of the position noise added per prediction (keeps the prior invertible)."""
    min_heading_noise_rad2: float = 1e-10
    """rad²: floor of the heading noise added per prediction."""
    initial_speed_sigma: float = 1.0
    """m/s: velocity std of a fresh track without odometry (it may be moving)."""
    max_velocity: float = 4.0
    """m/s: faster implied motion is a glitch, not a velocity to predict with."""
    max_twist_dt: float = 0.5
    """s: frames further apart give no twist (for de-skew or pose/twist consistency): the
    motion over a longer interval says little about the motion during one scan."""
    max_velocity_dt: float = 1.0
    """s: beyond this the constant-velocity model predicts a standstill and the velocity
    variance stops growing the prediction (its extrapolation is meaningless)."""
    max_predict_dt: float = 0.6
    """s: frames further apart (without odometry) are searched, not predicted."""
    motion_noise: MotionNoise = field(default_factory=MotionNoise)
    """Odometry noise model (AMCL α₁–α₅, ``core.motion``)."""
    max_odometry_dt: float = math.inf
    """s: odometry bridges gaps up to this long. By default any gap: the odometry is cumulative
    and its noise grows with the distance driven, so after a long stop the prediction is only as
    loose as the motion says (a real log's 87 s gap otherwise fell back to a 10 m search box and a
    look-alike pose)."""


@dataclass(frozen=True, slots=True)
class TrackingOptions:
    """The tracking fit from a prediction, and what to do when it surprises."""

    track_scale: float = 0.08
    """m: Tukey start scale of the tracking fit."""
    track_scale_sigmas: float = 2.5
    """The fit's basin is about its start scale: a loose prediction starts this many σ wide."""
    max_track_scale_m: float = 0.5
    """m: cap of that widened start scale."""
    model_sigma_xy: float = 0.00018
    """m: covariance floor for unmodelled error per frame (beam footprint, the room drawing;
    a room that states a larger ``accuracy`` floors it with that)."""
    model_sigma_theta: float = 0.00003
    """rad: ... in heading."""
    seed_std_m: float = 0.04
    """m: a prediction looser than this also seeds the fit from a correlative search."""
    seed_std_rad: float = math.radians(4.0)
    """rad: ... in heading."""
    seed_sigmas: float = 3.0
    """The seeding search covers this many σ of the prediction."""
    seed_min_radius_m: float = 0.1
    """m: smallest seeding search radius."""
    seed_min_halfwidth: float = math.radians(2.0)
    """rad: smallest seeding search half-width in heading."""
    seed_candidates: int = 3
    """Correlative candidates the seeding search fits."""
    seed_keep: float = 0.85
    """The seeding search keeps blocks scoring this × its best (as after a gap): in a corridor
    the right basin can score 10 % below a look-alike on the coarse grid and win the fit."""
    seed_same_m: float = 0.02
    """m: a seed this close to the prediction's fit would repeat it: skipped."""
    seed_scale_m: float = 0.1
    """m: Tukey start scale of a fit from a seed (the search's cells are a few cm)."""
    surprise_xy: float = 0.025
    """m: a fit this far from the prediction re-estimates the twist (a turn starts or ends)."""
    surprise_theta: float = math.radians(0.6)
    """rad: ... in heading."""
    turn_hypothesis_rate: float = 0.1
    """rad/s: while turning faster, a surprise also tries the motion without the turn."""
    joint_scale_m: float = 0.3
    """m: Tukey start scale of the joint pose+twist fit after a surprise."""
    joint_twist_sigma: tuple[float, float] = (2.0, 2.0)
    """(m/s, rad/s): prior std of the twist in the joint fit (a turn may start or stop)."""
    joint_iterations: int = 24
    """Passes of the joint fit on its subsample."""
    joint_better_share: float = 0.002
    """A later joint hypothesis replaces an earlier one when it matches this share more."""
    joint_retry_share: float = 0.97
    """A joint fit matching less than this × the last frame's share is outside the basin: a
    small correlative search around the prediction finds it again."""
    joint_keep_share: float = 0.01
    """The joint fit is kept unless it matches this share less than the plain fit."""
    surprise_radius: float = 0.3
    """m searched around the prediction after a surprise."""
    surprise_halfwidth: float = math.radians(15.0)
    """rad: heading half-width of that search."""
    surprise_candidates: int = 2
    """Candidates of that search fitted jointly."""


@dataclass(frozen=True, slots=True)
class ValidationOptions:
    """When a tracking fit is accepted (docs/localizer.md, "Statuses and pose integrity")."""

    min_matched: float = 0.45
    """Share of points on walls for a tracked frame."""
    odometry_min_matched: float = 0.45
    """Share of points on walls for a fit the odometry agrees with. Lower it only for sites
    with much unmapped clutter: with a map that dropped far walls, 0.3 tracked edmonton's 95.9 %
    instead of 77.6 %, but 2 of its 170 scans were then reported tracking 0.30 m off."""
    max_jump_xy: float = 0.5
    """m a fit may move away from the prediction."""
    max_jump_theta: float = math.radians(15.0)
    """rad a fit may turn away from the prediction."""
    jump_sigmas: float = 3.0
    """... or this many σ of a loose prediction, whichever is larger."""
    odometry_gate_chi2: float = 30.0
    """χ²(3) at 1 − 10⁻⁶: the fit against the odometry's prediction."""


@dataclass(frozen=True, slots=True)
class IntegrityRules:
    """The status rules of ``core.track_state``: what a frame may be reported as."""

    bad_frames: int = 2
    """Unconfirmed frames in a row coasted (without odometry) before relocalizing."""
    lost_after: int = 4
    """Failed relocalizations in a row before reporting ``lost``."""
    reloc_min_matched: float = 0.55
    """Share of points on walls for accepting a search result, and for the first fitted frame
    after it to confirm it (a prediction from a relocalized pose agrees with the next scan by
    construction in self-similar places)."""
    max_tracking_std_m: float = 0.1
    """m: a fitted pose whose position std along its weakest axis exceeds this is not vouched
    for (``coasting``): the scan left that direction to the prediction (a corridor)."""
    odometry_distrust_frames: int = 8
    """Frames in a row the scan contradicts the odometry before the prediction ignores it (1 s
    at 8 Hz: longer than a wheel slips), and frames in a row it must agree again to be used."""
    odometry_coast_frames: int = 8
    """Unconfirmed frames carried by odometry before relocalizing ..."""
    max_coast_std_m: float = 0.3
    """m: ... while the predicted position std stays below this."""


@dataclass(frozen=True, slots=True)
class SearchOptions:
    """Relocalization: searches around hints and over the whole room, ambiguity, rivals."""

    hint_radius: float = 10.0
    """m searched around the last pose / a device hint first."""
    reloc_points: int = 100
    """Points of the scan a correlative search scores."""
    ambiguity_points: int = 6
    """Twin solutions closer than this many matched points (or ``ambiguity_margin`` of the
    points) are ambiguous: in an exactly symmetric room the twins differ by noise only (a few
    points), while a marker or a corner seen by one of them and not the other moves a dozen
    or more."""
    ambiguity_margin: float = 0.004
    """Share of the points; see ``ambiguity_points``."""
    distinct_xy_m: float = 0.3
    """m: solutions further apart than this (or ``distinct_theta``) are distinct poses."""
    distinct_theta: float = math.radians(5.0)
    """rad: see ``distinct_xy_m``."""
    prior_tie_ratio: float = 0.5
    """The prior breaks a tie when the nearest twin is nearer than this × the next one."""
    prior_tie_m_per_rad: float = 2.0
    """m counted per rad of heading difference from the prior when breaking a tie."""
    reflector_match_m: float = 0.25
    """m: a device reflector this close to a room landmark matches it (tie breaker)."""
    prior_fit_xy_m: float = 0.05
    """m: an initial pose this tight (and ``prior_fit_theta``) is fitted before searching."""
    prior_fit_theta: float = math.radians(3.0)
    """rad: see ``prior_fit_xy_m``."""
    prior_fit_min_scale_m: float = 0.08
    """m: smallest Tukey start scale of that fit (else 3 σ of the initial pose)."""
    prior_sigmas: float = 3.0
    """The search around an initial pose covers this many σ ..."""
    prior_min_radius_m: float = 0.3
    """m: ... at least this far ..."""
    prior_min_halfwidth: float = 0.1
    """rad: ... and at least this wide in heading."""
    hint_scale_m: float = 0.3
    """m: Tukey start scale of a fit from a hint or a search candidate."""
    refine_scale_m: float = 0.1
    """m: Tukey start scale of the joint fit of a ranked candidate."""
    refine_best: int = 3
    """Candidates per search (ranked by a plain fit) refined jointly with the twist."""
    twist_chi2: float = 25.0
    """χ²(3): a search result keeps the twist it fitted only above this (a standing vehicle's
    twist is noise; one scan pins the twist to a few cm/s)."""
    sparse_min_matched: float = 0.6
    """Share of points on walls needed without a motion prior (after a gap, on a same-frame
    relocalization without odometry): a wrong place can fit a partly unmapped view."""
    search_speed: float = 0.6
    """m/s assumed when searching after a gap."""
    search_turn_rate: float = 0.6
    """rad/s assumed when searching after a gap."""
    sparse_base_m: float = 0.3
    """m of reach after a gap on top of ``search_speed`` × dt."""
    sparse_base_rad: float = 0.3
    """rad of heading reach after a gap on top of ``search_turn_rate`` × dt."""
    sparse_anchor_sigmas: float = 3.0
    """After a doubtful frame the reach also grows by this many σ of the last pose."""
    sparse_points: int = 250
    """Points scored by the search after a gap (at least ``reloc_points``)."""
    sparse_keep: float = 0.85
    """Blocks below this × the best score are pruned after a gap (wider than the global 0.92:
    near-ties must be seen to be compared)."""
    sparse_candidates: int = 10
    """Candidates of the search after a gap."""
    sparse_slack_m: float = 0.5
    """m a fit from a candidate may leave the searched reach."""
    sparse_tie_per_m: float = 0.005
    """Matched share a candidate loses per m from the last pose (near-ties go to the nearer)."""
    sparse_tie_per_rad: float = 0.01
    """Matched share a candidate loses per rad from the last heading."""
    rival_margin: float = 0.05
    """A seeded tracking fit is unique only when no distinct basin the prediction allows
    matches within this share of the points."""
    sparse_rival_margin: float = 0.08
    """Without a motion prior (after a gap, a source without a clock) a pose is unique only
    when no other pose within reach matches within this share of the points. Wider than a
    seeded fit's ``rival_margin``: nothing else weighs in, and the search's candidates need not
    include the true pose's basin (docs/realdata.md: with 5 % two of orebro's scans were
    reported ``tracking`` 4.8 m off, a corridor look-alike and a flipped one matching 5-7 % more
    points than the true pose)."""
    near_basin_probe_m: float = 0.15
    """m: after a gap the best fit is refitted from this far both ways along its position
    covariance's weakest axis; a refit that settles elsewhere within ``distinct_xy_m`` and matches
    within ``sparse_rival_margin`` of the points is a second minimum of the same view (a
    corridor's repeating fronts), and the spread between them goes into the covariance."""
    near_basin_min_m: float = 0.1
    """m: such a refit is another minimum only this far from the best (the tracking rule's
    ``max_tracking_std_m``): closer, it is the same minimum's flat bottom (a map drawn with
    poses that disagree by centimetres leaves refits 1-9 cm apart, most of them unconverged),
    which the covariance floor already states."""
    odometry_kidnap_radius_m: float = 1.0
    """m: with odometry, same-frame relocalization reaches this far (or 5 σ of the prediction)."""
    odometry_kidnap_sigmas: float = 5.0
    """σ of the odometry's prediction the same-frame relocalization reaches."""
    odometry_kidnap_halfwidth: float = math.radians(15.0)
    """rad: smallest heading half-width of that search."""
    matched_drop_ratio: float = 0.95
    """Without odometry, a tracked fit matching less than this × the last frame's matched share
    is checked against a search of the same frame (a kidnap whose fit slid into a look-alike
    basin nearby); people and clutter also cut the share, so the fit stands unless the search
    finds a distinct pose matching ``rival_margin`` more."""
    slide_search_m: float = 2.0
    """m around the tracked fit that check searches when the hint's refit lands back in the
    fit's own basin (the refit starts where the fit did): a kidnap along an aisle, whose fit
    keeps the long walls and drops the end walls."""
    slide_search_halfwidth: float = math.radians(10.0)
    """rad either side of the fit's heading that search covers: a slide keeps the heading the
    walls give, and a narrow window keeps it to a fraction of a full search's cost."""


_GROUPS: dict[str, type[Any]] = {
    "sensor": SensorOptions,
    "grid": FieldOptions,
    "prediction": PredictionOptions,
    "tracking": TrackingOptions,
    "validation": ValidationOptions,
    "integrity": IntegrityRules,
    "search": SearchOptions,
}


@dataclass(frozen=True, slots=True)
class LocalizerOptions:
    """All options of the default localizer (each group one step of the pipeline)."""

    sensor: SensorOptions = field(default_factory=SensorOptions)
    grid: FieldOptions = field(default_factory=FieldOptions)
    prediction: PredictionOptions = field(default_factory=PredictionOptions)
    tracking: TrackingOptions = field(default_factory=TrackingOptions)
    validation: ValidationOptions = field(default_factory=ValidationOptions)
    integrity: IntegrityRules = field(default_factory=IntegrityRules)
    search: SearchOptions = field(default_factory=SearchOptions)

    @staticmethod
    def flat_names() -> dict[str, str]:
        """Every option's flat name → the group holding it."""
        return {f.name: group for group, cls in _GROUPS.items() for f in dataclasses.fields(cls)}

    @classmethod
    def from_mapping(cls, options: Mapping[str, Any] | None = None, /, **flat: Any) -> LocalizerOptions:
        """Options from flat names and/or group blocks; unknown names raise ``ConfigError``."""
        where = cls.flat_names()
        per_group: dict[str, dict[str, Any]] = {g: {} for g in _GROUPS}
        for key, value in {**(options or {}), **flat}.items():
            if key in _GROUPS and isinstance(value, Mapping):
                for name, v in value.items():
                    if where.get(name) != key:
                        raise ConfigError(f"unknown localizer option {key}.{name}")
                    per_group[key][name] = v
            elif key in where:
                per_group[where[key]][key] = value
            else:
                raise ConfigError(f"unknown localizer option {key!r}")
        # The conversions too: an unknown motion-noise key or a mount that is not three numbers
        # is a configuration error with its reason, not a bare TypeError at start-up.
        try:
            pred = per_group["prediction"]
            if isinstance(pred.get("motion_noise"), Mapping):
                pred["motion_noise"] = MotionNoise(**pred["motion_noise"])
            sensor = per_group["sensor"]
            if "mount" in sensor:
                sensor["mount"] = tuple(float(v) for v in sensor["mount"])
            tracking = per_group["tracking"]
            if "joint_twist_sigma" in tracking:
                tracking["joint_twist_sigma"] = tuple(
                    float(v) for v in tracking["joint_twist_sigma"]
                )
            return cls(**{g: _GROUPS[g](**kw) for g, kw in per_group.items()})
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"bad localizer options: {exc}") from exc
