"""CARMEN laser logs (plain or .gz): ``FLASER`` scans with their logged poses, ``ODOM`` odometry.

Lines read (everything else is skipped):

- ``PARAM name value …``: the log's own configuration; the front laser's ``…_resolution`` and
  ``…_fov`` (see :func:`beam_geometry`) and ``…_flipped`` decide the beam angles.
- ``FLASER n r_1 … r_n x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_ts``:
  n beams over the front laser's field of view (180° unless the log says otherwise) starting
  at −fov/2 from the robot's heading, ranges in metres, readings ≥ 50 m mean no return.
- ``ODOM x y theta tv rv accel ipc_timestamp hostname logger_ts``: the base's cumulative
  odometry pose (its own frame) with translational / rotational velocity.

Beam spacing: an odd beam count (181, 361) spans the field inclusively, −90°…+90° in steps of
180°/(n−1); an even one (180, 360) steps 180°/n from −90° (the last beam at +89° / +89.5°),
as CARMEN's own ``carmen_laser_get_angle_increment`` does. A log that states its resolution
or field of view is read by that instead. docs/realdata.md has the sharpness check per log.

In the SLAM-*corrected* logs (the ones in ``shared/data/carmen``) ``x y theta`` hold the
corrected pose, and so do FLASER's odom fields and the ``ODOM`` lines: they are exposed here
for what they are, but they are not wheel odometry and benchmarks must not use them as such.
Some of those logs carry no usable clock either (every stamp equal, or 0); see
:func:`stamps_increase`. The time per beam is unknown, so ``time_increment`` is 0 (no de-skew).
"""

from __future__ import annotations

import gzip
import math
import os
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from roompose.core.types import Pose2D, Scan
from roompose.errors import RecordingError

#: Readings at or beyond this range are "no return" in CARMEN logs.
NO_RETURN_M = 50.0
FIELD_OF_VIEW = math.pi

# The front laser's parameters as CARMEN versions spell them (laser module, robot module).
_PARAM_KEY = re.compile(r"^(?:laser|robot)_front_?laser_(resolution|fov|flipped)$")


@dataclass(frozen=True, slots=True)
class BeamGeometry:
    """Where a log's beams point: beam i at ``angle_start + i * angle_step`` (radians)."""

    beams: int
    angle_start: float
    angle_step: float
    flipped: bool  # beams logged clockwise (the reader reverses them)
    source: str  # how it was decided, e.g. "beam count 181: 180°/(n-1)"

    @property
    def inclusive(self) -> bool:
        """True when the first and last beams sit symmetrically on the field's two edges."""
        last = self.angle_start + (self.beams - 1) * self.angle_step
        return abs(last + self.angle_start) < 0.01 * self.angle_step


@dataclass(frozen=True, slots=True)
class OdomSample:
    """One odometry reading: a cumulative pose in the odometry's own frame at ``stamp_ms``.

    ``tv`` / ``rv`` are the logged translational (m/s) and rotational (rad/s) velocities, NaN
    when the line does not carry them (FLASER's odom fields). ``source`` is ``"ODOM"`` or
    ``"FLASER"``.
    """

    stamp_ms: int
    x: float
    y: float
    theta: float
    tv: float = math.nan
    rv: float = math.nan
    source: str = "ODOM"

    def pose(self) -> Pose2D:
        return Pose2D(self.x, self.y, self.theta)


@dataclass(frozen=True, slots=True)
class FlaserRecord:
    """One FLASER line: the scan, the logged (in corrected logs: corrected) pose, the odom fields."""

    scan: Scan
    pose: Pose2D
    odom: OdomSample
    lineno: int = 0


def _open_text(path: str | os.PathLike[str]) -> TextIO:
    p = Path(path)
    with open(p, "rb") as f:
        magic = f.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(p, "rt", encoding="ascii", errors="replace")
    return open(p, encoding="ascii", errors="replace")


def _angle(value: str, *, degrees_above: float) -> float | None:
    """A parameter angle in radians; values above ``degrees_above`` are taken as degrees."""
    try:
        v = float(value)
    except ValueError:
        return None
    if not math.isfinite(v) or v <= 0.0:
        return None
    return math.radians(v) if v > degrees_above else v


def laser_params(params: Mapping[str, str]) -> dict[str, str]:
    """The front laser's geometry parameters of ``params`` as ``{resolution|fov|flipped: value}``."""
    out: dict[str, str] = {}
    for key, value in params.items():
        m = _PARAM_KEY.match(key)
        if m:
            out.setdefault(m.group(1), value)
    return out


