"""Simulated wheel odometry: the designed errors are visible in the statistics."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from roompose.sim import (
    OdometryModel,
    StaticTrajectory,
    TwistTrajectory,
    readings_per_frame,
    simulate_odometry,
)


def _path_length(xy: np.ndarray) -> float:
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())


def test_perfect_odometry_follows_the_truth_in_its_own_frame() -> None:
    # A circle from a non-zero start: odometry starts at 0,0,0 and stays rigidly aligned.
    traj = TwistTrajectory((2.0, -1.0, 0.7), v=1.0, omega=0.4)
    r = simulate_odometry(traj, 10.0, model=OdometryModel.perfect())
    assert len(r) == 501 and r[0].stamp_ms == 0 and r[-1].stamp_ms == 10_000
    # Expected: the truth expressed relative to its start.
    t = np.array([x.stamp_ms / 1000.0 for x in r])
    truth = traj.pose_at(t)
    c, s = math.cos(-0.7), math.sin(-0.7)
    dx, dy = truth[:, 0] - 2.0, truth[:, 1] + 1.0
    ex, ey = c * dx - s * dy, s * dx + c * dy
    got = np.array([(x.x_m, x.y_m) for x in r])
    assert np.max(np.hypot(got[:, 0] - ex, got[:, 1] - ey)) < 1e-9
    assert r[100].vx_m_s == pytest.approx(1.0, rel=1e-3)
    assert r[100].omega_rad_s == pytest.approx(0.4, rel=1e-6)


def test_scale_error_and_heading_bias_as_designed() -> None:
    # Straight 20 m, no noise: 2 % too long, 0.5 deg of yaw per metre driven.
    traj = TwistTrajectory((0.0, 0.0, 0.0), v=2.0, omega=0.0)
    m = OdometryModel(scale_error=0.02, heading_bias_rad_per_m=math.radians(0.5),
                      slip_fraction=0.0, turn_fraction=0.0)
    r = simulate_odometry(traj, 10.0, model=m)
    xy = np.array([(x.x_m, x.y_m) for x in r])
    assert _path_length(xy) == pytest.approx(20.0 * 1.02, rel=1e-9)
    assert r[-1].theta_rad == pytest.approx(math.radians(0.5) * 20.0, rel=1e-9)
    # The bias bends the straight drive: the end is off to the left by about b·d²/2.
    assert r[-1].y_m == pytest.approx(0.5 * math.radians(0.5) * 20.0**2 * 1.02, rel=0.02)
    assert r[-1].vx_m_s == pytest.approx(2.0 * 1.02, rel=1e-3)


def test_slip_is_white_noise_around_the_scaled_step() -> None:
    traj = TwistTrajectory((0.0, 0.0, 0.0), v=1.5, omega=0.0)
    m = OdometryModel(scale_error=0.02, heading_bias_rad_per_m=0.0, slip_fraction=0.02,
                      turn_fraction=0.0)
    r = simulate_odometry(traj, 200.0, model=m, seed=3)
    step = 1.5 / m.rate_hz
    # Step lengths along the body x axis from the measured twist.
    along = np.array([x.vx_m_s for x in r[1:]]) / m.rate_hz
    across = np.array([x.vy_m_s for x in r[1:]]) / m.rate_hz
    assert along.mean() == pytest.approx(step * 1.02, rel=2e-3)
    assert along.std() == pytest.approx(0.02 * step, rel=0.05)
    assert across.mean() == pytest.approx(0.0, abs=5e-5)
    assert across.std() == pytest.approx(0.02 * step, rel=0.05)
    # Seeded: the same seed gives the same readings, another seed others.
    # (the last reading of a shorter run repeats its last velocity: compare before it)
    assert simulate_odometry(traj, 5.0, model=m, seed=3)[:250] == r[:250]
    assert simulate_odometry(traj, 5.0, model=m, seed=4)[:250] != r[:250]


def test_zero_order_hold_of_the_velocities_gives_back_the_poses() -> None:
    # What an odometry buffer does with velocity samples: hold each until the next one.
    from roompose.core.odometry import OdometryBuffer, OdometrySample

    traj = TwistTrajectory((0.0, 0.0, 0.3), v=1.2, omega=0.5)
    r = simulate_odometry(traj, 4.0, model=OdometryModel(slip_fraction=0.02, turn_fraction=0.03))
    buf = OdometryBuffer()
    for x in r:
        assert buf.add(OdometrySample(x.stamp_ms, twist=(x.vx_m_s, x.vy_m_s, x.omega_rad_s))) is None
    for x in r[::10]:
        p = buf.pose_at(x.stamp_ms)
        assert p is not None
        assert math.hypot(p.x - x.x_m, p.y - x.y_m) < 1e-9
        assert abs(math.remainder(p.theta - x.theta_rad, 2 * math.pi)) < 1e-9


def test_static_jumps_are_kidnaps_the_wheels_do_not_see() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [3.0, 1.0, 2.0], [-2.0, 0.5, -1.0]])
    r = simulate_odometry(StaticTrajectory(poses, frames_per_pose=8), 3.0)
    assert all((x.x_m, x.y_m, x.theta_rad, x.vx_m_s) == (0.0, 0.0, 0.0, 0.0) for x in r)


def test_readings_per_frame_at_most_one_per_scan_period() -> None:
    r = simulate_odometry(TwistTrajectory((0.0, 0.0, 0.0), 1.0, 0.0), 2.0)
    per = readings_per_frame(r)
    stamps = [x.stamp_ms for x in per]
    assert stamps[0] == 0 and len(per) == 17  # 0, 140, 260, … : one per 125 ms period
    assert all(b - a >= 100 for a, b in itertools.pairwise(stamps))
    assert all(b - a <= 150 for a, b in itertools.pairwise(stamps))
    assert simulate_odometry(TwistTrajectory((0.0, 0.0, 0.0), 1.0, 0.0), 0.0)[0].to_json() == {
        "stamp": 0, "x": 0.0, "y": 0.0, "theta": 0.0, "vx": 0.0, "vy": 0.0, "omega": 0.0,
    }


def test_held_twists_integrate_sparse_ticks_through_a_turn() -> None:
    # A drive that turns between two 8 Hz ticks: instantaneous velocities held for 125 ms
    # miss part of the turn, the held (mean) ones land on the odometry's poses.
    from roompose.core.odometry import OdometryBuffer, OdometrySample
    from roompose.sim import DriveTrajectory, builtin_room, held_twists

    traj = DriveTrajectory.through_room(builtin_room("paper"), speed=1.5, yaw_rate=1.047, seed=3)
    r = simulate_odometry(traj, 12.0, model=OdometryModel.perfect())
    ticks = readings_per_frame(r)

    def worst_heading_error(samples: list) -> float:
        buf = OdometryBuffer()
        for x in samples:
            assert buf.add(OdometrySample(x.stamp_ms, twist=(x.vx_m_s, x.vy_m_s, x.omega_rad_s))) is None
        x0, p0 = samples[0], buf.pose_at(samples[0].stamp_ms)
        assert p0 is not None
        worst = 0.0
        for x in samples[1:]:
            p = buf.pose_at(x.stamp_ms)
            assert p is not None
            want = x.theta_rad - x0.theta_rad
            worst = max(worst, abs(math.remainder(p.theta - p0.theta - want, 2 * math.pi)))
        return worst

    assert worst_heading_error(held_twists(ticks)) < 1e-9
    assert worst_heading_error(ticks) > math.radians(1.0)  # what the held twists avoid
