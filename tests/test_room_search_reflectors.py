"""``RoomSearch.reflector_matches``, the symmetry breaker by the device's own reflectors,
against a brute-force count (issue 18).

Written against ``make mutate``'s mutants of ``core/room_search``: no test of the core suite
reached this function (54 "no tests" mutants), although it decides which twin pose of a
symmetric hall is reported.
"""

from __future__ import annotations

import math

import numpy as np

from roompose.core.align import gn
from roompose.core.fields import build_field
from roompose.core.localizer_options import LocalizerOptions
from roompose.core.room import parse_room
from roompose.core.room_search import RoomSearch
from roompose.core.types import ReflectorObservation, Scan

LANDMARKS = [(2.0, 1.0), (8.0, 1.0), (8.0, 6.0)]


def _search(with_reflectors: bool = True) -> RoomSearch:
    lms = [{"id": f"R{i}", "kind": "reflector", "x": x, "y": y} for i, (x, y) in enumerate(LANDMARKS)]
    lms.append({"id": "M", "kind": "marker", "x": 1.0, "y": 6.0})  # not a reflector
    room = parse_room({"format": "roompose.room/1", "name": "hall",
                       "walls": [[[0, 0], [10, 0], [10, 7], [0, 7]]],
                       "landmarks": lms if with_reflectors else lms[-1:]})
    return RoomSearch(room, build_field(room), LocalizerOptions(), gn.FitOptions())


def _scan(obs: list[ReflectorObservation]) -> Scan:
    return Scan(np.full(10, 3.0), 0.0, 0.1, 0, reflectors=tuple(obs))


def test_reflector_matches_counts_observations_on_a_reflector() -> None:
    """Bugs caught: the observation mapped into the room with a wrong rotation or offset, the
    distance/bearing form's cos/sin swapped, an observation with neither form counted, markers
    taken for reflectors, the distance to the nearest landmark taken along one axis, ``<=``
    or another bound for the match radius (0.25 m), half a position (x without y, a distance
without a bearing) used. Reference: each observation mapped by
    hand and compared with every reflector."""
    rs = _search()
    radius = LocalizerOptions().search.reflector_match_m
    pose = np.array([3.0, 2.0, 0.7])
    c, s = math.cos(0.7), math.sin(0.7)

    def seen_at(x: float, y: float) -> tuple[float, float]:
        """The sensor-frame position of room point (x, y)."""
        dx, dy = x - 3.0, y - 2.0
        return c * dx + s * dy, -s * dx + c * dy

    obs = []
    # R1 seen exactly, R2 0.2 m off along the diagonal, R3 0.3 m off; the marker seen exactly.
    x1, y1 = seen_at(2.0, 1.0)
    obs.append(ReflectorObservation(x=x1, y=y1))
    x2, y2 = seen_at(8.0 + 0.2 / math.sqrt(2), 1.0 + 0.2 / math.sqrt(2))
    obs.append(ReflectorObservation(distance=math.hypot(x2, y2), bearing=math.atan2(y2, x2)))
    x3, y3 = seen_at(8.3, 6.0)
    obs.append(ReflectorObservation(x=x3, y=y3))
    xm, ym = seen_at(1.0, 6.0)
    obs.append(ReflectorObservation(x=xm, y=ym))
    obs.append(ReflectorObservation(quality=5))  # no position at all
    # Half a position is none: x without y (the polar form is used), a distance without bearing.
    obs.append(ReflectorObservation(x=x1, distance=math.hypot(x3, y3), bearing=math.atan2(y3, x3)))
    obs.append(ReflectorObservation(distance=math.hypot(x1, y1)))
    assert rs.reflector_matches(_scan(obs), pose) == 2
    # Brute force over the same observations.
    def count(pose_: np.ndarray) -> int:
        n = 0
        for o in obs:
            if o.x is not None and o.y is not None:
                ox, oy = o.x, o.y
            elif o.distance is not None and o.bearing is not None:
                ox, oy = o.distance * math.cos(o.bearing), o.distance * math.sin(o.bearing)
            else:
                continue
            cc, ss = math.cos(pose_[2]), math.sin(pose_[2])
            wx, wy = cc * ox - ss * oy + pose_[0], ss * ox + cc * oy + pose_[1]
            if min(math.hypot(wx - lx, wy - ly) for lx, ly in LANDMARKS) < radius:
                n += 1
        return n

    rng = np.random.default_rng(3)
    for _ in range(50):
        p = pose + rng.normal(0.0, [0.15, 0.15, 0.03])
        assert rs.reflector_matches(_scan(obs), p) == count(p)
    # Just inside and just outside the radius, along y alone.
    xi, yi = seen_at(2.0, 1.0 + 0.9 * radius)
    xo, yo = seen_at(2.0, 1.0 + 1.1 * radius)
    assert rs.reflector_matches(_scan([ReflectorObservation(x=xi, y=yi)]), pose) == 1
    assert rs.reflector_matches(_scan([ReflectorObservation(x=xo, y=yo)]), pose) == 0


def test_no_reflectors_or_no_observations_match_nothing() -> None:
    """Bugs caught: a room without reflector landmarks, or a scan without (usable) observations,
    reported as matching."""
    x, y = 1.0, 0.0
    assert _search(False).reflector_matches(_scan([ReflectorObservation(x=x, y=y)]), np.zeros(3)) == 0
    assert _search().reflector_matches(_scan([]), np.array([1.0, 1.0, 0.0])) == 0
    assert _search().reflector_matches(_scan([ReflectorObservation(size=1.0)]), np.array([1.0, 1.0, 0.0])) == 0
