"""The default localizer: convergence, consistency, kidnapping, lost, degeneracy, ambiguity."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2
from tests.helpers.localize import box_hall, inside_poses, lshape, make_scan, paper_hall

from roompose.core.align import gn
from roompose.core.localizer import Localizer
from roompose.core.methods import make_localizer
from roompose.core.room import MapAccuracy, Room, parse_room
from roompose.core.types import Scan
from roompose.sim import StaticTrajectory, builtin_room, random_static_poses, simulate_frames


@pytest.fixture(scope="module")
def paper() -> Room:
    return builtin_room("paper")


@pytest.fixture(scope="module")
def paper_loc(paper: Room) -> Localizer:
    return Localizer(paper)


def _err(est_pose: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return (float(np.hypot(*(est_pose[:2] - truth[:2]))),
            abs(math.remainder(float(est_pose[2] - truth[2]), 2 * math.pi)))


def test_default_method_is_this_localizer(paper: Room) -> None:
    assert isinstance(make_localizer(paper, "default", field_res=0.05), Localizer)


@pytest.mark.parametrize("offset", [(0.5, -0.5, 20.0), (-0.5, 0.5, -20.0), (0.5, 0.5, 20.0)])
def test_converges_from_half_a_metre_and_twenty_degrees(
    paper: Room, paper_loc: Localizer, offset: tuple[float, float, float]
) -> None:
    poses = random_static_poses(paper, 3, clearance=1.0, seed=31)
    frames = simulate_frames(paper, StaticTrajectory(poses, frames_per_pose=2), seed=3)
    for k in range(0, len(frames), 2):
        t = frames[k].truth_start
        paper_loc.reset()
        paper_loc.set_initial_pose(t.x + offset[0], t.y + offset[1], t.theta + math.radians(offset[2]),
                                   sigma_xy=0.5, sigma_theta=math.radians(20))
        for fr in frames[k : k + 2]:
            est = paper_loc.update(fr.scan)
            assert est.pose is not None, est.reason
            dxy, dth = _err(est.pose.as_array(), fr.truth_start.as_array())
            assert dxy < 0.003 and dth < math.radians(0.05)
        assert est.status == "tracking"


def test_covariance_is_consistent_over_200_frames(paper: Room, paper_loc: Localizer) -> None:
    # 200 independent poses, two frames each; the second (tracked) frame is scored.
    poses = random_static_poses(paper, 200, clearance=1.0, seed=41)
    frames = simulate_frames(paper, StaticTrajectory(poses, frames_per_pose=2), seed=9)
    nees = []
    for fr in frames:
        t = fr.truth_start
        if fr.index % 2 == 0:
            paper_loc.reset()
            paper_loc.set_initial_pose(t.x + 0.02, t.y - 0.02, t.theta + 0.01, 0.05, 0.02)
        est = paper_loc.update(fr.scan)
        if fr.index % 2 == 1:
            assert est.status == "tracking" and est.pose is not None and est.covariance is not None
            d = est.pose.as_array() - t.as_array()
            d[2] = math.remainder(d[2], 2 * math.pi)
            nees.append(float(d @ np.linalg.solve(est.covariance, d)))
    lo, hi = chi2.ppf([0.005, 0.995], 3 * len(nees)) / len(nees)
    assert lo <= np.mean(nees) <= hi, (np.mean(nees), lo, hi)


def test_kidnapped_vehicle_is_detected_and_recovered(paper: Room, paper_loc: Localizer) -> None:
    a = np.array([-2.0, 1.0, 0.3])
    b = np.array([3.0, -2.0, 2.5])
    frames = simulate_frames(paper, StaticTrajectory(np.array([a, b]), frames_per_pose=6), seed=4)
    paper_loc.reset()
    statuses, errors = [], []
    for fr in frames:
        est = paper_loc.update(fr.scan)
        statuses.append(est.status)
        errors.append(_err(est.pose.as_array(), fr.truth_start.as_array())[0] if est.pose else np.inf)
    assert statuses[1:6] == ["tracking"] * 5 and max(errors[:6]) < 0.003
    # The jump is neither tracked nor held: the first frame at b does not fit the prediction but
    # fits the room 5.8 m away, so it is relocalized on that very frame. It is `relocalizing`,
    # not `tracking`: a relocalized pose is vouched for once the next frame tracks from it.
    assert statuses[6] == "relocalizing" and errors[6] < 0.003
    assert statuses[7:] == ["tracking"] * 5 and max(errors[7:]) < 0.003
    assert not any(s == "tracking" and e > 0.05 for s, e in zip(statuses, errors, strict=True))


def test_lost_when_the_scan_matches_nothing_in_the_room(paper: Room) -> None:
    small = parse_room({"format": "roompose.room/1", "name": "closet",
                        "walls": [[[0, 0], [1.5, 0], [1.5, 1.0], [0, 1.0]]]})
    loc = Localizer(small)
    frames = simulate_frames(paper, StaticTrajectory(np.array([[0.5, 0.5, 0.0]]), frames_per_pose=6),
                             seed=2)
    statuses = [loc.update(fr.scan).status for fr in frames]
    assert statuses[0] == "initializing"
    assert statuses[-1] == "lost"
    est = Localizer(Room(name="empty")).update(frames[0].scan)
    assert est.status == "lost" and est.pose is None and est.reason


def test_bad_frames_never_raise(paper_loc: Localizer) -> None:
    paper_loc.reset()
    empty = Scan(ranges=np.full(1440, np.nan), angle_start=0.0, angle_step=2 * math.pi / 1440,
                 stamp_ms=0)
    est = paper_loc.update(empty)
    assert est.pose is None and est.status in ("initializing", "lost") and est.reason


def test_corridor_flags_degeneracy_along_its_axis() -> None:
    # Two long parallel walls and nothing at the ends within reach.
    room = parse_room({"format": "roompose.room/1", "name": "aisle",
                       "walls": [{"polyline": [[-60, -1.5], [60, -1.5]]},
                                 {"polyline": [[-60, 1.5], [60, 1.5]]}]})
    loc = Localizer(room, field_res=0.05)
    rng = np.random.default_rng(8)
    loc.set_initial_pose(0.0, 0.2, 0.1, 0.05, 0.02)
    pose = np.array([0.0, 0.2, 0.1])
    for k in range(3):
        scan = make_scan(room, pose, rng, stamp_ms=125 * k)
        r = scan.ranges.copy()
        r[r > 25.0] = np.nan
        est = loc.update(Scan(r, scan.angle_start, scan.angle_step, scan.stamp_ms, scan.time_increment))
        assert est.pose is not None and est.degenerate
        axis = est.extras["degenerate_axis_rad"]
        assert abs(math.sin(axis)) < 0.05  # along x
        assert abs(est.pose.y - pose[1]) < 0.005


def test_symmetric_room_is_ambiguous_and_marker_breaks_it() -> None:
    rng = np.random.default_rng(12)
    for marker, expect in [(False, True), (True, False)]:
        room = paper_hall(marker=marker)
        loc = Localizer(room, field_res=0.02)
        amb = []
        for pose in inside_poses(room, 4, rng, clearance=1.5):
            loc.reset()
            est = loc.update(make_scan(room, pose, rng))
            amb.append(est.ambiguous)
            if not expect:
                assert est.pose is not None and _err(est.pose.as_array(), pose)[0] < 0.003
        assert all(a == expect for a in amb)


def test_deskew_removes_the_motion_error() -> None:
    room = lshape()
    rng = np.random.default_rng(13)
    twist = np.array([1.5, 0.0, math.radians(60.0)])
    errs: dict[bool, list[float]] = {True: [], False: []}
    tracked: dict[bool, int] = {True: 0, False: 0}
    for deskew in (True, False):
        loc = Localizer(room, field_res=0.02, deskew=deskew)
        pose = np.array([3.0, 2.5, 0.0])
        loc.set_initial_pose(float(pose[0]), float(pose[1]), float(pose[2]), 0.02, 0.01)
        for k in range(12):
            est = loc.update(make_scan(room, pose, rng, twist=twist, stamp_ms=125 * k))
            if k >= 3:
                tracked[deskew] += est.status == "tracking"
                if est.pose is not None:
                    errs[deskew].append(_err(est.pose.as_array(), pose)[0])
            # Constant body twist: integrate exactly over one period.
            th = twist[2] * 0.125
            a, b = math.sin(th) / twist[2], (1 - math.cos(th)) / twist[2]
            c, s = math.cos(pose[2]), math.sin(pose[2])
            dx, dy = a * twist[0], b * twist[0]
            pose = np.array([pose[0] + c * dx - s * dy, pose[1] + s * dx + c * dy, pose[2] + th])
    assert tracked[True] == 9 and np.mean(errs[True]) < 0.003
    # Without de-skew the scan taken while turning at 60°/s is bent: its best fit sits about
    # 0.13 m off with half the points matched, a bias no covariance of the fit can show (hence
    # de-skew is on by default).
    assert np.mean(errs[False]) > 5 * np.mean(errs[True])


@pytest.mark.parametrize("fov_deg, beams", [(270.0, 1081), (180.0, 361)])
def test_other_scan_geometries(fov_deg: float, beams: int) -> None:
    room = lshape()
    loc = Localizer(room, field_res=0.02)
    rng = np.random.default_rng(21)
    pose = np.array([3.0, 2.5, 0.7])
    est = None
    for k in range(3):
        scan = make_scan(room, pose, rng, beams=beams, fov=math.radians(fov_deg), stamp_ms=125 * k)
        est = loc.update(scan)
    assert est is not None and est.pose is not None and est.status == "tracking"
    dxy, dth = _err(est.pose.as_array(), pose)
    assert dxy < 0.003 and dth < math.radians(0.1)


def test_a_coasted_frame_is_never_vouched_for(paper: Room, paper_loc: Localizer) -> None:
    """Planted bug this catches (issue 18): a frame carried by the prediction reported as
    ``tracking``, or with quality 1.0 - a pose its scan did not confirm, labelled good. A frame
    with almost no returns (someone standing at the sensor) coasts: status ``coasting``, quality
    0, the reason, the previous pose, and a covariance no tighter than the last fit's."""
    a = np.array([-2.0, 1.0, 0.3])
    frames = simulate_frames(paper, StaticTrajectory(np.array([a]), frames_per_pose=4), seed=6)
    paper_loc.reset()
    paper_loc.set_initial_pose(float(a[0]), float(a[1]), float(a[2]), 0.05, 0.02)
    last = None
    for fr in frames[:3]:
        last = paper_loc.update(fr.scan)
    assert last is not None and last.status == "tracking" and last.covariance is not None
    blind = frames[3].scan
    ranges = np.full(blind.n, np.nan)
    ranges[:10] = blind.ranges[:10]  # 10 returns: too few to fit
    est = paper_loc.update(Scan(ranges=ranges, angle_start=blind.angle_start,
                                angle_step=blind.angle_step, stamp_ms=blind.stamp_ms))
    assert est.status == "coasting" and est.quality == 0.0 and est.reason
    assert est.pose is not None and est.covariance is not None
    assert math.hypot(est.pose.x - a[0], est.pose.y - a[1]) < 0.003
    assert np.trace(est.covariance) > np.trace(last.covariance)
    assert np.all(np.linalg.eigvalsh(est.covariance - last.covariance) >= -1e-15)


