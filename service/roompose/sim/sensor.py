"""The NAV-350 measurement model: one revolution of a (possibly moving) sensor.

What it models, and why:
- every beam is cast from the pose at its own time (a 360° scan lasts 125 ms, so a turning
  vehicle bends straight walls, as in the paper's figures);
- the beam is a cone (20 mm aperture, 5 mrad divergence: diameter = distance x 5 mrad + 20 mm).
  Only beams next to a depth jump in the central ranges are re-cast as a fan of sub-rays; where
  the footprint straddles an edge the return is the echo-weighted blend of the near and far
  surfaces (a mixed pixel) — on continuous surfaces the blend equals the centre to within a mm;
- range noise (Gaussian, default 12 mm), a per-scan range bias, dropouts, minimum and maximum
  range, mm quantisation as on the wire;
- RSSI from reflectivity and incidence (reflector posts return far more than walls);
- the device's own reflector observations and, with >= 3 reflectors seen, its own pose.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from roompose.core.geom import points_into
from roompose.core.types import (
    NAV350_BEAMS,
    NAV350_MAX_RANGE_M,
    NAV350_MIN_RANGE_M,
    NAV350_SCAN_PERIOD_S,
    DevicePose,
    FloatArray,
    ReflectorObservation,
)
from roompose.sim.geometry import (
    REFLECTIVITY_PERSON,
    REFLECTIVITY_REFLECTOR,
    REFLECTIVITY_WALL,
    Scene,
)
from roompose.sim.raycast import RayHits, cast_circles, cast_segments_auto

#: What a beam hit (``SimFrame.hit_kind``).
HIT_NONE, HIT_WALL, HIT_REFLECTOR, HIT_PERSON = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class SensorModel:
    """Parameters of the simulated NAV-350 (SI units)."""

    range_sigma: float = 0.012
    bias_sigma: float = 0.0
    dropout: float = 0.0
    max_range: float = NAV350_MAX_RANGE_M
    min_range: float = NAV350_MIN_RANGE_M
    footprint: bool = True
    mixed_pixels: bool = True
    beams: int = NAV350_BEAMS
    angle_start: float = 0.0
    angle_step: float = 2.0 * math.pi / NAV350_BEAMS
    scan_period: float = NAV350_SCAN_PERIOD_S
    reflector_obs: bool = True
    device_pose_sigma_xy: float = 0.01
    device_pose_sigma_theta: float = 0.002
    reflector_sigma: float = 0.005
    reflector_max_range: float = 35.0
    #: Beam cone: full aperture at the optics (m) and full divergence (rad).
    aperture: float = 0.02
    divergence: float = 0.005
    #: Sub-rays across the footprint of a beam next to a depth jump.
    sub_rays: int = 8
    #: mm quantisation of ranges, as the device sends them.
    quantize: bool = True

    @property
    def time_increment(self) -> float:
        return self.scan_period / self.beams

    def footprint_diameter(self, distance: FloatArray | float) -> FloatArray | float:
        """Beam diameter at ``distance``: distance x divergence + aperture."""
        return distance * self.divergence + self.aperture


@dataclass(frozen=True, slots=True)
class Measurement:
    """One simulated revolution before it is wrapped into a :class:`Scan`."""

    ranges: FloatArray  # NaN = no return
    rssi: FloatArray
    true_ranges: FloatArray  # central ray, noise-free, inf = nothing hit
    mixed: np.ndarray  # footprint straddled a depth jump
    hit_kind: np.ndarray  # HIT_* per beam
    reflectors: tuple[ReflectorObservation, ...]
    device_pose: DevicePose | None


def _reflectivity(kind: np.ndarray) -> FloatArray:
    table = np.array([0.0, REFLECTIVITY_WALL, REFLECTIVITY_REFLECTOR, REFLECTIVITY_PERSON])
    return np.asarray(table[kind])


def _global_id(lm_id: str, ordinal: int) -> int:
    m = re.search(r"(\d+)$", lm_id)
    return int(m.group(1)) if m else ordinal + 1


class _Caster:
    """Casts rays against the scene's segments, reflector posts and the people of one scan."""

    def __init__(self, scene: Scene, people: FloatArray | None) -> None:
        self.segs = scene.segments
        self.refl = scene.circles
        self.people = people  # (n_beams, P, 3) or None
        self.m = len(self.segs)
        self.r = len(self.refl)

    def cast(self, origins: FloatArray, dirs: FloatArray, beam: np.ndarray) -> tuple[RayHits, np.ndarray]:
        """Nearest hits and their kind; ``beam`` picks each ray's people positions."""
        best = cast_segments_auto(origins, dirs, self.segs)
        dist, prim, cos = best.dist, best.prim, best.cos_inc
        kind = np.where(prim >= 0, HIT_WALL, HIT_NONE)
        layers: list[tuple[FloatArray, int, int]] = []
        if self.r:
            layers.append((self.refl, self.m, HIT_REFLECTOR))
        if self.people is not None and self.people.shape[1]:
            layers.append((self.people[beam], self.m + self.r, HIT_PERSON))
        for circles, offset, k in layers:
            h = cast_circles(origins, dirs, circles)
            take = h.dist < dist
            dist = np.where(take, h.dist, dist)
            prim = np.where(take, h.prim + offset, prim)
            cos = np.where(take, h.cos_inc, cos)
            kind = np.where(take, k, kind)
        return RayHits(dist, prim, cos), kind


