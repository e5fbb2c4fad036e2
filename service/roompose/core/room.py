"""The room document ``roompose.room/1``: parsing, validation and serialisation.

A room is what every localizer aligns against: wall polygons (first = outer boundary, the rest
obstacles), open polylines, landmarks (reflectors, corners, markers) and optionally the
aggregated survey points ``[x, y, sigma]``. Validation errors name the JSON path.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from roompose.core.polycross import first_proper_crossing
from roompose.core.types import FloatArray
from roompose.errors import RoomValidationError

ROOM_FORMAT = "roompose.room/1"
MAX_EXTENT_M = 1000.0
MAX_POINTS = 200_000
#: Limits checked by counting before any per-vertex work (docs/service.md "Limits and trust").
#: The activation cost of a room (the worker's precomputed fields) grows with the total wall
#: length, so that is bounded too: 10 km is twice a 150 m x 80 m warehouse with 40 rack rows.
MAX_WALLS = 2_000
MAX_POLYGON_VERTICES = 5_000
MAX_WALL_VERTICES = 20_000
MAX_WALL_LENGTH_M = 10_000.0
MAX_LANDMARKS = 1_000
#: ``meta`` and ``corner_model`` are free-form JSON: nesting and size are bounded so that
#: every stored document can be serialised and read back (deep nesting overflows encoders).
MAX_NESTING = 16
MAX_FREEFORM_NODES = 100_000
MAX_ID_CHARS = 64
#: A polygon smaller than this (m²) is a degenerate wall (collinear or repeated vertices).
MIN_POLYGON_AREA_M2 = 1e-4
LANDMARK_KINDS = ("reflector", "corner", "marker")
_TOP_KEYS = {"format", "name", "walls", "landmarks", "points", "accuracy", "corner_model", "meta"}
#: Largest ``accuracy`` a room may state (m, rad): beyond it the room is no reference at all.
MAX_ACCURACY_XY_M = 10.0
MAX_ACCURACY_THETA_RAD = 1.0


@dataclass(frozen=True, slots=True)
class Landmark:
    id: str
    kind: str
    x: float
    y: float


@dataclass(frozen=True, slots=True)
class MapAccuracy:
    """How far a room's walls or points may be off locally (1σ): the error of a drawing, or of
    the poses a map was drawn with. A pose fitted to the room cannot be known better than
    that, so the localizer floors every frame's covariance with it."""

    xy_m: float
    theta_rad: float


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
    accuracy: MapAccuracy | None = None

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
    try:
        f = float(v)
    except OverflowError:  # a JSON integer with hundreds of digits
        raise _fail(path, f"exceeds the {MAX_EXTENT_M:g} m extent limit") from None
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


def _check_polygon(poly: FloatArray, path: str) -> FloatArray:
    if len(poly) > 1 and np.allclose(poly[0], poly[-1]):
        poly = poly[:-1]  # a closing vertex repeated is accepted and dropped
    distinct = np.unique(np.round(poly, 9), axis=0)
    if len(distinct) < 3:
        raise _fail(path, "a polygon needs at least 3 distinct vertices")
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    if area < MIN_POLYGON_AREA_M2:
        raise _fail(path, f"polygon has (almost) zero area ({area:.3g} m²); collinear vertices?")
    hit = first_proper_crossing(poly)
    if hit is not None:
        raise _fail(path, f"polygon self-intersects (edges {hit[0]} and {hit[1]})")
    return poly


def _list_len(v: Any) -> int:
    return len(v) if isinstance(v, list) else 0


def _check_counts(walls: list[Any]) -> None:
    """Reject floods by counting list lengths only, before any per-vertex work."""
    if len(walls) > MAX_WALLS:
        raise _fail("$.walls", f"at most {MAX_WALLS} walls (limit walls)")
    total = 0
    for i, item in enumerate(walls):
        if isinstance(item, Mapping):
            k = _list_len(item.get("polyline"))
        else:
            k = _list_len(item)
            if k > MAX_POLYGON_VERTICES:
                raise _fail(
                    f"$.walls[{i}]",
                    f"at most {MAX_POLYGON_VERTICES} vertices per polygon (limit polygon_vertices)",
                )
        total += k
        if total > MAX_WALL_VERTICES:
            raise _fail(
                "$.walls", f"at most {MAX_WALL_VERTICES} wall vertices in all (limit wall_vertices)"
            )


def _check_text(v: str, path: str, *, controls: bool = True) -> None:
    """Text must survive UTF-8 and every store: no lone surrogates and no NUL (PostgreSQL
    refuses it); names and ids (``controls``) take no control characters at all."""
    try:
        v.encode("utf-8")
    except UnicodeEncodeError:
        raise _fail(path, "contains an invalid character (a lone surrogate)") from None
    if "\x00" in v:
        raise _fail(path, "contains a NUL character")
    if controls and any(ord(c) < 32 or ord(c) == 127 for c in v):
        raise _fail(path, "contains a control character (newline, tab, ...)")


