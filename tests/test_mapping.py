"""A points-only room from scans with known poses (``core.mapping.map_from_poses``)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree
from tests.helpers.localize import corridor, make_scan

from roompose.core.geom import transform_points
from roompose.core.mapping import map_from_poses
from roompose.core.prefilter import prefilter
from roompose.core.room import MapAccuracy, parse_room
from roompose.core.types import Pose2D


def test_a_wall_seen_once_is_mapped() -> None:
    """One 1° scan in a 24 m x 16 m hall: its returns from the walls 8-12 m away are 14 cm and
    more apart, one per 5 cm cell. Bug it catches: a cell kept only when hit twice, which drops every wall a
    sparse scanner sees from afar once (on the edmonton log 3 103 of 14 632 cells stayed)."""
    room = parse_room({"format": "roompose.room/1", "name": "hall",
                       "walls": [[[-12, -8], [12, -8], [12, 8], [-12, 8]]]})
    rng = np.random.default_rng(7)
    pose = np.array([0.5, 0.3, 0.05])
    scan = make_scan(room, pose, rng, beams=360, fov=2 * math.pi, sigma=0.005)
    out = map_from_poses([scan], [Pose2D(*pose)], "corridor")
    assert out.points is not None
    fp = prefilter(scan)
    xy = transform_points(pose, fp.xy)
    far = np.hypot(*(xy - pose[:2]).T) > 7.5
    assert far.sum() > 300
    d, _ = cKDTree(out.points[:, :2]).query(xy[far])
    assert np.all(d < 0.05)


def test_the_map_states_the_accuracy_of_its_poses() -> None:
    """The logged poses are estimates: the room carries their stated accuracy, which the
    localizer takes as its covariance floor (test_localizer)."""
    room = corridor()
    rng = np.random.default_rng(8)
    pose = np.array([0.0, 0.0, 0.0])
    scan = make_scan(room, pose, rng, beams=360)
    out = map_from_poses([scan], [Pose2D(*pose)], "c")
    assert out.accuracy == MapAccuracy(0.02, 0.003)
    out = map_from_poses([scan], [Pose2D(*pose)], "c", pose_sigma_xy_m=0.05, pose_sigma_theta_rad=0.01)
    assert out.accuracy == MapAccuracy(0.05, 0.01)