# The racks hold a look-alike aisle a few metres from several test poses: a kidnap there must be
# searched over the whole room, not settled near the old pose.
@pytest.mark.parametrize("scene", ["paper", "pillars", "racks"])
def test_a_new_location_every_few_frames_is_found_on_its_first_frame(scene: str) -> None:
    """Static hold-out data with a new location every 4 frames (issue 11): the first frame at
    each location is relocalized on that frame, and no frame is reported ``tracking`` more than
    5 cm off. Measured on paper: 8 of 8 first frames within 1 cm, 0 wrong."""
    room = builtin_room(scene)
    poses = random_static_poses(room, 8, seed=11)
    frames = simulate_frames(room, StaticTrajectory(poses, frames_per_pose=4), seed=12)
    loc = Localizer(room)
    first_found, wrong = 0, 0
    for fr in frames:
        est = loc.update(fr.scan)
        t = fr.truth_start
        err = math.hypot(est.pose.x - t.x, est.pose.y - t.y) if est.pose is not None else math.inf
        if fr.index % 4 == 0:
            first_found += err < 0.01 and est.status in ("initializing", "relocalizing")
        wrong += est.status == "tracking" and err > 0.05
    assert first_found == 8
    assert wrong == 0


def test_with_odometry_a_same_frame_relocalization_stays_inside_the_wheel_bound(paper: Room) -> None:
    """The wheels say the vehicle stood still; the scan comes from 1.3 m away diagonally (a
    slip the wheels cannot have missed, or a look-alike view). The same-frame search reaches
    max(1 m, 5σ) of the prediction, and so must its answer: the frame coasts on the odometry
    instead of relocalizing at the far pose (the search box's corner reaches 1.41 m)."""
    from roompose.core.types import Pose2D

    a = np.array([-2.0, 1.0, 0.3])
    b = a + np.array([0.92, 0.92, 0.0])
    frames = simulate_frames(paper, StaticTrajectory(np.array([a, b]), frames_per_pose=4), seed=5)
    loc = Localizer(paper)
    loc.set_initial_pose(float(a[0]), float(a[1]), float(a[2]), 0.05, 0.05)
    still = Pose2D(0.0, 0.0, 0.0)
    out = [loc.update(fr.scan, odom=still) for fr in frames]
    assert [e.status for e in out[1:4]] == ["tracking"] * 3
    first_at_b = out[4]
    assert first_at_b.status != "tracking"
    if first_at_b.pose is not None:
        d = math.hypot(first_at_b.pose.x - a[0], first_at_b.pose.y - a[1])
        assert d <= 1.0 + 1e-6, (first_at_b.status, d)


