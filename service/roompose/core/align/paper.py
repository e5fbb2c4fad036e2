"""The paper's alignment of one frame to the reference room: brute force, Monte Carlo, SGD.

The error of a candidate pose is, intuitively, "the distance from each frame point to the
nearest reference-room point". What to compare is the paper's *intriguing factor*; the choices
made here (docs/paper-method.md explains them):

- frame → reference, never reference → frame: a frame sees only part of the room, so
  penalising reference points the frame cannot see would pull the pose towards the occluder;
- point-to-*line*, not point-to-point: the distance to the nearest reference point depends on
  how densely the reference was sampled (up to half the spacing), the distance to the local
  tangent line of that point does not;
- truncated: returns that are not part of the room (people, open doors) cost at most
  ``cap``², so they cannot drag the pose.

The error is ``E = mean(min(r², cap²))`` and is reported as ``sqrt(E)`` in metres. A
precomputed grid over the reference room (:class:`ReferenceField`, the paper's distance
transform) stores, per cell, the tangent line of the nearest reference point, so a lookup is
one gather and the residual stays exact inside a cell.

Every optimiser returns the pose, its error and the error profiles through the optimum along
x, y and theta; the covariance comes from the curvature of the error surface there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from roompose.core.geom import inv_sym3, scatter_normals, solve_sym3, sym3, transform_points
from roompose.core.types import FloatArray, wrap_angle

#: Cells further than this from every reference point have no tangent line: their residual is
#: the (approximate) distance to the nearest reference point instead.
NEAR_M = 0.15
#: Residual assigned to points outside the field.
OUTSIDE_M = 10.0


@dataclass(frozen=True)
class ReferenceField:
    """Nearest-tangent-line grid of a reference room.

    ``table`` is (h·w, 3) float32 of ``nx, ny, c``: the residual of a world point p in that cell
    is ``|nx·px + ny·py − c|``. Far cells store ``n = 0, c = −distance``.

    Not ``fields.RoomField`` on purpose: the paper's error is defined on the line *of the
    cell* (a moment-averaged tangent per occupied cell, float32 so the brute force's
    262,144-pose gather stays memory-light), while the tracker's field keeps one exact
    feature per wall segment or survey point and indexes it. Both estimate normals with
    ``geom.scatter_normals``.
    """

    table: NDArray[np.float32]
    origin: tuple[float, float]
    res: float
    shape: tuple[int, int]  # (h, w)
    points: FloatArray  # (m, 2) reference points the field was built from
    normals: FloatArray  # (m, 2) their unit normals
    sigma: FloatArray  # (m,) their spread (0 for drawn walls)

    def lookup(self, xy: FloatArray) -> FloatArray:
        """Residual |n·p − c| of world points ``xy`` (..., 2) → (...)."""
        h, w = self.shape
        fx = (xy[..., 0] - self.origin[0]) / self.res
        fy = (xy[..., 1] - self.origin[1]) / self.res
        ix = np.floor(fx).astype(np.int64)
        iy = np.floor(fy).astype(np.int64)
        inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        flat = np.where(inside, iy * w + ix, 0)
        rows = self.table[flat]
        r = np.abs(rows[..., 0] * xy[..., 0] + rows[..., 1] * xy[..., 1] - rows[..., 2])
        return np.where(inside, r, OUTSIDE_M)

    def lines(self, xy: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        """Normals (n, 2), offsets (n,) and a has-line mask of the cells holding ``xy`` (n, 2)."""
        h, w = self.shape
        ix = np.floor((xy[:, 0] - self.origin[0]) / self.res).astype(np.int64)
        iy = np.floor((xy[:, 1] - self.origin[1]) / self.res).astype(np.int64)
        inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        rows = self.table[np.where(inside, iy * w + ix, 0)].astype(np.float64)
        has = inside & ((rows[:, 0] != 0.0) | (rows[:, 1] != 0.0))
        return rows[:, :2], rows[:, 2], has


def _cell_moments(
    points: FloatArray, res: float, origin: tuple[float, float], shape: tuple[int, int]
) -> tuple[NDArray[np.int64], list[FloatArray]]:
    """Flat cell index of every point and the per-cell sums n, x, y, xx, xy, yy (coordinates
    relative to the grid centre; float64 keeps centimetre variances exact at room scale)."""
    h, w = shape
    ix = np.clip(((points[:, 0] - origin[0]) / res).astype(np.int64), 0, w - 1)
    iy = np.clip(((points[:, 1] - origin[1]) / res).astype(np.int64), 0, h - 1)
    flat = iy * w + ix
    dx = points[:, 0] - (origin[0] + 0.5 * w * res)
    dy = points[:, 1] - (origin[1] + 0.5 * h * res)
    sums = [np.bincount(flat, minlength=h * w).astype(np.float64)]
    for val in (dx, dy, dx * dx, dx * dy, dy * dy):
        sums.append(np.asarray(np.bincount(flat, weights=val, minlength=h * w), dtype=np.float64))
    return flat, sums


def _normal_image(sums: list[FloatArray], shape: tuple[int, int], window: int) -> FloatArray:
    """Unit normal (h·w, 2) of the point scatter in a (2·window+1)² cell neighbourhood."""
    size = 2 * window + 1
    m = [ndimage.uniform_filter(v.reshape(shape), size=size, mode="constant").ravel() for v in sums]
    n = np.maximum(m[0], 1e-12)
    mx, my = m[1] / n, m[2] / n
    sxx = m[3] / n - mx * mx
    sxy = m[4] / n - mx * my
    syy = m[5] / n - my * my
    return scatter_normals(sxx, sxy, syy)


def estimate_normals(
    points: FloatArray, res: float, origin: tuple[float, float], shape: tuple[int, int],
    window: int = 2,
) -> FloatArray:
    """Per-point normals from the second moments of the points around each point: moments per
    grid cell, box-filtered over a (2·window+1)² neighbourhood — a few image filters whatever
    the number of neighbours."""
    flat, sums = _cell_moments(points, res, origin, shape)
    return np.asarray(_normal_image(sums, shape, window)[flat])


def _field_grid(
    pts: FloatArray,
    res: float,
    margin: float,
    bounds: tuple[float, float, float, float] | None,
    max_cells: int,
) -> tuple[tuple[float, float], float, tuple[int, int]]:
    """The field's grid: origin (m), cell size (m; coarsened to stay within ``max_cells``) and
    shape (h, w) covering ``bounds`` (default: the points' extent) plus ``margin``."""
    if bounds is None:
        lo = pts.min(axis=0) - margin
        hi = pts.max(axis=0) + margin
    else:
        lo = np.array(bounds[:2]) - margin
        hi = np.array(bounds[2:]) + margin
    ext = hi - lo
    res = max(res, math.sqrt(float(ext[0] * ext[1]) / max_cells))
    w = math.ceil(float(ext[0]) / res) + 1
    h = math.ceil(float(ext[1]) / res) + 1
    return (float(lo[0]), float(lo[1])), res, (h, w)


def build_field(
    points: FloatArray,
    normals: FloatArray | None = None,
    sigma: FloatArray | None = None,
    *,
    res: float = 0.02,
    margin: float = 1.0,
    bounds: tuple[float, float, float, float] | None = None,
    max_cells: int = 4_000_000,
) -> ReferenceField:
    """Rasterise reference points (m, 2) into a :class:`ReferenceField`.

    ``normals`` may be given (drawn walls); otherwise they are estimated from the points. The
    nearest reference cell of every grid cell comes from one Euclidean distance transform.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        raise ValueError("a reference field needs at least one point")
    origin, res, (h, w) = _field_grid(pts, res, margin, bounds, max_cells)
    sig = np.zeros(len(pts)) if sigma is None else np.asarray(sigma, dtype=np.float64)
    flat, sums = _cell_moments(pts, res, origin, (h, w))
    cnt = sums[0]
    occ = cnt > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        qx = sums[1] / cnt + (origin[0] + 0.5 * w * res)
        qy = sums[2] / cnt + (origin[1] + 0.5 * h * res)
    if normals is None:
        cell_n = _normal_image(sums, (h, w), 2)
        nrm = cell_n[flat]
        cnx, cny = cell_n[:, 0], cell_n[:, 1]
    else:
        nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 2)
        # One line per occupied cell: the sign-free (doubled-angle) mean of its normals.
        c2 = np.bincount(flat, weights=nrm[:, 0] ** 2 - nrm[:, 1] ** 2, minlength=h * w)
        s2 = np.bincount(flat, weights=2.0 * nrm[:, 0] * nrm[:, 1], minlength=h * w)
        ang = 0.5 * np.arctan2(s2, c2)
        cnx, cny = np.cos(ang), np.sin(ang)

    dist, (niy, nix) = ndimage.distance_transform_edt(
        ~occ.reshape(h, w), return_distances=True, return_indices=True
    )
    near = (niy * w + nix).ravel()
    dist_m = dist.ravel() * res
    tx, ty = cnx[near], cny[near]
    c = tx * qx[near] + ty * qy[near]
    far = dist_m > NEAR_M
    table = np.empty((h * w, 3), dtype=np.float32)
    table[:, 0] = np.where(far, 0.0, tx)
    table[:, 1] = np.where(far, 0.0, ty)
    table[:, 2] = np.where(far, -dist_m, c)
    return ReferenceField(table, origin, float(res), (h, w), pts, nrm, sig)


def sample_segments(segments: FloatArray, spacing: float = 0.01) -> tuple[FloatArray, FloatArray]:
    """Points every ``spacing`` metres along segments (m, 4) and their exact unit normals."""
    if len(segments) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    a, b = segments[:, :2], segments[:, 2:]
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length > 1e-9
    a, d, length = a[keep], d[keep], length[keep]
    k = np.maximum(1, np.ceil(length / spacing).astype(np.int64))
    seg = np.repeat(np.arange(len(a)), k)
    start = np.cumsum(k) - k
    t = (np.arange(int(k.sum())) - np.repeat(start, k) + 0.5) / np.repeat(k, k)
    pts = a[seg] + d[seg] * t[:, None]
    u = d / length[:, None]
    nrm = np.column_stack([-u[:, 1], u[:, 0]])[seg]
    return pts, nrm


# --------------------------------------------------------------------------------------------
# Error of many poses at once.


def pose_errors(
    field: ReferenceField, pts: FloatArray, poses: FloatArray, cap: float, chunk_elems: int = 1 << 16
) -> FloatArray:
    """Truncated mean squared residual E of each pose (P, 3) for sensor-frame points (n, 2)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    n = len(pts)
    out = np.empty(len(poses))
    if n == 0:
        out.fill(cap * cap)
        return out
    step = max(1, chunk_elems // n)
    cap2 = np.float32(cap * cap)
    h, w = field.shape
    # Grid units, float32: the hot loop of the brute force is memory bound. Out-of-grid points
    # are clamped onto the border cells, which are far from every wall (margin) and so cost cap².
    inv = np.float32(1.0 / field.res)
    px = pts[:, 0].astype(np.float32)
    py = pts[:, 1].astype(np.float32)
    nxt = np.ascontiguousarray(field.table[:, 0])
    nyt = np.ascontiguousarray(field.table[:, 1])
    ct = np.ascontiguousarray(field.table[:, 2])
    ox, oy = np.float32(field.origin[0]), np.float32(field.origin[1])
    for s in range(0, len(poses), step):
        pc = poses[s : s + step]
        # Every pose of the chunk at once, in float32: the brute force's flat kernel, so the
        # batch rotation is an outer product here, not a geom call per pose.
        c = np.cos(pc[:, 2]).astype(np.float32)[:, None]
        si = np.sin(pc[:, 2]).astype(np.float32)[:, None]
        wx = c * px - si * py + pc[:, 0:1].astype(np.float32)
        wy = si * px + c * py + pc[:, 1:2].astype(np.float32)
        ix = np.clip(((wx - ox) * inv).astype(np.int32), 0, w - 1)
        iy = np.clip(((wy - oy) * inv).astype(np.int32), 0, h - 1)
        flat = iy * np.int32(w) + ix
        r = nxt[flat] * wx + nyt[flat] * wy - ct[flat]
        np.multiply(r, r, out=r)
        np.minimum(r, cap2, out=r)
        out[s : s + step] = r.mean(axis=1, dtype=np.float64)
    return out


def residuals(field: ReferenceField, pts: FloatArray, pose: FloatArray) -> FloatArray:
    """Per-point residual (metres) of sensor-frame points at one pose."""
    return field.lookup(transform_points(pose, pts))


# --------------------------------------------------------------------------------------------
# Results, profiles and covariance.


@dataclass
class AlignResult:
    """One optimiser's answer.

    ``error`` is sqrt(E) in metres at ``pose``; ``profiles`` maps ``"x"``, ``"y"``, ``"theta"``
    to (offsets, errors) arrays through the optimum (the paper's ±1–2 cm profiles);
    ``surface`` is the optimiser's own error surface (the brute-force grid, the Monte Carlo
    samples as (k, 4) pose+E, or the SGD trajectory as (k, 4)).
    """

    pose: FloatArray
    error: float
    covariance: FloatArray
    inlier_ratio: float
    evaluations: int
    method: str
    profiles: dict[str, tuple[FloatArray, FloatArray]] = field(default_factory=dict)
    surface: FloatArray | None = None
    at_edge: bool = False


def subsample(pts: FloatArray, max_points: int) -> FloatArray:
    """Evenly spaced subset along the beam order (keeps the geometry spread of the scan)."""
    if len(pts) <= max_points:
        return pts
    idx = np.linspace(0, len(pts) - 1, max_points).round().astype(np.int64)
    return pts[idx]


def _quadratic_refine(
    field: ReferenceField, pts: FloatArray, pose: FloatArray, steps: FloatArray, cap: float
) -> tuple[FloatArray, FloatArray, int]:
    """Fit a full quadratic to E on a 3×3×3 stencil around ``pose``; Newton step (clipped to one
    stencil step) and the 3×3 Hessian of E."""
    g = np.array([-1.0, 0.0, 1.0])
    ox, oy, ot = np.meshgrid(g, g, g, indexing="ij")
    u = np.column_stack([ox.ravel(), oy.ravel(), ot.ravel()])  # in stencil units
    cand = pose[None, :] + u * steps[None, :]
    e = pose_errors(field, pts, cand, cap)
    # E ≈ a + bᵀu + ½ uᵀAu, least squares over the 27 samples.
    cols = [np.ones(27), u[:, 0], u[:, 1], u[:, 2],
            0.5 * u[:, 0] ** 2, 0.5 * u[:, 1] ** 2, 0.5 * u[:, 2] ** 2,
            u[:, 0] * u[:, 1], u[:, 0] * u[:, 2], u[:, 1] * u[:, 2]]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), e, rcond=None)
    b = coef[1:4]
    a = np.array([[coef[4], coef[7], coef[8]], [coef[7], coef[5], coef[9]], [coef[8], coef[9], coef[6]]])
    # Newton step where the fitted quadratic is a bowl; otherwise the best sample.
    du = solve_sym3(sym3(a), (-float(b[0]), -float(b[1]), -float(b[2])))
    if du is not None and np.linalg.eigvalsh(a).min() > 0:
        best = pose + np.clip(np.array(du), -1.0, 1.0) * steps
    else:
        best = cand[int(np.argmin(e))].copy()
    hess = a / np.outer(steps, steps)
    return best, hess, 27


