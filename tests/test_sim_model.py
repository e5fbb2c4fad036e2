"""The NAV-350 measurement model: mixed pixels, motion during a scan, noise, reflectors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose.core.room import parse_room
from roompose.sim import (
    BUILTIN_SCENES,
    HIT_PERSON,
    HIT_REFLECTOR,
    HIT_WALL,
    REFLECTOR_RADIUS,
    SensorModel,
    StaticTrajectory,
    TwistTrajectory,
    builtin_room,
    random_static_poses,
    simulate_frames,
)

EXACT = SensorModel(range_sigma=0.0, quantize=False)


def _room(walls: list, landmarks: list | None = None) -> object:
    return parse_room({"format": "roompose.room/1", "name": "t", "walls": walls,
                       "landmarks": landmarks or []})


HALL = [[-10.0, -6.0], [10.0, -6.0], [10.0, 6.0], [-10.0, 6.0]]
PILLAR = [[3.0, -0.5], [4.0, -0.5], [4.0, 0.5], [3.0, 0.5]]


def _one(room: object, pose: tuple[float, float, float], model: SensorModel, seed: int = 0):
    return simulate_frames(room, StaticTrajectory(np.array([pose])), 1, seed=seed, model=model)[0]


def test_static_ranges_match_the_analytic_box() -> None:
    room = _room([HALL])
    pose = (1.0, -2.0, 0.3)
    f = _one(room, pose, EXACT)
    a = pose[2] + f.scan.angles()
    c, s = np.cos(a), np.sin(a)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (10 - pose[0]) / c, (-10 - pose[0]) / c)
        ty = np.where(s > 0, (6 - pose[1]) / s, (-6 - pose[1]) / s)
    expect = np.minimum(np.abs(tx), np.abs(ty))
    # Footprint blending on a continuous surface stays within a millimetre of the centre ray.
    np.testing.assert_allclose(f.scan.ranges, expect, atol=1e-3)
    np.testing.assert_allclose(f.true_ranges, expect, atol=1e-9)
    assert np.all(f.hit_kind == HIT_WALL)
    assert not f.mixed.any()  # grazing walls and corners are no depth jumps


def test_mixed_pixels_only_at_depth_jumps() -> None:
    room = _room([HALL, PILLAR])
    f = _one(room, (0.0, 0.0, 0.0), EXACT)
    true = f.true_ranges
    jump = np.abs(np.diff(true, append=true[:1])) > 0.3  # between beam i and i+1
    jump_beams = np.flatnonzero(jump)
    assert len(jump_beams) == 2  # the two silhouette edges of the pillar
    dev = np.abs(f.scan.ranges - true)
    bad = np.flatnonzero(dev > 0.005)
    assert len(bad) > 0
    # Every deviating beam lies within the beam cone of an edge (a few beams at 3 m).
    near_edge = np.min(np.abs(bad[:, None] - jump_beams[None, :]), axis=1)
    assert near_edge.max() <= 3
    # Mixed pixels: at each edge, ranges strictly between the pillar face and the wall behind.
    def between(ranges: np.ndarray) -> list[np.ndarray]:
        out = []
        for j in jump_beams:
            near, far = sorted((true[j], true[(j + 1) % len(true)]))
            win = np.arange(j - 3, j + 5) % len(true)
            out.append(win[(ranges[win] > near + 0.05) & (ranges[win] < far - 0.05)])
        return out

    mixed_at_edges = between(f.scan.ranges)
    assert all(len(m) >= 1 for m in mixed_at_edges)
    assert all(f.mixed[m].all() for m in mixed_at_edges)
    # First-echo mode never invents a range between the surfaces.
    g = _one(room, (0.0, 0.0, 0.0), SensorModel(range_sigma=0.0, quantize=False, mixed_pixels=False))
    assert all(len(m) == 0 for m in between(g.scan.ranges))
    # Without a footprint there is no blending at all.
    h = _one(room, (0.0, 0.0, 0.0), SensorModel(range_sigma=0.0, quantize=False, footprint=False))
    np.testing.assert_allclose(h.scan.ranges, true, atol=1e-12)


def test_each_beam_is_cast_from_the_pose_at_its_own_time() -> None:
    room = _room([[[-50.0, -50.0], [8.0, -50.0], [8.0, 50.0], [-50.0, 50.0]]])
    traj = TwistTrajectory((0.0, 0.0, 0.2), v=1.5, omega=1.047)
    f = simulate_frames(room, traj, 1, model=EXACT)[0]
    n = f.scan.n
    tb = f.scan.beam_times()
    poses = traj.pose_at(tb)
    a = poses[:, 2] + f.scan.angles()
    c = np.cos(a)
    sel = c > 0.3  # beams towards the wall x = 8
    expect = (8.0 - poses[sel, 0]) / c[sel]
    np.testing.assert_allclose(f.true_ranges[sel], expect, atol=1e-9)
    assert f.truth_start.theta == pytest.approx(0.2)
    assert f.truth_end.theta == pytest.approx(0.2 + 1.047 * tb[n - 1])


def test_turning_bends_a_straight_wall_by_the_expected_amount() -> None:
    # A sensor turning on the spot in front of the wall x = 6. Read naively (every beam at its
    # nominal angle in the scan-start frame) the wall bends, because beam i really points
    # omega * t_i further on; rotating each point back by omega * t_i straightens it again.
    room = _room([[[-40.0, -40.0], [6.0, -40.0], [6.0, 40.0], [-40.0, 40.0]]])
    omega = 1.047
    th0 = -math.pi / 4  # the wall is seen in one piece, early in the revolution

    def heading(xy: np.ndarray) -> float:
        p = xy - xy.mean(axis=0)
        _, _, vt = np.linalg.svd(p)
        return math.atan2(vt[0, 1], vt[0, 0])

    def bend(xy: np.ndarray, idx: np.ndarray) -> float:
        first, last = idx[: len(idx) // 3], idx[-len(idx) // 3 :]
        return math.remainder(heading(xy[last]) - heading(xy[first]), math.pi)

    out = {}
    for w in (0.0, omega):
        f = simulate_frames(room, TwistTrajectory((0.0, 0.0, th0), v=0.0, omega=w), 1,
                            model=EXACT)[0]
        a = f.scan.angles()
        r = f.scan.ranges
        idx = np.flatnonzero(np.cos(a + th0) > 0.5)  # +/- 60 deg around the wall normal
        naive = np.column_stack([r * np.cos(a), r * np.sin(a)])
        t = f.scan.beam_times()
        deskewed = np.column_stack([r * np.cos(a + w * t), r * np.sin(a + w * t)])
        # Analytic naive points: beam i hits the wall x = 6 along th0 + a_i + w t_i.
        r_expect = 6.0 / np.cos(th0 + a + w * t)
        expect = np.column_stack([r_expect * np.cos(a), r_expect * np.sin(a)])
        out[w] = (bend(naive, idx), bend(deskewed, idx), bend(expect, idx))
    assert abs(out[0.0][0]) < 1e-9  # a standing sensor sees a straight wall
    naive_bend, deskewed_bend, expected_bend = out[omega]
    assert abs(naive_bend) > 0.05  # ~4 degrees over the wall
    assert naive_bend == pytest.approx(expected_bend, rel=1e-3)
    assert abs(deskewed_bend) < 1e-6


def test_range_noise_bias_dropout_and_limits() -> None:
    room = _room([HALL])
    poses = np.array([[0.0, 0.0, 0.0]] * 30)
    base = simulate_frames(room, StaticTrajectory(poses), model=EXACT)
    noisy = simulate_frames(room, StaticTrajectory(poses), seed=3,
                            model=SensorModel(range_sigma=0.02, quantize=False))
    err = np.concatenate([n.scan.ranges - b.scan.ranges for n, b in zip(noisy, base, strict=True)])
    assert np.std(err) == pytest.approx(0.02, rel=0.05)
    assert abs(np.mean(err)) < 0.002
    biased = simulate_frames(room, StaticTrajectory(poses), seed=3,
                             model=SensorModel(range_sigma=0.0, bias_sigma=0.05, quantize=False))
    per_scan = np.array([np.nanmean(x.scan.ranges - b.scan.ranges) for x, b in zip(biased, base, strict=True)])
    spread = [np.nanstd(x.scan.ranges - b.scan.ranges) for x, b in zip(biased, base, strict=True)]
    assert np.max(spread) < 1e-9  # one offset per scan
    assert 0.02 < np.std(per_scan) < 0.1
    dropped = simulate_frames(room, StaticTrajectory(poses), seed=3,
                              model=SensorModel(dropout=0.1))
    frac = np.mean([np.isnan(x.scan.ranges).mean() for x in dropped])
    assert frac == pytest.approx(0.1, abs=0.01)
    short = _one(room, (0.0, 0.0, 0.0), SensorModel(max_range=8.0))
    r = short.scan.ranges
    assert np.nanmax(r) <= 8.0 and np.isnan(r).sum() > 100
    q = _one(room, (0.0, 0.0, 0.0), SensorModel())
    np.testing.assert_allclose(q.scan.ranges * 1000.0, np.round(q.scan.ranges * 1000.0), atol=1e-6)


def test_reflectors_rssi_and_device_pose_in_the_paper_hall() -> None:
    room = builtin_room("paper")
    poses = random_static_poses(room, 12, clearance=1.0, seed=5)
    frames = simulate_frames(room, StaticTrajectory(poses), seed=2)
    refl = {lm.id: lm for lm in room.reflectors()}
    for f, p in zip(frames, poses, strict=True):
        assert len(f.scan.reflectors) >= 3
        dp = f.scan.device_pose
        assert dp is not None and dp.timestamp_ms == f.scan.stamp_ms
        assert math.hypot(dp.x - p[0], dp.y - p[1]) < 0.05
        assert abs(math.remainder(dp.theta - p[2], 2 * math.pi)) < 0.01
        for o in f.scan.reflectors:
            lm = refl[f"R{o.global_id}"]
            c, s = math.cos(p[2]), math.sin(p[2])
            x = p[0] + c * o.x - s * o.y
            y = p[1] + s * o.x + c * o.y
            assert math.hypot(x - lm.x, y - lm.y) < 0.03
            assert o.distance == pytest.approx(math.hypot(o.x, o.y))
            assert o.size == pytest.approx(2 * REFLECTOR_RADIUS)
        rs = f.scan.rssi
        on_refl = f.hit_kind == HIT_REFLECTOR
        assert on_refl.any()
        assert np.median(rs[on_refl]) > 3 * np.median(rs[f.hit_kind == HIT_WALL])


def test_no_device_pose_with_fewer_than_three_reflectors() -> None:
    lms = [{"id": "R1", "kind": "reflector", "x": 9.9, "y": 0.0},
           {"id": "R2", "kind": "reflector", "x": -9.9, "y": 0.0}]
    f = _one(_room([HALL], lms), (0.0, 1.0, 0.0), SensorModel())
    assert len(f.scan.reflectors) == 2
    assert f.scan.device_pose is None


def test_people_occlude_and_return() -> None:
    room = builtin_room("paper")
    poses = np.array([[0.0, 0.0, 0.0]] * 40)
    frames = simulate_frames(room, StaticTrajectory(poses), seed=1, people=4, model=EXACT)
    empty = simulate_frames(room, StaticTrajectory(poses[:1]), seed=1, model=EXACT)[0]
    hits = np.array([f.hit_kind == HIT_PERSON for f in frames])
    assert hits.any(axis=1).mean() > 0.3
    for f, h in zip(frames, hits, strict=True):
        if h.any():
            # A person stands in front of the wall: shorter than the empty room's range.
            assert np.all(f.scan.ranges[h] < empty.true_ranges[h])
    assert not np.array_equal(hits[0], hits[-1])  # they move


def test_simulation_is_deterministic_per_seed() -> None:
    room = builtin_room("pillars")
    poses = random_static_poses(room, 4, seed=1)
    a = simulate_frames(room, StaticTrajectory(poses), seed=9, people=2)
    b = simulate_frames(room, StaticTrajectory(poses), seed=9, people=2)
    c = simulate_frames(room, StaticTrajectory(poses), seed=10, people=2)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.scan.ranges, y.scan.ranges)
        np.testing.assert_array_equal(x.scan.rssi, y.scan.rssi)
        assert x.scan.device_pose == y.scan.device_pose
        assert x.to_truth_json() == y.to_truth_json()
    assert not np.array_equal(a[0].scan.ranges, c[0].scan.ranges, equal_nan=True)


@pytest.mark.parametrize("name", BUILTIN_SCENES)
def test_every_scene_simulates(name: str) -> None:
    room = builtin_room(name)
    poses = random_static_poses(room, 2, seed=0)
    f = simulate_frames(room, StaticTrajectory(poses), seed=0)[0]
    assert np.isfinite(f.scan.ranges).mean() > 0.9
    assert f.scan.stamp_ms == 0 and f.index == 0