@dataclass(slots=True)
class _Beams:
    """Per beam (n,): range, primitive hit, cosine of incidence, hit kind, mixed pixel."""

    r: FloatArray
    prim: np.ndarray
    cos: FloatArray
    kind: np.ndarray
    mixed: np.ndarray


def _footprint(caster: _Caster, b: _Beams, ang: FloatArray, dirs: FloatArray, origins: FloatArray,
               true_r: FloatArray, model: SensorModel) -> np.ndarray:
    """Beams whose cone straddles a depth jump: recast as sub-rays across the footprint and
    blended (mixed pixels) or first echo; updates ``b`` and returns the sub-rays' primitives."""
    cand = _jump_candidates(true_r, model)
    if not len(cand):
        return np.zeros(0, dtype=np.int64)
    k = model.sub_rays
    o = (np.arange(k) + 0.5) / k * 2.0 - 1.0  # lateral position across the cone, -1..1
    c_rep = np.repeat(cand, k)
    o_rep = np.tile(o, len(cand))
    a = ang[c_rep] + o_rep * (0.5 * model.divergence)
    d = np.column_stack([np.cos(a), np.sin(a)])
    normal = np.column_stack([-dirs[c_rep, 1], dirs[c_rep, 0]])
    org = origins[c_rep] + normal * (o_rep * 0.5 * model.aperture)[:, None]
    sh, sk = caster.cast(org, d, c_rep)
    sd = sh.dist.reshape(len(cand), k)
    sk2 = sk.reshape(len(cand), k)
    scos = sh.cos_inc.reshape(len(cand), k)
    sprim = sh.prim.reshape(len(cand), k)
    sub_prims = sprim[np.isfinite(sd)]
    fin = np.isfinite(sd)
    any_hit = fin.any(axis=1)
    w = np.where(fin, _reflectivity(sk2) * np.maximum(scos, 0.05), 0.0)
    dmax = np.where(fin, sd, -np.inf).max(axis=1)
    dmin = np.where(fin, sd, np.inf).min(axis=1)
    spread = np.where(any_hit, dmax - dmin, 0.0)
    # A straddle needs two surfaces: one plane seen at grazing incidence spreads the
    # sub-ray ranges too, but it is not a depth jump.
    two = (np.where(fin, sprim, -1).max(axis=1)
           != np.where(fin, sprim, np.iinfo(np.int64).max).min(axis=1))
    straddle = (~fin.all(axis=1) & any_hit) | (
        two & (spread > 0.05 + 0.01 * np.where(any_hit, dmin, 0.0)))
    strongest = np.argmax(w, axis=1)
    rows = np.arange(len(cand))
    if model.mixed_pixels:
        blend = (w * np.where(fin, sd, 0.0)).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-300)
    else:
        blend = dmin  # first echo
    b.r[cand] = np.where(any_hit, blend, np.inf)
    b.prim[cand] = np.where(any_hit, sprim[rows, strongest], -1)
    b.cos[cand] = np.where(any_hit, scos[rows, strongest], 0.0)
    b.kind = b.kind.copy()
    b.kind[cand] = np.where(any_hit, sk2[rows, strongest], HIT_NONE)
    b.mixed[cand] = straddle & any_hit
    return sub_prims


def _device_pose(poses: FloatArray, n_refl: int, model: SensorModel, rng: np.random.Generator) -> DevicePose:
    """The NAV-350's own reflector pose: the true pose at beam 0 with its noise."""
    e = rng.normal(0.0, 1.0, 3)
    return DevicePose(
        x=float(poses[0, 0] + model.device_pose_sigma_xy * e[0]),
        y=float(poses[0, 1] + model.device_pose_sigma_xy * e[1]),
        theta=float(math.remainder(poses[0, 2] + model.device_pose_sigma_theta * e[2], 2 * math.pi)),
        reflectors_used=n_refl,
        mean_deviation=model.device_pose_sigma_xy,
        nav_mode=1,
    )