def _profiles(
    field: ReferenceField, pts: FloatArray, pose: FloatArray, cap: float,
    half_xy: float = 0.02, half_theta: float = math.radians(0.5), k: int = 21,
) -> dict[str, tuple[FloatArray, FloatArray]]:
    out: dict[str, tuple[FloatArray, FloatArray]] = {}
    for axis, name, half in ((0, "x", half_xy), (1, "y", half_xy), (2, "theta", half_theta)):
        offs = np.linspace(-half, half, k)
        cand = np.repeat(pose[None, :], k, axis=0)
        cand[:, axis] += offs
        out[name] = (offs, np.sqrt(pose_errors(field, pts, cand, cap)))
    return out


def _finish(
    field: ReferenceField, pts_all: FloatArray, pts_opt: FloatArray, pose: FloatArray,
    steps: FloatArray, cap: float, method: str, evaluations: int, surface: FloatArray | None,
    refine: bool = True, at_edge: bool = False,
) -> AlignResult:
    """Sub-step refinement, profiles and covariance shared by all optimisers."""
    hess = None
    if refine:
        # The sub-step refinement and the Hessian use every point: 27 evaluations are cheap
        # next to the grid, and the subsample's noise would otherwise set the precision. A
        # sample a few steps from the optimum (Monte Carlo) needs a few rounds to get there.
        for _ in range(4):
            new, hess, ev = _quadratic_refine(field, pts_all, pose, steps, cap)
            evaluations += ev
            moved = np.abs((new - pose) / steps).max()
            pose = new
            if moved < 0.5:
                break
    pose = pose.copy()
    pose[2] = wrap_angle(float(pose[2]))
    r = residuals(field, pts_all, pose)
    inl = r < cap
    n_in = int(inl.sum())
    e = float(np.minimum(r * r, cap * cap).mean()) if len(r) else cap * cap
    sigma2 = float((r[inl] ** 2).mean()) if n_in else cap * cap
    # Covariance from the curvature of E at the optimum: with E = mean r², its Hessian is
    # 2/n·JᵀJ, and the least-squares covariance σ²(JᵀJ)⁻¹ becomes 2σ²/n·H⁻¹. The stencil
    # Hessian of the (subsampled) optimiser points is used; its scale does not depend on n.
    cov = np.diag([1e-2, 1e-2, 1e-3])
    if hess is None:
        _, hess, ev = _quadratic_refine(field, pts_all, pose, steps, cap)
        evaluations += ev
    hess_inv = inv_sym3(hess, rel_tol=0.0) if n_in >= 3 else None
    if hess_inv is not None and np.linalg.eigvalsh(hess).min() > 0:
        cov = 2.0 * sigma2 / n_in * hess_inv
        cov = 0.5 * (cov + cov.T)
    prof = _profiles(field, pts_all, pose, cap)
    evaluations += 63
    return AlignResult(
        pose=pose, error=math.sqrt(e), covariance=cov,
        inlier_ratio=n_in / max(len(r), 1), evaluations=evaluations, method=method,
        profiles=prof, surface=surface, at_edge=at_edge,
    )