def test_an_odometry_glitch_while_standing_still_is_overruled_by_the_scan() -> None:
    """The vehicle stands; its odometry jumps 1 m forward in one frame (a glitch, or wheels
    spinning on the spot). The scan still fits where the vehicle stood, so that is where the
    frame ends: never ``tracking`` anywhere else. Before, the same-frame search looked only
    around the prediction, took a pose between the two (0.64 m off, 62 % matched) and tracked
    it 0.36 m off from the next frame on."""
    from roompose.core.types import Pose2D

    room = lshape()
    truth = np.array([7.64354, 2.42808, -2.88415])
    rng = np.random.default_rng(0)
    loc = Localizer(room, field_res=0.05)
    loc.set_initial_pose(float(truth[0]), float(truth[1]), float(truth[2]), 0.05, 0.03)
    out = []
    for k in range(10):
        odo = Pose2D(1.0 if k >= 5 else 0.0, 0.0, 0.0)
        out.append(loc.update(make_scan(room, truth, rng, stamp_ms=125 * k), odom=odo))
    errors = [_err(e.pose.as_array(), truth)[0] if e.pose is not None else math.inf for e in out]
    assert [e.status for e in out[1:5]] == ["tracking"] * 4
    assert out[5].status != "tracking"  # the scan disagrees with the wheels: not confirmed yet
    assert all(e.status == "tracking" for e in out[7:]), [e.status for e in out]
    assert all(err < 0.01 for err, e in zip(errors, out, strict=True) if e.status == "tracking"), errors
    assert errors[5] < 0.01, (out[5].status, errors[5])


