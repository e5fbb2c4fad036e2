"""The room document ``roompose.room/1``: parsing, validation and serialisation.

A room is what every localizer aligns against: wall polygons (first = outer boundary, the rest
obstacles), open polylines, landmarks (reflectors, corners, markers) and optionally the
aggregated survey points ``[x, y, sigma]``. Validation errors name the JSON path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from roompose.core.types import FloatArray
from roompose.errors import RoomValidationError

ROOM_FORMAT = "roompose.room/1"
MAX_EXTENT_M = 1000.0
MAX_POINTS = 200_000
LANDMARK_KINDS = ("reflector", "corner", "marker")
_TOP_KEYS = {"format", "name", "walls", "landmarks", "points", "corner_model", "meta"}


@dataclass(frozen=True, slots=True)
class Landmark:
    id: str
    kind: str
    x: float
    y: float


@dataclass(frozen=True)
class Room:
    """A validated room. Polygons are (k, 2) arrays without the closing vertex repeated."""

    name: str
    polygons: tuple[FloatArray, ...] = ()
    polylines: tuple[FloatArray, ...] = ()
    landmarks: tuple[Landmark, ...] = ()
    points: FloatArray | None = None
    corner_model: Mapping[str, Any] | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)

    @property
    def outer(self) -> FloatArray | None:
        return self.polygons[0] if self.polygons else None

    def segments(self) -> FloatArray:
        """All wall segments as an (m, 4) array of x0, y0, x1, y1."""
        parts: list[FloatArray] = []
        for poly in self.polygons:
            nxt = np.roll(poly, -1, axis=0)
            parts.append(np.hstack([poly, nxt]))
        for line in self.polylines:
            parts.append(np.hstack([line[:-1], line[1:]]))
        if not parts:
            return np.zeros((0, 4), dtype=np.float64)
        return np.vstack(parts).astype(np.float64)

    def reflectors(self) -> tuple[Landmark, ...]:
        return tuple(lm for lm in self.landmarks if lm.kind == "reflector")

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) over walls, polylines and points."""
        arrays = [*self.polygons, *self.polylines]
        if self.points is not None and len(self.points):
            arrays.append(self.points[:, :2])
        if not arrays:
            return (0.0, 0.0, 0.0, 0.0)
        allp = np.vstack(arrays)
        lo = allp.min(axis=0)
        hi = allp.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def _fail(path: str, msg: str) -> RoomValidationError:
    return RoomValidationError(path, msg)