# --------------------------------------------------------------------------------------------
# The three optimisers.

DEFAULT_STEPS = (64, 64, 64)
DEFAULT_SPAN = (0.16, 0.16, math.radians(3.2))


def _grid_axes(center: FloatArray, steps: tuple[int, int, int], span: tuple[float, float, float]) -> list[FloatArray]:
    return [center[i] + np.linspace(-span[i], span[i], steps[i]) for i in range(3)]


def _grid_step(steps: tuple[int, int, int], span: tuple[float, float, float]) -> FloatArray:
    return np.array([2 * span[i] / max(steps[i] - 1, 1) for i in range(3)])


def bruteforce(
    field: ReferenceField,
    pts: FloatArray,
    center: FloatArray,
    *,
    steps: tuple[int, int, int] = DEFAULT_STEPS,
    span: tuple[float, float, float] = DEFAULT_SPAN,
    cap: float = 0.05,
    max_points: int = 192,
    keep_surface: bool = True,
) -> AlignResult:
    """Evaluate every pose of an (x, y, θ) grid around ``center`` (the paper's 64³ = 262,144),
    take the minimum and refine it below the grid step on the local error surface."""
    center = np.asarray(center, dtype=np.float64)
    sub = subsample(pts, max_points)
    ax = _grid_axes(center, steps, span)
    gx, gy, gt = np.meshgrid(ax[0], ax[1], ax[2], indexing="ij")
    poses = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])
    e = pose_errors(field, sub, poses, cap)
    k = int(np.argmin(e))
    i, j, m = np.unravel_index(k, steps)
    at_edge = bool(i in (0, steps[0] - 1) or j in (0, steps[1] - 1) or m in (0, steps[2] - 1))
    surf = np.sqrt(e.reshape(steps)) if keep_surface else None
    return _finish(field, pts, sub, poses[k], _grid_step(steps, span), cap, "bruteforce",
                   len(poses), surf, at_edge=at_edge)


