"""The corner-based first pose (core.geometric)."""

from __future__ import annotations

import itertools
import math

import numpy as np
from tests.helpers import paper as H

from roompose.core import geom
from roompose.core.geometric import RoomGeometry, dominant_direction, geometric_pose, room_geometry
from roompose.core.room import parse_room
from roompose.core.types import wrap_angle

RECT = np.array([[-5.35, -4.45], [5.35, -4.45], [5.35, 4.45], [-5.35, 4.45]])


def _observe(pose: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corners and their two wall directions as a sensor at ``pose`` sees them."""
    local = geom.transform_points(geom.inverse(pose), world)
    dirs = np.tile([0.0, math.pi / 2], (len(world), 1)) - pose[2]
    return local, np.remainder(dirs, math.pi)


def test_centre_is_the_mean_of_the_corner_vectors() -> None:
    geo = RoomGeometry(RECT, np.zeros((0, 2)), 0.0, True)
    rng = np.random.default_rng(1)
    for _ in range(10):
        pose = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)])
        c, d = _observe(pose, RECT)
        c = c + rng.normal(0, 0.005, c.shape)
        # A rectangle is symmetric: use the true pose's score to pick the placement.
        def score(poses: np.ndarray, pose: np.ndarray = pose) -> np.ndarray:
            return np.hypot(poses[:, 0] - pose[0], poses[:, 1] - pose[1])

        g = geometric_pose(c, d, geo, score=score)
        assert g.pose is not None, g.reason
        # The paper's formula: the room centre (origin) is the mean of the corner vectors.
        centre_in_sensor = c.mean(axis=0)
        est_centre = geom.transform_points(g.pose, centre_in_sensor[None, :])[0]
        assert np.hypot(*est_centre) < 1e-9
        assert np.hypot(*(g.pose[:2] - pose[:2])) < 0.01
        assert abs(wrap_angle(float(g.pose[2] - pose[2]))) < math.radians(0.3)
        assert g.matched == 4


def test_fewer_than_three_corners() -> None:
    geo = RoomGeometry(RECT, np.zeros((0, 2)), 0.0, True)
    c, d = _observe(np.array([0.0, 0.0, 0.3]), RECT[:2])
    g = geometric_pose(c, d, geo)
    assert g.pose is None and g.reason is not None and "fewer than 3 corners" in g.reason


def test_inconsistent_walls() -> None:
    geo = RoomGeometry(RECT, np.zeros((0, 2)), 0.0, True)
    c, _ = _observe(np.array([0.5, 0.2, 0.3]), RECT)
    rng = np.random.default_rng(2)
    d = rng.uniform(0, math.pi, size=(4, 2))
    g = geometric_pose(c, d, geo)
    assert g.pose is None and g.reason is not None and "inconsistent walls" in g.reason


def test_symmetric_room_without_marker_is_reported() -> None:
    # A rectangle has two placements for any view; with a marker in the room but none seen and
    # nothing else to tell them apart, the step says so instead of guessing.
    geo = RoomGeometry(RECT, np.array([[0.0, -4.45]]), 0.0, True)
    c, d = _observe(np.array([1.0, 0.5, 0.2]), RECT)
    g = geometric_pose(c, d, geo, score=lambda p: np.ones(len(p)))
    assert g.pose is None and g.reason is not None and g.reason.startswith("no marker")
    assert g.ambiguous


def test_marker_seen_picks_the_right_placement() -> None:
    marker = np.array([[-1.0, -4.45]])
    geo = RoomGeometry(RECT, marker, 0.0, True)
    pose = np.array([1.0, 0.5, 2.5])
    c, d = _observe(pose, RECT)
    m, _ = _observe(pose, marker)
    g = geometric_pose(c, d, geo, score=lambda p: np.ones(len(p)), markers=m)
    assert g.pose is not None and g.marker_seen
    assert np.hypot(*(g.pose[:2] - pose[:2])) < 1e-6


def test_non_rectilinear_room_uses_corner_pairs() -> None:
    hexagon = np.array([[4 * math.cos(a), 3 * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 7)[:-1]])
    hexagon[0, 0] += 1.0  # break the symmetry
    room = parse_room({"format": "roompose.room/1", "name": "hex", "walls": [hexagon.tolist()]})
    geo = room_geometry(room)
    assert not geo.rectilinear
    pose = np.array([0.3, -0.4, 0.7])
    c, _ = _observe(pose, hexagon)
    g = geometric_pose(c, np.full((6, 2), np.nan), geo)
    assert g.pose is not None, g.reason
    assert np.hypot(*(g.pose[:2] - pose[:2])) < 1e-6
    assert abs(wrap_angle(float(g.pose[2] - pose[2]))) < 1e-6


def test_room_geometry_of_the_paper_hall() -> None:
    geo = room_geometry(H.paper_room())
    assert geo.rectilinear
    assert abs(math.remainder(geo.direction, math.pi / 2)) < 1e-9
    assert len(geo.corners) == 8 and len(geo.markers) == 1


def test_dominant_direction_ignores_a_few_diagonals() -> None:
    ang = np.array([0.1, 0.1 + math.pi / 2, 0.1, 0.1 + math.pi / 2, 0.1 + math.pi / 4])
    d, share = dominant_direction(ang)
    assert abs(d - 0.1) < 1e-9
    assert abs(share - 0.8) < 1e-9


def test_a_points_only_room_takes_its_wall_direction_from_the_points() -> None:
    """Bug caught (``room_geometry``): a room of mapped points only (no drawn walls, as
    ``roompose localize`` builds from a log) given no wall direction, so the geometric first
    pose of a rectilinear hall loses its heading hypothesis; and a room of too few points to
    say (10 or fewer) must get none rather than a direction from noise. Oracle: points sampled every 2 cm along a 10 x 6 m rectangle turned
    by 0.3 rad."""
    th = 0.3
    rect = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 6.0], [0.0, 6.0], [0.0, 0.0]])
    edge = [np.linspace(a, b, int(np.hypot(*(b - a)) / 0.02), endpoint=False)
            for a, b in itertools.pairwise(rect)]
    pts = np.vstack(edge) @ np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
    room = parse_room({"format": "roompose.room/1", "name": "mapped",
                       "points": np.column_stack([pts, np.full(len(pts), 0.01)]).tolist()})
    geo = room_geometry(room)
    assert geo.rectilinear
    assert abs(math.remainder(geo.direction - th, math.pi / 2)) < math.radians(1.0)
    few = parse_room({"format": "roompose.room/1", "name": "few",
                      "points": np.column_stack([pts[::100][:10], np.full(10, 0.01)]).tolist()})
    assert few.points is not None and len(few.points) == 10
    sparse = room_geometry(few)
    assert not sparse.rectilinear and sparse.direction == 0.0
