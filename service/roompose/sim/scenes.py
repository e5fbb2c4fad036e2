"""Built-in scenes, each a valid ``roompose.room/1`` document.

- ``paper``: the paper's hall, 10.7 m x 8.9 m centred at the origin, axis-aligned, with a
  marker recess (0.5 m wide, 0.2 m deep) in the bottom wall and 8 reflector posts.
- ``pillars``: an asymmetric hall (one corner cut off, a bay) with square pillars.
- ``racks``: a 30 m x 20 m store with five rack rows and aisles between them.
- ``corridor``: a 40 m x 3 m corridor, nearly featureless along its length (degeneracy).
- ``warehouse``: 150 m x 80 m with 40 rack rows, for scale tests.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from roompose.core.room import ROOM_FORMAT, Room, parse_room
from roompose.errors import InputError

Doc = dict[str, Any]


def _rect(x0: float, y0: float, x1: float, y1: float) -> list[list[float]]:
    return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]


def _square(cx: float, cy: float, half: float) -> list[list[float]]:
    return _rect(cx - half, cy - half, cx + half, cy + half)


def _reflectors(xy: list[tuple[float, float]]) -> list[Doc]:
    return [{"id": f"R{i + 1}", "kind": "reflector", "x": x, "y": y} for i, (x, y) in enumerate(xy)]


def _doc(name: str, walls: list[Any], landmarks: list[Doc], note: str) -> Doc:
    return {
        "format": ROOM_FORMAT,
        "name": name,
        "walls": walls,
        "landmarks": landmarks,
        "meta": {"source": "builtin", "scene": name, "note": note},
    }


def _paper() -> Doc:
    hx, hy = 5.35, 4.45
    # The marker is a recess in the bottom wall, left of centre so the hall has no symmetry.
    mx0, mx1, depth = -1.25, -0.75, 0.2
    outer = [[-hx, -hy], [mx0, -hy], [mx0, -hy - depth], [mx1, -hy - depth], [mx1, -hy],
             [hx, -hy], [hx, hy], [-hx, hy]]
    # Reflector posts stand 6 cm from the walls (4 cm radius + 2 cm gap).
    g = 0.06
    refl = _reflectors([
        (-hx + g, -2.8), (-hx + g, 1.9), (hx - g, -1.4), (hx - g, 3.1),
        (-3.3, hy - g), (1.2, hy - g), (3.9, -hy + g), (-3.6, -hy + g),
    ])
    marker = {"id": "M1", "kind": "marker", "x": (mx0 + mx1) / 2, "y": -hy}
    return _doc("paper", [outer], [*refl, marker], "the paper's hall, 10.7 m x 8.9 m")


def _pillars() -> Doc:
    outer = [[-12.0, -8.0], [9.0, -8.0], [12.0, -5.0], [12.0, 8.0], [-4.0, 8.0], [-4.0, 9.5],
             [-8.0, 9.5], [-8.0, 8.0], [-12.0, 8.0]]
    pillars = [_square(x, y, 0.25) for x, y in
               [(-6.0, -3.0), (0.0, -3.0), (6.0, -3.0), (-6.0, 3.0), (0.0, 3.0), (5.0, 4.5)]]
    refl = _reflectors([(-11.94, -4.0), (-11.94, 5.0), (11.94, 0.0), (3.0, 7.94),
                        (-2.0, -7.94), (10.5, -6.44)])
    return _doc("pillars", [outer, *pillars], refl, "asymmetric hall with six pillars")


def _racks() -> Doc:
    outer = _rect(-15.0, -10.0, 15.0, 10.0)
    # Five rows along x, 1.2 m deep, 18 m long, 3 m aisles; wide cross aisles at both ends.
    rows = [_rect(-9.0, y, 9.0, y + 1.2) for y in (-7.1, -3.9, -0.7, 2.5, 5.7)]
    refl = _reflectors([(-14.94, -6.0), (-14.94, 4.0), (14.94, -2.0), (14.94, 7.0),
                        (0.0, 9.94), (-5.0, -9.94), (8.0, -9.94)])
    return _doc("racks", [outer, *rows], refl, "rack-aisle store, 30 m x 20 m, five rows")


def _corridor() -> Doc:
    outer = _rect(-20.0, -1.5, 20.0, 1.5)
    refl = _reflectors([(-15.0, 1.44), (-5.0, -1.44), (5.0, 1.44), (15.0, -1.44)])
    return _doc("corridor", [outer], refl, "long narrow corridor, 40 m x 3 m")


def _warehouse() -> Doc:
    outer = _rect(-75.0, -40.0, 75.0, 40.0)
    # 40 rows along y, 1.1 m deep on a 3.5 m pitch (2.4 m aisles), 60 m long; 10 m cross
    # aisles at both ends and a 6 m one around x = 0.
    rows = []
    for i in range(40):
        x = -70.0 + 3.5 * i + (3.0 if i >= 20 else -3.0)
        rows.append(_rect(x, -30.0, x + 1.1, 30.0))
    refl = _reflectors([(-74.94, y) for y in (-30.0, 0.0, 30.0)]
                       + [(74.94, y) for y in (-30.0, 0.0, 30.0)]
                       + [(x, 39.94) for x in (-50.0, 0.0, 50.0)]
                       + [(x, -39.94) for x in (-50.0, 0.0, 50.0)])
    return _doc("warehouse", [outer, *rows], refl, "150 m x 80 m, 40 rack rows")


_BUILDERS: dict[str, Callable[[], Doc]] = {
    "paper": _paper,
    "pillars": _pillars,
    "racks": _racks,
    "corridor": _corridor,
    "warehouse": _warehouse,
}

#: Names accepted by :func:`builtin_room` (and ``--scene``).
BUILTIN_SCENES: tuple[str, ...] = tuple(_BUILDERS)


def builtin_doc(name: str) -> Doc:
    """The room document of a built-in scene."""
    try:
        return _BUILDERS[name]()
    except KeyError:
        raise InputError(
            f"unknown scene {name!r}; choose one of {', '.join(BUILTIN_SCENES)}"
        ) from None


def builtin_room(name: str) -> Room:
    """A built-in scene as a validated :class:`Room`."""
    return parse_room(builtin_doc(name))