def check_freeform(value: Any, path: str) -> None:
    """``meta`` / ``corner_model``: plain JSON of bounded depth and size, storable everywhere.

    Iterative (no recursion), so depth is bounded before anything can overflow.
    """
    stack: list[tuple[Any, str, int]] = [(value, path, 0)]
    nodes = 0
    while stack:
        v, p, depth = stack.pop()
        nodes += 1
        if nodes > MAX_FREEFORM_NODES:
            raise _fail(path, f"at most {MAX_FREEFORM_NODES} values (limit freeform_nodes)")
        if isinstance(v, Mapping):
            if depth >= MAX_NESTING:
                raise _fail(p, f"nested deeper than {MAX_NESTING} levels (limit nesting)")
            for k, item in v.items():
                if not isinstance(k, str):
                    raise _fail(p, "object keys must be strings")
                _check_text(k, f"{p}.{k!a}", controls=False)
                stack.append((item, f"{p}.{k}", depth + 1))
        elif isinstance(v, list):
            if depth >= MAX_NESTING:
                raise _fail(p, f"nested deeper than {MAX_NESTING} levels (limit nesting)")
            stack.extend((item, f"{p}[{i}]", depth + 1) for i, item in enumerate(v))
        elif isinstance(v, str):
            _check_text(v, p, controls=False)
        elif isinstance(v, bool) or v is None:
            pass
        elif isinstance(v, int):
            # Beyond 64 bits a number is not portable JSON (PostgreSQL, JavaScript readers).
            if not -(2**63) <= v < 2**63:
                raise _fail(p, "integer out of the 64-bit range")
        elif isinstance(v, float):
            if not math.isfinite(v):
                raise _fail(p, "must be finite (no NaN or Infinity)")
        else:
            raise _fail(p, "must be plain JSON")


def _parse_name(doc: Mapping[str, Any]) -> str:
    """The top-level keys, the format and the name."""
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise _fail(f"$.{unknown[0]}", "unknown key")
    if doc.get("format") != ROOM_FORMAT:
        raise _fail("$.format", f"must be {ROOM_FORMAT!r}")
    name = doc.get("name")
    if not isinstance(name, str) or not name.strip() or len(name) > 200:
        raise _fail("$.name", "must be a non-empty string of at most 200 characters")
    _check_text(name, "$.name")
    return name


def _parse_walls(walls: Any) -> tuple[list[FloatArray], list[FloatArray]]:
    """Polygons and polylines of ``walls`` (their shape; the polygons' geometry comes later)."""
    polygons: list[FloatArray] = []
    polylines: list[FloatArray] = []
    if not isinstance(walls, list):
        raise _fail("$.walls", "must be a list")
    _check_counts(walls)
    for i, item in enumerate(walls):
        path = f"$.walls[{i}]"
        if isinstance(item, Mapping):
            if set(item) != {"polyline"}:
                raise _fail(path, "an object item must be {\"polyline\": [[x, y], ...]}")
            polylines.append(_xy_list(item["polyline"], f"{path}.polyline", 2))
        else:
            polygons.append(_xy_list(item, path, 3))
    return polygons, polylines


def _parse_landmark(lm: Any, path: str, seen: set[str]) -> Landmark:
    if not isinstance(lm, Mapping):
        raise _fail(path, "must be an object")
    extra = sorted(set(lm) - {"id", "kind", "x", "y"})
    if extra:
        raise _fail(f"{path}.{extra[0]}", "unknown key")
    lid = lm.get("id")
    if not isinstance(lid, str) or not lid or len(lid) > MAX_ID_CHARS:
        raise _fail(f"{path}.id", f"must be a non-empty string of at most {MAX_ID_CHARS} characters")
    _check_text(lid, f"{path}.id")
    if lid in seen:
        raise _fail(f"{path}.id", f"duplicate landmark id {lid!r}")
    seen.add(lid)
    kind = lm.get("kind")
    if kind not in LANDMARK_KINDS:
        raise _fail(f"{path}.kind", f"must be one of {', '.join(LANDMARK_KINDS)}")
    return Landmark(lid, str(kind), _number(lm.get("x"), f"{path}.x"), _number(lm.get("y"), f"{path}.y"))


def _parse_landmarks(raw_lms: Any) -> list[Landmark]:
    if not isinstance(raw_lms, list):
        raise _fail("$.landmarks", "must be a list")
    if len(raw_lms) > MAX_LANDMARKS:
        raise _fail("$.landmarks", f"at most {MAX_LANDMARKS} landmarks (limit landmarks)")
    seen: set[str] = set()
    return [_parse_landmark(lm, f"$.landmarks[{i}]", seen) for i, lm in enumerate(raw_lms)]