@pytest.mark.parametrize("seed", [0, 17, 23])
def test_a_sideways_odometry_glitch_accepted_by_the_fit_is_caught_by_the_drop_check(seed: int) -> None:
    """The vehicle stands in the box hall; its odometry jumps 1 m sideways. With these scans'
    noise the tracking fit stays at the prediction (46-51 % matched where the frame before
    matched all) and passes the odometry's gate, so the matched-share drop check searches the
    frame. It must search where the vehicle stood, the track as the frame found it: before,
    it took the accepted fit for the last pose, found nothing better and the frames were
    ``tracking`` 1.0 m off (3 of 30 noise seeds; these three)."""
    from roompose.core.types import Pose2D

    room = box_hall()
    truth = np.array([8.69332, 2.54897, 2.97306])
    rng = np.random.default_rng(seed)
    loc = Localizer(room, field_res=0.05)
    loc.set_initial_pose(float(truth[0]), float(truth[1]), float(truth[2]), 0.05, 0.03)
    out = [loc.update(make_scan(room, truth, rng, stamp_ms=125 * k), odom=Pose2D(0.0, 1.0 if k >= 5 else 0.0, 0.0))
           for k in range(8)]
    errors = [_err(e.pose.as_array(), truth)[0] if e.pose is not None else math.inf for e in out]
    assert [e.status for e in out[1:5]] == ["tracking"] * 4
    assert out[5].status == "relocalizing" and errors[5] < 0.01, (out[5].status, errors[5], out[5].reason)
    assert [e.status for e in out[6:]] == ["tracking"] * 2 and max(errors[6:]) < 0.01, errors