def _number(v: Any, path: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(path, "must be a number")
    f = float(v)
    if not math.isfinite(f):
        raise _fail(path, "must be finite")
    if abs(f) > MAX_EXTENT_M:
        raise _fail(path, f"exceeds the {MAX_EXTENT_M:g} m extent limit")
    return f


def _xy_list(v: Any, path: str, min_len: int) -> FloatArray:
    if not isinstance(v, Sequence) or isinstance(v, (str, bytes)):
        raise _fail(path, "must be a list of [x, y] pairs")
    out = np.empty((len(v), 2), dtype=np.float64)
    for i, p in enumerate(v):
        if not isinstance(p, Sequence) or isinstance(p, (str, bytes)) or len(p) != 2:
            raise _fail(f"{path}[{i}]", "must be an [x, y] pair")
        out[i, 0] = _number(p[0], f"{path}[{i}][0]")
        out[i, 1] = _number(p[1], f"{path}[{i}][1]")
    if len(out) < min_len:
        raise _fail(path, f"needs at least {min_len} vertices")
    return out


def _segments_cross(a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray) -> bool:
    def orient(p: FloatArray, q: FloatArray, r: FloatArray) -> float:
        return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    d1, d2 = orient(b0, b1, a0), orient(b0, b1, a1)
    d3, d4 = orient(a0, a1, b0), orient(a0, a1, b1)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


def _check_polygon(poly: FloatArray, path: str) -> FloatArray:
    if len(poly) > 1 and np.allclose(poly[0], poly[-1]):
        poly = poly[:-1]  # a closing vertex repeated is accepted and dropped
    distinct = np.unique(np.round(poly, 9), axis=0)
    if len(distinct) < 3:
        raise _fail(path, "a polygon needs at least 3 distinct vertices")
    n = len(poly)
    if n <= 3:
        return poly
    # O(n^2) pairwise check; rooms have few vertices per polygon. Adjacent edges share a vertex
    # and are skipped.
    for i in range(n):
        a0, a1 = poly[i], poly[(i + 1) % n]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            if _segments_cross(a0, a1, poly[j], poly[(j + 1) % n]):
                raise _fail(path, f"polygon self-intersects (edges {i} and {j})")
    return poly


def parse_room(doc: Any) -> Room:
    """Validate a decoded JSON room document and return a :class:`Room`."""
    if not isinstance(doc, Mapping):
        raise _fail("$", "a room document must be a JSON object")
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise _fail(f"$.{unknown[0]}", "unknown key")
    if doc.get("format") != ROOM_FORMAT:
        raise _fail("$.format", f"must be {ROOM_FORMAT!r}")
    name = doc.get("name")
    if not isinstance(name, str) or not name.strip() or len(name) > 200:
        raise _fail("$.name", "must be a non-empty string of at most 200 characters")

    polygons: list[FloatArray] = []
    polylines: list[FloatArray] = []
    walls = doc.get("walls", [])
    if not isinstance(walls, list):
        raise _fail("$.walls", "must be a list")
    for i, item in enumerate(walls):
        path = f"$.walls[{i}]"
        if isinstance(item, Mapping):
            if set(item) != {"polyline"}:
                raise _fail(path, "an object item must be {\"polyline\": [[x, y], ...]}")
            polylines.append(_xy_list(item["polyline"], f"{path}.polyline", 2))
        else:
            polygons.append(_check_polygon(_xy_list(item, path, 3), path))

    landmarks: list[Landmark] = []
    raw_lms = doc.get("landmarks", [])
    if not isinstance(raw_lms, list):
        raise _fail("$.landmarks", "must be a list")
    seen: set[str] = set()
    for i, lm in enumerate(raw_lms):
        path = f"$.landmarks[{i}]"
        if not isinstance(lm, Mapping):
            raise _fail(path, "must be an object")
        extra = sorted(set(lm) - {"id", "kind", "x", "y"})
        if extra:
            raise _fail(f"{path}.{extra[0]}", "unknown key")
        lid = lm.get("id")
        if not isinstance(lid, str) or not lid:
            raise _fail(f"{path}.id", "must be a non-empty string")
        if lid in seen:
            raise _fail(f"{path}.id", f"duplicate landmark id {lid!r}")
        seen.add(lid)
        kind = lm.get("kind")
        if kind not in LANDMARK_KINDS:
            raise _fail(f"{path}.kind", f"must be one of {', '.join(LANDMARK_KINDS)}")
        landmarks.append(
            Landmark(lid, str(kind), _number(lm.get("x"), f"{path}.x"), _number(lm.get("y"), f"{path}.y"))
        )

    points: FloatArray | None = None
    raw_pts = doc.get("points")
    if raw_pts is not None:
        if not isinstance(raw_pts, list):
            raise _fail("$.points", "must be a list of [x, y, sigma]")
        if len(raw_pts) > MAX_POINTS:
            raise _fail("$.points", f"at most {MAX_POINTS} points")
        try:
            arr = (
                np.asarray(raw_pts, dtype=np.float64).reshape(len(raw_pts), -1)
                if raw_pts
                else np.zeros((0, 3), dtype=np.float64)
            )
        except (TypeError, ValueError):
            arr = None
        if arr is None or (len(raw_pts) and arr.shape[1] != 3):
            # Find the first bad entry to name it precisely.
            for i, p in enumerate(raw_pts):
                if not isinstance(p, list) or len(p) != 3:
                    raise _fail(f"$.points[{i}]", "must be [x, y, sigma]")
                for k in range(3):
                    _number(p[k], f"$.points[{i}][{k}]")
            raise _fail("$.points", "must be a list of [x, y, sigma]")
        arr = arr.reshape(-1, 3)
        bad = ~np.isfinite(arr) | (np.abs(arr) > MAX_EXTENT_M)
        if bad.any():
            i, k = (int(v) for v in np.argwhere(bad)[0])
            raise _fail(f"$.points[{i}][{k}]", "must be finite and within the extent limit")
        if (arr[:, 2] < 0).any():
            i = int(np.argmax(arr[:, 2] < 0))
            raise _fail(f"$.points[{i}][2]", "sigma must be >= 0")
        points = arr

    if not polygons and not polylines and (points is None or len(points) == 0):
        raise _fail("$", "a room needs walls or points")

    corner_model = doc.get("corner_model")
    if corner_model is not None and not isinstance(corner_model, Mapping):
        raise _fail("$.corner_model", "must be an object of plain arrays")
    meta = doc.get("meta", {})
    if not isinstance(meta, Mapping):
        raise _fail("$.meta", "must be an object")

    room = Room(
        name=name,
        polygons=tuple(polygons),
        polylines=tuple(polylines),
        landmarks=tuple(landmarks),
        points=points,
        corner_model=corner_model,
        meta=dict(meta),
    )
    xmin, ymin, xmax, ymax = room.bounds()
    if xmax - xmin > MAX_EXTENT_M or ymax - ymin > MAX_EXTENT_M:
        raise _fail("$", f"room extent exceeds {MAX_EXTENT_M:g} m")
    return room


def room_to_doc(room: Room) -> dict[str, Any]:
    """Serialise a room back to a ``roompose.room/1`` document (JSON-ready)."""
    walls: list[Any] = [poly.round(6).tolist() for poly in room.polygons]
    walls += [{"polyline": line.round(6).tolist()} for line in room.polylines]
    doc: dict[str, Any] = {"format": ROOM_FORMAT, "name": room.name, "walls": walls}
    doc["landmarks"] = [
        {"id": lm.id, "kind": lm.kind, "x": round(lm.x, 6), "y": round(lm.y, 6)}
        for lm in room.landmarks
    ]
    if room.points is not None:
        doc["points"] = room.points.round(6).tolist()
    if room.corner_model is not None:
        doc["corner_model"] = dict(room.corner_model)
    doc["meta"] = dict(room.meta)
    return doc
