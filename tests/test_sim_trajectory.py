"""Scenes, static poses and drives: inside the room, clear of obstacles, smooth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roompose.core.room import parse_room, room_to_doc
from roompose.sim import (
    BUILTIN_SCENES,
    DriveTrajectory,
    People,
    Scene,
    StaticTrajectory,
    builtin_room,
    random_static_poses,
)
from roompose.sim.geometry import points_in_polygon


def test_builtin_scenes_are_valid_room_documents() -> None:
    for name in BUILTIN_SCENES:
        room = builtin_room(name)
        again = parse_room(room_to_doc(room))
        assert again.name == name and len(again.polygons) == len(room.polygons)
    paper = builtin_room("paper")
    x0, y0, x1, y1 = paper.bounds()
    assert (x1 - x0, y1 - y0 - 0.2) == pytest.approx((10.7, 8.9))  # plus the 0.2 m recess
    assert (x0 + x1) / 2 == pytest.approx(0.0)
    assert len(paper.reflectors()) == 8
    markers = [lm for lm in paper.landmarks if lm.kind == "marker"]
    assert len(markers) == 1 and markers[0].y < 0  # on the bottom wall
    wh = builtin_room("warehouse")
    bx0, by0, bx1, by1 = wh.bounds()
    assert (bx1 - bx0, by1 - by0) == pytest.approx((150.0, 80.0))
    assert len(wh.polygons) == 41  # outer wall + 40 rack rows
    with pytest.raises(Exception, match="unknown scene"):
        builtin_room("nowhere")


@pytest.mark.parametrize("name", ["paper", "pillars", "racks"])
def test_random_static_poses_are_free_and_clear(name: str) -> None:
    room = builtin_room(name)
    poses = random_static_poses(room, 300, clearance=1.0, seed=4)
    assert poses.shape == (300, 3)
    assert np.all(points_in_polygon(poses[:, :2], room.polygons[0]))
    for obstacle in room.polygons[1:]:
        assert not points_in_polygon(poses[:, :2], obstacle).any()
    # Brute-force distance to every wall segment.
    segs = room.segments()
    a, b = segs[:, :2], segs[:, 2:]
    p = poses[:, None, :2]
    u = np.clip(((p - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1), 0, 1)
    d = np.linalg.norm(p - (a + u[..., None] * (b - a)), axis=-1).min(axis=1)
    assert d.min() >= 1.0
    assert np.all(np.abs(poses[:, 2]) <= math.pi)
    np.testing.assert_array_equal(poses, random_static_poses(room, 300, clearance=1.0, seed=4))


def test_static_trajectory_holds_each_pose() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 0.5], [3.0, -1.0, -2.0]])
    tr = StaticTrajectory(poses, frames_per_pose=4)
    t = np.arange(12) * 0.125
    got = tr.pose_at(t)
    np.testing.assert_array_equal(got, np.repeat(poses, 4, axis=0))
    assert tr.frame_count() == 12
    np.testing.assert_array_equal(tr.velocity_at(t), 0.0)


@pytest.mark.parametrize("name", BUILTIN_SCENES)
def test_drives_stay_clear_and_are_smooth(name: str) -> None:
    room = builtin_room(name)
    scene = Scene.from_room(room)
    tr = DriveTrajectory.through_room(room, speed=1.5, yaw_rate=1.047, duration=30.0, seed=2)
    if name != "corridor":
        assert tr.mode == "loop"
    t = np.arange(0.0, 2.0 * tr.length / 1.5, 0.01)
    p = tr.pose_at(t)
    assert scene.is_free(p[:, :2], 0.9).all()
    dt = 0.01
    step = np.hypot(*np.diff(p[:, :2], axis=0).T)
    dth = np.abs(np.remainder(np.diff(p[:, 2]) + np.pi, 2 * np.pi) - np.pi)
    assert step.max() <= 1.5 * dt + 1e-9  # never faster than the speed, no jumps
    assert dth.max() <= 1.047 * dt + 1e-9  # never turns faster than the yaw rate
    v = tr.velocity_at(t[:-1] + dt / 2)
    fd = np.diff(p[:, :2], axis=0) / dt
    np.testing.assert_allclose(v[:, :2], fd, atol=0.02)
    if tr.mode == "loop":
        # Forward driving: the heading is the direction of travel.
        h = np.arctan2(fd[:, 1], fd[:, 0])
        err = np.abs(np.remainder(h - p[:-1, 2] + np.pi, 2 * np.pi) - np.pi)
        assert np.percentile(err, 99) < 0.02
        assert np.abs(v[:, 2]).max() == pytest.approx(1.047, rel=1e-6)  # it does turn
    assert tr.frame_count() == 240


def test_people_walk_in_free_space() -> None:
    room = builtin_room("pillars")
    scene = Scene.from_room(room)
    crowd = People(5, seed=3).bind(scene)
    c = crowd.circles_at(np.arange(0.0, 60.0, 0.05))
    assert c.shape == (1200, 5, 3)
    assert scene.is_free(c[:, :, :2].reshape(-1, 2), 0.25).all()
    speed = np.linalg.norm(np.diff(c[:, :, :2], axis=0), axis=2) / 0.05
    assert speed.max() <= 1.0 + 1e-6