def montecarlo(
    field: ReferenceField,
    pts: FloatArray,
    center: FloatArray,
    *,
    samples: int = 4096,
    steps: tuple[int, int, int] = DEFAULT_STEPS,
    span: tuple[float, float, float] = DEFAULT_SPAN,
    cap: float = 0.05,
    max_points: int = 192,
    seed: int = 0,
) -> AlignResult:
    """Evaluate a random subset of the brute-force grid and refine the best sample."""
    center = np.asarray(center, dtype=np.float64)
    sub = subsample(pts, max_points)
    rng = np.random.default_rng(seed)
    total = steps[0] * steps[1] * steps[2]
    pick = rng.choice(total, size=min(samples, total), replace=False)
    i, j, m = np.unravel_index(pick, steps)
    ax = _grid_axes(center, steps, span)
    poses = np.column_stack([ax[0][i], ax[1][j], ax[2][m]])
    # The grid centre (the geometric pose) is always one of the samples.
    poses = np.vstack([center[None, :], poses])
    e = pose_errors(field, sub, poses, cap)
    k = int(np.argmin(e))
    surf = np.column_stack([poses, np.sqrt(e)])
    return _finish(field, pts, sub, poses[k], _grid_step(steps, span), cap, "montecarlo",
                   len(poses), surf)