def beam_geometry(n: int, params: Mapping[str, str] | None = None) -> BeamGeometry:
    """The beam angles of an n-beam FLASER scan, from the log's parameters where it has them.

    - ``…_resolution`` (degrees, or radians when < 0.1): the step; the first beam at −fov/2.
    - ``…_fov`` (radians, or degrees when > 2π) without a resolution: an odd n spans it
      inclusively (fov/(n−1)), an even n steps fov/n.
    - neither: the same rule over 180°.
    """
    lp = laser_params(params or {})
    flipped = lp.get("flipped", "0").strip().lower() in ("1", "on", "true", "yes")
    fov = _angle(lp["fov"], degrees_above=2.0 * math.pi + 1e-3) if "fov" in lp else None
    res = _angle(lp["resolution"], degrees_above=0.1) if "resolution" in lp else None
    span = fov if fov is not None else FIELD_OF_VIEW
    if res is not None and n > 1:
        return BeamGeometry(n, -0.5 * span, res, flipped,
                            f"resolution parameter {math.degrees(res):g}°")
    how = "field-of-view parameter" if fov is not None else f"beam count {n}"
    if n % 2 == 1 and n > 1:
        return BeamGeometry(n, -0.5 * span, span / (n - 1), flipped,
                            f"{how}: {math.degrees(span):g}°/(n-1)")
    return BeamGeometry(n, -0.5 * span, span / max(n, 1), flipped, f"{how}: {math.degrees(span):g}°/n")


def parse_param(line: str) -> tuple[str, str] | None:
    """``PARAM name value …`` → (name, value); None for any other or incomplete line."""
    parts = line.split()
    if len(parts) < 3 or parts[0] != "PARAM":
        return None
    return parts[1], parts[2]


def _wrap(theta: float) -> float:
    return math.remainder(theta, 2.0 * math.pi) if math.isfinite(theta) else theta


def _stamp_ms(text: str) -> int:
    v = float(text)
    return round(v * 1000.0) if math.isfinite(v) else 0


def parse_odom(line: str) -> OdomSample | None:
    """``ODOM x y theta tv rv accel ts host logger_ts`` → OdomSample; None for other lines.

    Raises ValueError if the line is malformed (fewer than x y theta tv rv accel ts, or a
    field that is not a number). Non-finite values are passed on (the localizer rejects them).
    """
    parts = line.split()
    if not parts or parts[0] != "ODOM":
        return None
    if len(parts) < 8:
        raise ValueError(f"ODOM line with {len(parts) - 1} fields (x y theta tv rv accel ts needed)")
    x, y, th, tv, rv = (float(v) for v in parts[1:6])
    float(parts[6])  # accel: checked, not kept
    return OdomSample(_stamp_ms(parts[7]), x, y, _wrap(th), tv, rv, "ODOM")


def parse_flaser_record(
    line: str, params: Mapping[str, str] | None = None, lineno: int = 0
) -> FlaserRecord | None:
    """One FLASER line → FlaserRecord; None for any other line. Raises ValueError if malformed."""
    parts = line.split()
    if not parts or parts[0] != "FLASER":
        return None
    n = int(parts[1])
    if n < 2 or len(parts) < 2 + n + 3:
        raise ValueError(f"FLASER line with {len(parts)} fields for {n} beams")
    r = np.array(parts[2 : 2 + n], dtype=np.float64)
    x, y, th = (float(v) for v in parts[2 + n : 5 + n])
    if len(parts) >= 8 + n:
        ox, oy, oth = (float(v) for v in parts[5 + n : 8 + n])
    else:
        ox, oy, oth = math.nan, math.nan, math.nan
    stamp = _stamp_ms(parts[8 + n]) if len(parts) > 8 + n else 0
    r[~np.isfinite(r) | (r >= NO_RETURN_M) | (r <= 0.0)] = np.nan
    geo = beam_geometry(n, params)
    if geo.flipped:
        r = r[::-1].copy()
    scan = Scan(
        ranges=r,
        angle_start=geo.angle_start,
        angle_step=geo.angle_step,
        stamp_ms=stamp,
        time_increment=0.0,
        range_min=0.05,
        range_max=NO_RETURN_M - 1e-6,
    )
    odom = OdomSample(stamp, ox, oy, _wrap(oth), source="FLASER")
    return FlaserRecord(scan, Pose2D(x, y, _wrap(th)), odom, lineno)


def parse_flaser(line: str, params: Mapping[str, str] | None = None) -> tuple[Scan, Pose2D] | None:
    """One FLASER line → (Scan, pose); None for any other line. Raises ValueError if malformed."""
    rec = parse_flaser_record(line, params)
    return None if rec is None else (rec.scan, rec.pose)


def iter_carmen(
    path: str | os.PathLike[str], *, odometry: bool = True, max_scans: int | None = None
) -> Iterator[FlaserRecord | OdomSample]:
    """FLASER records and (with ``odometry``) ODOM samples in file order.

    PARAM lines seen so far decide the beam geometry of the FLASER lines after them. Stops
    after ``max_scans`` FLASER lines when given. A malformed FLASER or ODOM line raises
    RecordingError naming the file and line; so does a log without any FLASER line.
    """
    name = Path(path).name
    params: dict[str, str] = {}
    count = 0
    with _open_text(path) as f:
        for lineno, line in enumerate(f, 1):
            head = line[:6]
            try:
                if head.startswith("FLASER"):
                    rec = parse_flaser_record(line, params, lineno)
                    if rec is None:  # e.g. "FLASERX": not ours
                        continue
                    count += 1
                    yield rec
                    if max_scans is not None and count >= max_scans:
                        return
                elif head.startswith("ODOM"):
                    if odometry and (od := parse_odom(line)) is not None:
                        yield od
                elif head.startswith("PARAM"):
                    kv = parse_param(line)
                    if kv is not None:
                        params.setdefault(kv[0], kv[1])
            except (ValueError, IndexError) as exc:
                kind = line.split(maxsplit=1)[0] if line.split() else "?"
                raise RecordingError(f"{name}:{lineno}: bad {kind} line ({exc})") from None
    if count == 0:
        raise RecordingError(f"{name} holds no FLASER lines")