def _parse_points(raw_pts: Any) -> FloatArray | None:
    """The survey points (m, 3) [x, y, sigma], or None when the document has none."""
    if raw_pts is None:
        return None
    if not isinstance(raw_pts, list):
        raise _fail("$.points", "must be a list of [x, y, sigma]")
    if len(raw_pts) > MAX_POINTS:
        raise _fail("$.points", f"at most {MAX_POINTS} points (limit points)")
    try:
        # numpy would read true/false as 1/0 and "1.5" as 1.5: only JSON numbers pass.
        kinds = set(map(type, itertools.chain.from_iterable(raw_pts)))
        if not kinds <= {int, float}:
            raise TypeError("non-numbers in points")
        arr = (
            np.asarray(raw_pts, dtype=np.float64).reshape(len(raw_pts), -1)
            if raw_pts
            else np.zeros((0, 3), dtype=np.float64)
        )
    except (TypeError, ValueError, OverflowError):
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
    return arr


def _check_wall_extent(polygons: list[FloatArray], polylines: list[FloatArray],
                       points: FloatArray | None) -> None:
    """Walls or points at all; a bounded total wall length; walls in two directions."""
    if not polygons and not polylines and (points is None or len(points) == 0):
        raise _fail("$", "a room needs walls or points")
    if not (polygons or polylines):
        return
    segs = [np.diff(np.vstack([p, p[:1]]), axis=0) for p in polygons]
    segs += [np.diff(line, axis=0) for line in polylines]
    length = float(sum(np.hypot(d[:, 0], d[:, 1]).sum() for d in segs))
    if length > MAX_WALL_LENGTH_M:
        raise _fail(
            "$.walls",
            f"total wall length {length:.0f} m exceeds {MAX_WALL_LENGTH_M:g} m (limit wall_length)",
        )
    if points is None or len(points) < 3:
        # Walls on one line (or one point) constrain no pose: every frame would be `lost`.
        allv = np.vstack([*polygons, *polylines])
        spread = np.linalg.svd(allv - allv.mean(axis=0), compute_uv=False)
        if len(spread) < 2 or spread[-1] < 1e-3:
            raise _fail("$.walls", "the walls are collinear; a room needs walls in two directions")


def _parse_accuracy(raw: Any) -> MapAccuracy | None:
    """``accuracy``: ``{"xy_m": σ, "theta_rad": σ}``, both finite, ≥ 0 and within the limits."""
    if raw is None:
        return None
    if not isinstance(raw, Mapping) or set(raw) != {"xy_m", "theta_rad"}:
        raise _fail("$.accuracy", 'must be {"xy_m": number, "theta_rad": number}')
    out: list[float] = []
    for key, cap in (("xy_m", MAX_ACCURACY_XY_M), ("theta_rad", MAX_ACCURACY_THETA_RAD)):
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
            raise _fail(f"$.accuracy.{key}", "must be a finite number")
        if not 0.0 <= float(v) <= cap:
            raise _fail(f"$.accuracy.{key}", f"must be between 0 and {cap:g}")
        out.append(float(v))
    return MapAccuracy(out[0], out[1])


def _parse_freeform(doc: Mapping[str, Any]) -> tuple[Mapping[str, Any] | None, Mapping[str, Any]]:
    """``corner_model`` and ``meta``: free-form JSON objects within the nesting and size limits."""
    corner_model = doc.get("corner_model")
    if corner_model is not None and not isinstance(corner_model, Mapping):
        raise _fail("$.corner_model", "must be an object of plain arrays")
    if corner_model is not None:
        check_freeform(corner_model, "$.corner_model")
    meta = doc.get("meta", {})
    if not isinstance(meta, Mapping):
        raise _fail("$.meta", "must be an object")
    check_freeform(meta, "$.meta")
    return corner_model, meta


def parse_room(doc: Any) -> Room:
    """Validate a decoded JSON room document and return a :class:`Room`."""
    if not isinstance(doc, Mapping):
        raise _fail("$", "a room document must be a JSON object")
    name = _parse_name(doc)
    walls = doc.get("walls", [])
    polygons, polylines = _parse_walls(walls)
    landmarks = _parse_landmarks(doc.get("landmarks", []))
    points = _parse_points(doc.get("points"))
    _check_wall_extent(polygons, polylines, points)
    # The costliest check last, once every count and length limit has passed.
    pi = 0
    for i, item in enumerate(walls):
        if not isinstance(item, Mapping):
            polygons[pi] = _check_polygon(polygons[pi], f"$.walls[{i}]")
            pi += 1
    corner_model, meta = _parse_freeform(doc)
    room = Room(
        name=name,
        polygons=tuple(polygons),
        polylines=tuple(polylines),
        landmarks=tuple(landmarks),
        points=points,
        corner_model=corner_model,
        meta=dict(meta),
        accuracy=_parse_accuracy(doc.get("accuracy")),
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
    if room.accuracy is not None:
        doc["accuracy"] = {"xy_m": room.accuracy.xy_m, "theta_rad": room.accuracy.theta_rad}
    if room.corner_model is not None:
        doc["corner_model"] = dict(room.corner_model)
    doc["meta"] = dict(room.meta)
    return doc