def _sgd_step(field: ReferenceField, p: FloatArray, pose: FloatArray, rotation: bool, rate: float,
              cap: float) -> float | None:
    """One preconditioned gradient step on a minibatch (m, 2), in rotation or in space (moves
    ``pose`` in place); the |mean residual| of its inliers, or None when fewer than 3."""
    world = transform_points(pose, p)
    wx, wy = world[:, 0], world[:, 1]
    nrm, off, has = field.lines(world)
    r = nrm[:, 0] * wx + nrm[:, 1] * wy - off
    use = has & (np.abs(r) < cap)
    if use.sum() < 3:
        return None
    r, nx_, ny_ = r[use], nrm[use, 0], nrm[use, 1]
    if rotation:
        # d(world)/dθ = (−(wy − ty), wx − tx)
        jt = nx_ * (-(wy[use] - pose[1])) + ny_ * (wx[use] - pose[0])
        g = float((r * jt).mean())
        pose[2] -= rate * g / max(float((jt * jt).mean()), 1e-9)
    else:
        gx, gy = float((r * nx_).mean()), float((r * ny_).mean())
        pose[0] -= rate * gx / max(float((nx_ * nx_).mean()), 1e-3)
        pose[1] -= rate * gy / max(float((ny_ * ny_).mean()), 1e-3)
    return abs(float(r.mean()))