def read_carmen_records(
    path: str | os.PathLike[str], max_scans: int | None = None
) -> Iterator[FlaserRecord]:
    """Every FLASER record (scan, logged pose, odom fields), in file order."""
    for item in iter_carmen(path, odometry=False, max_scans=max_scans):
        if isinstance(item, FlaserRecord):
            yield item


def read_carmen(
    path: str | os.PathLike[str], max_scans: int | None = None
) -> Iterator[tuple[Scan, Pose2D]]:
    """Every FLASER scan with its logged pose, in file order."""
    for rec in read_carmen_records(path, max_scans):
        yield rec.scan, rec.pose


def read_params(path: str | os.PathLike[str], max_lines: int = 20_000) -> dict[str, str]:
    """The PARAM lines of a log (first value of each name), from its first ``max_lines`` lines."""
    params: dict[str, str] = {}
    with _open_text(path) as f:
        for k, line in enumerate(f):
            if k >= max_lines:
                break
            if line.startswith("PARAM"):
                kv = parse_param(line)
                if kv is not None:
                    params.setdefault(kv[0], kv[1])
    return params


def read_odometry(path: str | os.PathLike[str]) -> list[OdomSample]:
    """The log's ``ODOM`` lines, in file order (empty when it has none)."""
    out: list[OdomSample] = []
    with _open_text(path) as f:
        for lineno, line in enumerate(f, 1):
            if line.startswith("ODOM"):
                try:
                    od = parse_odom(line)
                except (ValueError, IndexError) as exc:
                    raise RecordingError(f"{Path(path).name}:{lineno}: bad ODOM line ({exc})") from None
                if od is not None:
                    out.append(od)
    return out


def has_odom_lines(path: str | os.PathLike[str]) -> bool:
    """True when the log has at least one ``ODOM`` line (reads up to the first one)."""
    with _open_text(path) as f:
        return any(line.startswith("ODOM ") for line in f)


def scans_with_odometry(
    path: str | os.PathLike[str], source: str = "auto", max_scans: int | None = None
) -> Iterator[tuple[Scan, list[OdomSample]]]:
    """Each scan with the odometry samples to take in before localizing it, in file order.

    ``source``: ``"odom"`` the ``ODOM`` lines, ``"flaser"`` each FLASER line's own odom fields,
    ``"auto"`` the ODOM lines when the log has any, else the FLASER fields, ``"none"`` nothing.
    With ODOM lines a scan is held back until the first sample at or after its stamp has been
    read (or the next scan comes), so a buffer can interpolate to the scan's stamp instead of
    extrapolating. Every sample is handed on exactly once, in file order.
    """
    if source not in ("auto", "odom", "flaser", "none"):
        raise ValueError(f"unknown odometry source {source!r}")
    if source == "auto":
        source = "odom" if has_odom_lines(path) else "flaser"
    if source in ("flaser", "none"):
        for rec in read_carmen_records(path, max_scans):
            od = rec.odom
            ok = source == "flaser" and all(math.isfinite(v) for v in (od.x, od.y, od.theta))
            yield rec.scan, [od] if ok else []
        return
    pending: list[OdomSample] = []
    held: Scan | None = None
    done = 0
    for item in iter_carmen(path, odometry=True):
        if isinstance(item, OdomSample):
            pending.append(item)
            if held is not None and item.stamp_ms >= held.stamp_ms:
                yield held, pending
                held, pending, done = None, [], done + 1
        else:
            if held is not None:
                yield held, pending
                pending, done = [], done + 1
            held = item.scan
        if max_scans is not None and done >= max_scans:
            return
    if held is not None:
        yield held, pending


def stamps_increase(stamps: Iterable[int]) -> bool:
    """True when the stamps strictly increase (several corrected logs repeat one stamp or 0)."""
    prev: int | None = None
    for s in stamps:
        if prev is not None and s <= prev:
            return False
        prev = s
    return True


def is_carmen(path: str | os.PathLike[str]) -> bool:
    """True when the file looks like a CARMEN log (by name or by its first text lines)."""
    name = Path(path).name.lower()
    if name.endswith((".log", ".log.gz", ".clf", ".clf.gz")):
        return True
    try:
        with _open_text(path) as f:
            head = f.read(4096)
    except (OSError, EOFError, UnicodeError):
        return False
    return any(ln.startswith(("FLASER", "ODOM", "PARAM", "# message")) for ln in head.splitlines())