def measure(scene: Scene, poses: FloatArray, model: SensorModel, rng: np.random.Generator,
            people: FloatArray | None = None) -> Measurement:
    """Simulate one revolution. ``poses`` (beams, 3) is the sensor pose at each beam's time;
    ``people`` (beams, P, 3) the people circles at each beam's time."""
    n = model.beams
    idx = np.arange(n)
    ang = poses[:, 2] + model.angle_start + model.angle_step * idx
    dirs = np.column_stack([np.cos(ang), np.sin(ang)])
    origins = poses[:, :2]
    caster = _Caster(scene, people)
    hits, kind = caster.cast(origins, dirs, idx)
    true_r = hits.dist
    b = _Beams(true_r.copy(), hits.prim.copy(), hits.cos_inc.copy(), kind, np.zeros(n, dtype=bool))
    sub_prims = np.zeros(0, dtype=np.int64)
    if model.footprint and model.sub_rays > 1:
        sub_prims = _footprint(caster, b, ang, dirs, origins, true_r, model)

    # Noise, bias, dropouts and the device's range window.
    bias = rng.normal(0.0, model.bias_sigma) if model.bias_sigma > 0 else 0.0
    noise = rng.normal(0.0, model.range_sigma, n) if model.range_sigma > 0 else np.zeros(n)
    meas = b.r + bias + noise
    drop = rng.random(n) < model.dropout if model.dropout > 0 else np.zeros(n, dtype=bool)
    valid = np.isfinite(meas) & (meas >= model.min_range) & (meas <= model.max_range) & ~drop
    if model.quantize:
        # Whole millimetres, scaled exactly as a decoder scales them back (bit-identical).
        meas = np.round(meas * 1000.0) * 1e-3
    ranges = np.where(valid, meas, np.nan)
    kind = np.where(valid, b.kind, HIT_NONE)

    # RSSI: reflectivity x incidence, falling with distance; a little speckle.
    with np.errstate(invalid="ignore"):
        base = _reflectivity(kind) * (0.3 + 0.7 * b.cos) * 400.0 / (1.0 + 0.08 * np.nan_to_num(ranges))
    rssi = np.where(valid, np.clip(np.round(base * rng.normal(1.0, 0.03, n)), 1, 65535), 0.0)

    refl: tuple[ReflectorObservation, ...] = ()
    dev: DevicePose | None = None
    if model.reflector_obs and caster.r:
        refl = _reflector_observations(scene, poses, b.prim, true_r, sub_prims, caster.m, model, rng)
        if len(refl) >= 3:
            dev = _device_pose(poses, len(refl), model, rng)
    return Measurement(ranges, rssi, true_r, b.mixed, kind, refl, dev)


def _jump_candidates(r: FloatArray, model: SensorModel) -> np.ndarray:
    """Beams whose footprint may straddle a depth jump between neighbouring central rays."""
    n = len(r)
    circular = abs(n * model.angle_step - 2.0 * math.pi) < 1e-6
    r2 = np.roll(r, -1)
    fin, fin2 = np.isfinite(r), np.isfinite(r2)
    near = np.where(fin & fin2, np.minimum(r, r2), np.where(fin, r, r2))
    with np.errstate(invalid="ignore"):
        jump = (fin != fin2) | (fin & fin2 & (np.abs(r - r2) > 0.03 + 0.01 * near))
    if not circular:
        jump[-1] = False
    j = np.flatnonzero(jump)
    if len(j) == 0:
        return j
    # The cone's half-width in beams at the nearer surface (wide at short range).
    half = 0.5 * (model.divergence + model.aperture / np.maximum(near[j], model.min_range))
    w = np.ceil(half / model.angle_step).astype(np.int64) + 1
    # The jump lies between beams j and j+1: cover j-w .. j+1+w.
    reps = 2 * w + 2
    base = np.repeat(j - w, reps)
    c = base + np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps)
    c = np.mod(c, n) if circular else c[(c >= 0) & (c < n)]
    return np.unique(c)


def _reflector_observations(scene: Scene, poses: FloatArray, prim: np.ndarray, true_r: FloatArray,
                            sub_prims: np.ndarray, m: int, model: SensorModel,
                            rng: np.random.Generator) -> tuple[ReflectorObservation, ...]:
    n_ref = len(scene.circles)
    rid = prim - m
    on = (rid >= 0) & (rid < n_ref) & (true_r <= model.reflector_max_range)
    seen = np.zeros(n_ref, dtype=bool)
    seen[rid[on]] = True
    sub = sub_prims - m
    sub = sub[(sub >= 0) & (sub < n_ref)]
    seen[sub] = True
    obs: list[ReflectorObservation] = []
    beams = np.flatnonzero(on)
    for local, j in enumerate(np.flatnonzero(seen)):
        hit_beams = beams[rid[beams] == j]
        cx, cy, cr = scene.circles[j]
        if len(hit_beams):
            b = int(hit_beams[len(hit_beams) // 2])
        else:  # seen by sub-rays only: the beam pointing at it
            p0 = poses[0]
            rel = math.atan2(cy - p0[1], cx - p0[0]) - p0[2] - model.angle_start
            b = round(rel / model.angle_step) % len(poses)
        if math.hypot(cx - poses[b, 0], cy - poses[b, 1]) > model.reflector_max_range:
            continue
        local_xy = points_into(poses[b], np.array([[cx, cy]]))[0]
        e = rng.normal(0.0, model.reflector_sigma, 2)
        xs = local_xy[0] + e[0]
        ys = local_xy[1] + e[1]
        obs.append(ReflectorObservation(
            x=float(xs), y=float(ys), distance=float(math.hypot(xs, ys)),
            bearing=float(math.atan2(ys, xs)), global_id=_global_id(scene.reflector_ids[j], int(j)),
            local_id=local, quality=100, size=float(2 * cr),
        ))
    return tuple(obs)