def sgd(
    field: ReferenceField,
    pts: FloatArray,
    start: FloatArray,
    *,
    batch: int = 64,
    iters_rotation: int = 40,
    iters_space: int = 60,
    rounds: int = 3,
    lr: float = 0.7,
    caps: tuple[float, float] = (0.3, 0.05),
    seed: int = 0,
) -> AlignResult:
    """Stochastic gradient descent on E from ``start``: first in rotation, then in space.

    Each step uses a random minibatch of points. The gradient is scaled per coordinate by the
    minibatch's mean squared Jacobian (a diagonal Gauss–Newton preconditioner), so one learning
    rate suits metres and radians alike. The truncation cap shrinks over the rounds, which
    widens the basin for the (centimetre-accurate) geometric start.
    """
    rng = np.random.default_rng(seed)
    pose = np.asarray(start, dtype=np.float64).copy()
    n = len(pts)
    traj: list[list[float]] = []
    evals = 0
    if n == 0:
        return _finish(field, pts, pts, pose, np.array([0.005, 0.005, 0.001]), caps[-1], "sgd",
                       0, None, refine=False)
    cap_seq = np.geomspace(caps[0], caps[1], max(rounds, 1))
    rounds = max(rounds, 1)
    avg_sum = [0.0, 0.0, 0.0]
    avg_n = [0, 0, 0]
    for rd in range(rounds):
        cap = float(cap_seq[rd])
        for stage, iters in (("rot", iters_rotation), ("xy", iters_space)):
            for it in range(iters):
                rate = lr * (0.1 ** (it / max(iters - 1, 1)))
                sel = rng.integers(0, n, size=min(batch, n))
                evals += 1
                r_mean = _sgd_step(field, pts[sel], pose, stage == "rot", rate, cap)
                if r_mean is None:
                    continue
                traj.append([pose[0], pose[1], pose[2], r_mean])
                if rd == rounds - 1 and it >= iters // 2:
                    # Polyak averaging over the second half of the last round's stages: the
                    # minibatch noise of single iterates averages out.
                    for q in ((2,) if stage == "rot" else (0, 1)):
                        avg_sum[q] += pose[q]
                        avg_n[q] += 1
    for q in range(3):
        if avg_n[q]:
            pose[q] = avg_sum[q] / avg_n[q]
    pose[2] = wrap_angle(float(pose[2]))
    surf = np.asarray(traj, dtype=np.float64) if traj else None
    return _finish(field, pts, subsample(pts, 192), pose, np.array([0.004, 0.004, math.radians(0.05)]),
                   caps[-1], "sgd", evals, surf, refine=False)