def test_odometry_that_stops_while_the_vehicle_drives_is_never_tracked_off() -> None:
    """The vehicle drives at 1 m/s; from frame 5 its odometry reports it standing (a stuck
    encoder). The odometry's tight prediction holds the fit where the vehicle was, 12-50 cm
    behind, matching 63 % of the points where the frame before matched all: before, those
    frames were ``tracking`` (a search of the frame found the true pose, but within 0.3 m of
    the fit it did not count as another pose). Now the better pose replaces the fit, and as it
    disagrees with the odometry the frame is ``relocalizing``, on the true pose."""
    from roompose.core.types import Pose2D

    room = lshape()
    start = np.array([2.0, 1.2, 0.0])
    rng = np.random.default_rng(1)
    loc = Localizer(room, field_res=0.05)
    loc.set_initial_pose(float(start[0]), float(start[1]), float(start[2]), 0.05, 0.03)
    out, truths = [], []
    for k in range(12):
        truth = start + np.array([0.125 * k, 0.0, 0.0])
        odo = Pose2D(0.125 * min(k, 4), 0.0, 0.0)
        scan = make_scan(room, truth, rng, twist=np.array([1.0, 0.0, 0.0]), stamp_ms=125 * k)
        out.append(loc.update(scan, odom=odo))
        truths.append(truth)
    errors = [_err(e.pose.as_array(), t)[0] if e.pose is not None else math.inf
              for e, t in zip(out, truths, strict=True)]
    assert [e.status for e in out[1:5]] == ["tracking"] * 4
    assert all(err < 0.02 for err, e in zip(errors, out, strict=True) if e.status == "tracking"), \
        [(e.status, round(err, 3)) for e, err in zip(out, errors, strict=True)]
    assert all(e.status != "tracking" for e in out[5:])  # the wheels and the scan disagree
    assert max(errors[5:]) < 0.02, errors


@pytest.mark.parametrize("faulty_step_m", [0.0, 0.75], ids=["stuck", "runaway"])
def test_an_encoder_stuck_for_long_is_overruled_and_trusted_again_once_it_agrees(
        faulty_step_m: float) -> None:
    """The vehicle drives at 1 m/s along the L-shaped room's long arm; from frame 5 to frame 24
    its odometry reports it standing (a stuck encoder) or six times its travel (a wheel that
    spins: 0.62 m a frame off, so every fit "jumped away" from the prediction), then counts
    right again. After ``odometry_distrust_frames`` (8) frames in a row that the scan
    contradicts, the prediction ignores the odometry and the frames are ``tracking`` on the scan
    alone, on the truth; after 8 agreeing frames it is used again. Before, every frame of the
    faulty stretch was ``relocalizing``, however long it lasted (the scan's pose, never
    vouched for), and the fits that jumped away were not counted as disagreements at all."""
    from roompose.core.types import Pose2D

    room = lshape()
    start = np.array([1.0, 3.5, 0.0])
    rng = np.random.default_rng(4)
    loc = Localizer(room, field_res=0.05)
    loc.set_initial_pose(float(start[0]), float(start[1]), float(start[2]), 0.05, 0.03)
    n = loc.options.integrity.odometry_distrust_frames
    assert n == 8
    out, errors, odo_x = [], [], 0.0
    for k in range(44):
        truth = start + np.array([0.125 * k, 0.0, 0.0])
        if k > 0:
            odo_x += faulty_step_m if 5 <= k < 25 else 0.125
        scan = make_scan(room, truth, rng, twist=np.array([1.0, 0.0, 0.0]), stamp_ms=125 * k)
        est = loc.update(scan, odom=Pose2D(odo_x, 0.0, 0.0))
        out.append(est)
        errors.append(_err(est.pose.as_array(), truth)[0] if est.pose is not None else math.inf)
    status = [e.status for e in out]
    ignored = [bool(e.extras.get("odometry_distrusted")) for e in out]
    assert status[1:5] == ["tracking"] * 4 and not any(ignored[:5])
    assert "tracking" not in status[5:5 + n]  # scan and wheels disagree: not vouched for
    assert status[5 + n:] == ["tracking"] * (44 - 5 - n), status
    assert ignored[5 + n:25 + n] == [True] * 20, ignored  # 8 agreeing frames from frame 25
    assert not any(ignored[25 + n:]) and all(e.extras.get("odometry") == 1.0 for e in out[25 + n:])
    assert "odometry ignored" in str(out[5 + n].reason)
    assert max(errors[1:]) < 0.02, [round(e, 3) for e in errors]


def test_a_room_that_states_its_accuracy_floors_the_covariance(paper: Room) -> None:
    """A map is no better than the poses it was drawn with: with ``accuracy`` 2 cm / 0.003 rad
    every tracked frame's position σ is at least 2 cm (and its heading σ 0.003 rad), while the
    same room without it reports the fit's own millimetres. Bug it catches: the room's stated
    accuracy ignored, so the covariance claims more than the map can give (on the real logs
    5 % of the errors fell inside the 95 % ellipse)."""
    poses = random_static_poses(paper, 2, clearance=1.0, seed=51)
    frames = simulate_frames(paper, StaticTrajectory(poses, frames_per_pose=3), seed=5)
    for room, floor_xy in ((paper, 0.0), (replace(paper, accuracy=MapAccuracy(0.02, 0.003)), 0.02)):
        loc = Localizer(room, field_res=0.05)
        stds = []
        for k in range(0, len(frames), 3):
            t = frames[k].truth_start
            loc.reset()
            loc.set_initial_pose(t.x, t.y, t.theta, sigma_xy=0.05, sigma_theta=0.02)
            for fr in frames[k : k + 3]:
                est = loc.update(fr.scan)
            assert est.status == "tracking" and est.covariance is not None
            assert _err(est.pose.as_array(), fr.truth_start.as_array())[0] < 0.003  # the pose itself
            stds.append(np.sqrt(np.diag(est.covariance)))
        s = np.array(stds)
        if floor_xy:
            assert np.all(s[:, :2] >= 0.02 * 0.999) and np.all(s[:, 2] >= 0.003 * 0.999)
        else:
            assert np.all(s[:, :2] < 0.005)


def _fit_at(pose: tuple[float, float, float], n_matched: int, n_points: int = 100) -> gn.FitResult:
    z = np.zeros((3, 3))
    return gn.FitResult(np.array(pose), np.eye(3) * 1e-6, z, z, n_matched / n_points, n_points, n_matched,
                        0.01, 5, True, np.zeros(n_points, dtype=bool))


def test_without_a_motion_prior_a_near_tie_is_a_rival() -> None:
    """The search after a gap (or without a clock) has only the scan to go by: a distinct pose
    matching within 8 % of the points (``sparse_rival_margin``) is a rival, so the frame is not
    vouched for. Bug it catches: the seeded fit's 5 % applied there, which let a corridor
    look-alike matching 7 % more than the true pose be reported ``tracking`` 4.8 m off on a
    real log; and a margin so wide that any second pose counts."""
    search = Localizer(lshape(), field_res=0.05).room_search
    best = _fit_at((1.0, 1.0, 0.0), 93)
    assert search.rival(best, [_fit_at((3.0, 1.0, 0.0), 86)]) is not None  # 7 points of 100
    assert search.rival(best, [_fit_at((3.0, 1.0, 0.0), 84)]) is None  # 9 points
    assert search.rival(best, [_fit_at((1.1, 1.0, 0.0), 92)]) is None  # the same pose twice