# Flat numeric kernel, over 60 lines on purpose: the survey's inner alignment loop, inline
# so its result stays bit-identical and it stays fast.
def gauss_newton(
    field: ReferenceField,
    pts: FloatArray,
    start: FloatArray,
    *,
    iters: int = 8,
    caps: tuple[float, ...] = (0.2, 0.1, 0.05),
) -> tuple[FloatArray, float, float]:
    """Point-to-line Gauss–Newton on the field (used by the survey's frame-to-reference
    alignment and to polish candidates). Returns pose, RMS residual of the inliers and the
    inlier ratio.

    Not the tracker's ``gn.fit`` on purpose: this one minimises the paper's truncated error
    (hard caps, unit weights) on the paper's per-cell tangent lines, and the survey's result
    depends on it to the last bit; ``gn.fit`` is Tukey-weighted on ``fields.RoomField``'s
    exact features (circles for reflectors, priors, covariance). They share the geometry
    (``core.geom``) and the 3x3 solver.
    """
    pose = np.asarray(start, dtype=np.float64).copy()
    n = len(pts)
    if n < 3:
        return pose, float("inf"), 0.0
    rms, ratio = float("inf"), 0.0
    px, py = pts[:, 0], pts[:, 1]
    h, w = field.shape
    inv = 1.0 / field.res
    ox, oy = field.origin
    tab = field.table
    for it in range(iters):
        cap = caps[min(it, len(caps) - 1)]
        # A flat kernel: the Jacobian needs the rotated points before the translation, so the
        # rotation is written inline rather than through geom.transform_points.
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rx = c * px - s * py
        ry = s * px + c * py
        wx = rx + pose[0]
        wy = ry + pose[1]
        ix = ((wx - ox) * inv).astype(np.int64)
        iy = ((wy - oy) * inv).astype(np.int64)
        inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
        rows = tab[np.where(inside, iy * w + ix, 0)]
        nx_ = rows[:, 0].astype(np.float64)
        ny_ = rows[:, 1].astype(np.float64)
        r = nx_ * wx + ny_ * wy - rows[:, 2]
        use = inside & (np.abs(r) < cap) & ((nx_ != 0.0) | (ny_ != 0.0))
        k = int(np.count_nonzero(use))
        ratio = k / n
        if k < 6:
            return pose, float("inf"), ratio
        rr, jx, jy = r[use], nx_[use], ny_[use]
        rms = float(np.sqrt(np.dot(rr, rr) / k))
        jt = jy * rx[use] - jx * ry[use]
        d = solve_sym3(
            (float(np.dot(jx, jx)) + 1e-6, float(np.dot(jx, jy)), float(np.dot(jx, jt)),
             float(np.dot(jy, jy)) + 1e-6, float(np.dot(jy, jt)), float(np.dot(jt, jt)) + 1e-6),
            (-float(np.dot(jx, rr)), -float(np.dot(jy, rr)), -float(np.dot(jt, rr))),
        )
        if d is None:
            break
        pose += d
        if abs(d[0]) + abs(d[1]) < 1e-5 and abs(d[2]) < 1e-6 and it >= len(caps) - 1:
            break
    pose[2] = wrap_angle(float(pose[2]))
    return pose, rms, ratio
