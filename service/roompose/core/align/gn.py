"""The fast fit: robust Gauss–Newton of scan points to the room's features.

Each point's residual is its exact signed distance to the supporting line of its nearest feature
(``fields``). The loss is Tukey's biweight with a scale that shrinks over the iterations (wide
enough to pull in from a rough prior, then tight enough to ignore people, doors and clutter).
The robust reweighting, the 3x3 normal equations and the residual statistics are one vectorised
pass per iteration; the first iterations run on a subsample, the last ones on every point.
Per-call numpy overhead dominates at 1440 points, so the pass is written to use few array
operations (grid scale folded into scalars, one ``take`` per lookup, one 3x4 product for H, g).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from roompose.core.deskew import deskew
from roompose.core.fields import RoomField
from roompose.core.geom import inv_sym3, solve_sym3, transform_points
from roompose.core.types import FloatArray

#: Smallest |cos(incidence)| used in the noise model: grazing beams are not trusted beyond it.
MIN_COS_INCIDENCE = 0.25


@dataclass(frozen=True, slots=True)
class FitOptions:
    sigma_range: float = 0.012  # sensor range noise (m, 1 sigma)
    scale_start: float = 0.5  # Tukey scale of the first iteration (m)
    scale_final: float = 0.06  # Tukey scale once converged (m)
    inlier: float = 0.05  # |residual| below which a point counts as matched (m)
    max_iterations: int = 14
    coarse_points: int = 240  # points used while the scale is still shrinking
    tol_xy: float = 2e-5
    tol_theta: float = 3e-6
    incidence_weights: bool = False  # weight residuals by their incidence-dependent noise
    one_step_xy: float = 0.003  # m: a first step below this (and one_step_theta) is final
    one_step_theta: float = 0.001


@dataclass(slots=True)
class FitResult:
    pose: FloatArray  # sensor pose in the room frame (x, y, theta)
    covariance: FloatArray  # 3x3 sandwich covariance of the estimate (m², rad²)
    information: FloatArray  # 3x3 Σ w JᵀJ (unit weights; 1/m² scale is the caller's)
    crlb_information: FloatArray  # 3x3 Censi information of the matched geometry
    matched_ratio: float
    n_points: int
    n_matched: int
    rms: float  # RMS of the matched residuals (m)
    iterations: int
    converged: bool
    matched: np.ndarray  # bool per input point
    #: d pose / d (world-frame twist error used in the de-skew), 3x3; None without times.
    motion_sensitivity: FloatArray | None = None


def _step(rows: list[list[float]]) -> tuple[float, float, float] | None:
    """The Gauss–Newton step d = -H⁻¹ g from the rows of the 3x4 block [H | g] (None if H is
    singular)."""
    (a, b, c, g0), (_, d, e, g1), (_, _, f, g2) = rows
    return solve_sym3((a, b, c, d, e, f), (-g0, -g1, -g2))


class _Outside(Exception):
    """A point fell outside the field's grid (``_linearise`` with ``check``)."""


# Flat numeric kernel, over 60 lines on purpose: the tracker's per-iteration pass; one fused
# product with the rotation inline beats a chain of helpers and their temporaries.
def _linearise(
    field: RoomField,
    px: FloatArray,
    py: FloatArray,
    pose: FloatArray,
    inv_scale: float,
    inv_r2: FloatArray | None = None,
    times: FloatArray | None = None,
    check: bool = False,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray | None]:
    """One pass: returns [H | g] (3x4), G (4,n: nx, ny, de/dθ, e), weights, rx, ry, and with
    ``times`` Σ w t J Jᵀ (3x3, the fit's sensitivity to the de-skew twist) from the same product.

    With ``inv_r2`` the returned ``rx`` is replaced by cos²(incidence) per point (the
    statistics need it and the pose update does not need rx), saving a recomputation.

    With ``inv_r2`` (1/range² per point) each residual is weighted by its noise: a range error
    moves a point along its beam, so its distance to the wall varies with σ·cos(incidence);
    grazing beams are precise across the wall (capped at ``MIN_COS_INCIDENCE``).

    With ``check`` a point outside the grid raises ``_Outside`` (four reductions, cheaper than
    masking every point up front); without it the caller guarantees every point is inside.

    A flat numeric kernel, kept flat for speed: the rotation is written inline (in-place
    products on the coordinate rows) instead of a ``geom.transform_points`` call, because the
    Jacobian needs the rotated points without the translation and every temporary counts.
    """
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rx = c * px
    rx -= s * py
    ry = s * px
    ry += c * py
    inv = 1.0 / field.res
    h, w = field.shape
    # Grid coordinates with the cell scale folded into the scalars; one clipped take on the
    # flat index then suffices.
    gi = (ry * inv + (pose[1] - field.origin[1]) * inv).astype(np.intp)
    gj = (rx * inv + (pose[0] - field.origin[0]) * inv).astype(np.intp)
    # Viewed unsigned, a negative index is huge: one reduction per axis checks both bounds.
    if check and (int(gi.view(np.uintp).max()) >= h or int(gj.view(np.uintp).max()) >= w):
        raise _Outside
    gi *= w
    gi += gj
    fid = field.nearest_flat.take(gi, mode="clip")
    n = px.shape[0]
    # Rows nx, ny, (unused), -d of the features land straight in G.
    G = np.empty((4, n))
    field.features_g.take(fid, axis=1, out=G, mode="clip")
    nx, ny = G[0], G[1]
    if field.n_lines >= 0:
        ci = np.flatnonzero(fid >= field.n_lines)
        if ci.size:
            # Reflector posts: exact point-to-circle residual, normal from the centre (the
            # centre is in G[0:2], the radius is -G[3] until the fix-up here).
            cx, cy, rad = G[0, ci], G[1, ci], -G[3, ci]
            dx = rx[ci] + (pose[0] - cx)
            dy = ry[ci] + (pose[1] - cy)
            dist = np.maximum(np.hypot(dx, dy), 1e-9)
            cnx, cny = dx / dist, dy / dist
            G[0, ci] = cnx
            G[1, ci] = cny
            # The line formula below adds n·p_world = dist + n·c; leave dist - radius.
            G[3, ci] = -rad - (cnx * cx + cny * cy)
    np.multiply(ny, rx, out=G[2])
    G[2] -= nx * ry
    # e = n·(R p + t) - d.
    t = rx + pose[0]
    t *= nx
    G[3] += t
    np.add(ry, pose[1], out=t)
    t *= ny
    G[3] += t
    u = G[3] * inv_scale
    u *= u
    np.subtract(1.0, u, out=u)
    np.maximum(u, 0.0, out=u)
    u *= u
    if inv_r2 is not None:
        cb = nx * rx
        cb += ny * ry
        cb *= cb
        cb *= inv_r2
        u /= cb + MIN_COS_INCIDENCE**2
        rx = cb
    if times is None:
        m = np.inner(G[0:3] * u, G)
        return m, G, u, rx, ry, None
    W = np.empty((6, n))
    np.multiply(G[0:3], u, out=W[0:3])
    np.multiply(W[0:3], times, out=W[3:6])
    M = np.inner(W, G)
    return M[0:3], G, u, rx, ry, M[3:6, 0:3]


def _inside(field: RoomField, px: FloatArray, py: FloatArray, pose: FloatArray, lim: float) -> np.ndarray:
    """Points (n,) at least ``lim`` inside the field's grid at ``pose``."""
    hh, ww = field.shape
    g = transform_points(pose, np.column_stack([px, py]))
    gx = g[:, 0] - field.origin[0]
    gy = g[:, 1] - field.origin[1]
    inside: np.ndarray = (gx > lim) & (gx < ww * field.res - lim) & (gy > lim) & (gy < hh * field.res - lim)
    return inside


@dataclass(slots=True)
class _Points:
    """The fit's points as contiguous per-coordinate arrays (n,); they shrink when points
    leave the field's grid."""

    px: FloatArray
    py: FloatArray
    ranges: FloatArray
    ir2: FloatArray | None  # 1 / range², with incidence weights
    times: FloatArray | None  # s after the stamp, for the motion sensitivity

    @property
    def n(self) -> int:
        return int(self.px.shape[0])

    def every(
        self, step: int
    ) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray | None]:
        """(px, py, ir2, times) of every ``step``-th point: all of them at step 1; a coarse
        pass's subsample goes without the times (no motion sensitivity while annealing)."""
        if step == 1:
            return self.px, self.py, self.ir2, self.times
        ir2 = self.ir2[::step] if self.ir2 is not None else None
        return self.px[::step], self.py[::step], ir2, None

    def keep_inside(self, field: RoomField, pose: FloatArray, lim: float) -> None:
        keep = _inside(field, self.px, self.py, pose, lim)
        self.px, self.py, self.ranges = self.px[keep], self.py[keep], self.ranges[keep]
        self.ir2 = self.ir2[keep] if self.ir2 is not None else None
        self.times = self.times[keep] if self.times is not None else None


@dataclass(slots=True)
class _Pass:
    """One linearisation: [H | g] (3x4), G (4, n), weights and the statistics' inputs."""

    m: FloatArray
    G: FloatArray
    u: FloatArray
    rx: FloatArray
    ry: FloatArray
    mt: FloatArray | None


def _failed(pose: FloatArray, n_points: int, it: int, n_left: int) -> FitResult:
    """No fit: ``n_points`` given, ``n_left`` of them still on the grid (none matched)."""
    z = np.zeros((3, 3))
    return FitResult(pose, np.full((3, 3), np.inf), z, z, 0.0, n_points, 0, math.inf, it, False,
                     np.zeros(n_left, dtype=bool))


def _needs_check(field: RoomField, pose: FloatArray, ranges: FloatArray, lim: float) -> bool:
    """Whether the scan, at ``pose``, may reach beyond the field's grid (and ``lim`` more)."""
    hh, ww = field.shape
    reach = float(ranges.max()) + lim
    ox, oy = pose[0] - field.origin[0], pose[1] - field.origin[1]
    return bool(ox - reach < 0 or oy - reach < 0 or ox + reach > ww * field.res or oy + reach > hh * field.res)


def _coarse_step(n: int, opt: FitOptions) -> int:
    return n // opt.coarse_points if n > 2 * opt.coarse_points else 1


def _iterate(
    field: RoomField, P: _Points, pose: FloatArray, opt: FitOptions, scale: float,
    prior: tuple[FloatArray, FloatArray] | None, check: bool, lim: float,
) -> tuple[_Pass | None, int, bool]:
    """The annealed Gauss–Newton loop (moves ``pose`` in place). Returns the last pass (None
    when too few points stay on the grid), the iteration count and whether it converged."""
    step = _coarse_step(P.n, opt)
    converged = False
    # A good prior (tracking) starts straight on every point at the final scale. A scan
    # small enough to need no subsampling (step 1: a 180-beam scanner) still anneals from a
    # wide start: at the final scale its first step would be its last, in the start's basin.
    fine = scale <= 1.5 * opt.scale_final
    if fine:
        scale = opt.scale_final
    it = 0
    last: _Pass | None = None
    while it < opt.max_iterations:
        px, py, ir2, tt = P.every(1 if fine else step)
        try:
            last = _Pass(*_linearise(field, px, py, pose, 1.0 / scale, ir2, tt, check))
        except _Outside:
            P.keep_inside(field, pose, lim)
            if P.n < 3:
                return None, it, False
            step = _coarse_step(P.n, opt)
            continue
        it += 1
        # [H | g] in plain floats: the prior is added and the step solved without more numpy calls.
        rows = last.m.tolist()
        if prior is not None:
            rows = _prior_rows(rows, pose, prior, opt.sigma_range**2 * (px.shape[0] / P.n))
            last.m = np.array(rows)
        d = _step(rows)
        if d is None:
            break
        pose += d
        small = abs(d[0]) + abs(d[1]) < opt.tol_xy and abs(d[2]) < opt.tol_theta
        at_final = scale <= opt.scale_final * 1.0001
        if fine and at_final and it == 1 and abs(d[0]) + abs(d[1]) < opt.one_step_xy \
                and abs(d[2]) < opt.one_step_theta:
            # Tracking from a good prediction: the problem is linear to well below the noise
            # over a step this small, so the step is the solution. Move the residuals with it
            # (e += J·d) and take the statistics from this pass instead of another one.
            last.G[3] += np.array(d) @ last.G[0:3]
            converged = True
            break
        if fine and at_final and (small or (abs(d[0]) + abs(d[1]) < 10 * opt.tol_xy
                                             and abs(d[2]) < 10 * opt.tol_theta)):
            # Gauss–Newton converges quadratically here: the remaining step is far below noise.
            converged = True
            break
        if not fine and at_final and abs(d[0]) + abs(d[1]) < 2e-3 and abs(d[2]) < 2e-4:
            fine = True
        scale = max(opt.scale_final, scale * 0.5)
    if last is None:  # no iteration allowed: the caller's final pass gives the statistics
        last = _Pass(np.zeros((4, 0)), np.zeros((4, 0)), np.zeros(0), np.zeros(0), np.zeros(0), None)
    return last, it, converged


def _final_pass(
    field: RoomField, P: _Points, pose: FloatArray, opt: FitOptions,
    prior: tuple[FloatArray, FloatArray] | None, check: bool,
) -> _Pass:
    """A pass on every point at the final scale, for the statistics."""
    while True:
        try:
            last = _Pass(*_linearise(field, P.px, P.py, pose, 1.0 / opt.scale_final, P.ir2, P.times, check))
            break
        except _Outside:
            P.keep_inside(field, pose, 0.0)
            check = False
    if prior is not None:
        last.m = _with_prior(last.m, pose, prior, opt.sigma_range**2)
    return last


def fit(
    field: RoomField,
    pts: FloatArray,
    init: FloatArray,
    options: FitOptions | None = None,
    scale_start: float | None = None,
    ranges: FloatArray | None = None,
    prior: tuple[FloatArray, FloatArray] | None = None,
    times: FloatArray | None = None,
) -> FitResult:
    """Fit sensor-frame points ``pts`` (n, 2) to the room from the initial sensor pose ``init``.

    With ``times`` (s after the stamp per point) the result carries the fit's sensitivity to
    an error in the de-skew twist, so the tracker can make pose and twist consistent in closed
    form instead of refitting.

    ``ranges`` (n,) are the points' ranges when the caller has them (saves a hypot).
    ``prior`` = (pose, information 3x3) fuses a predicted pose, which keeps directions the room
    does not constrain (a long aisle) at the prediction instead of drifting.
    """
    opt = options or FitOptions()
    pose = np.asarray(init, dtype=np.float64).copy()
    n_total = int(pts.shape[0])  # points beyond the field's grid count as unmatched
    if n_total < 3 or field.features.shape[0] == 0:
        return _failed(pose, n_total, 0, n_total)
    if ranges is None:
        ranges = np.hypot(pts[:, 0], pts[:, 1])
    # Points that leave the field's grid are dropped (with a margin to spare for the motion
    # of the fit) and count as unmatched. A sensor far from the grid's border needs no check;
    # otherwise each pass checks its grid indices and the points are masked only when needed.
    lim = 1.0
    check = _needs_check(field, pose, ranges, lim)
    cols = pts.T.copy()  # both coordinate rows contiguous in one copy
    P = _Points(cols[0], cols[1], ranges,
                1.0 / np.maximum(ranges, 1e-3) ** 2 if opt.incidence_weights else None, times)
    scale = max(scale_start if scale_start is not None else opt.scale_start, opt.scale_final)
    last, it, converged = _iterate(field, P, pose, opt, scale, prior, check, lim)
    if last is None:
        return _failed(pose, n_total, it, P.n)
    pose[2] = math.remainder(pose[2], 2.0 * math.pi)
    if not converged or int(last.G.shape[1]) != P.n or (P.times is not None and last.mt is None):
        last = _final_pass(field, P, pose, opt, prior, check)
    res, Hi = _statistics(last.m, last.G, last.u, last.rx, last.ry, P.ranges, pose, opt, it, converged,
                          prior, n_total)
    if last.mt is not None and Hi is not None:
        # A world twist error δ displaces point i by t_i·(δv + δω × r_i): t_i times its own
        # pose Jacobian, so the fitted pose moves by -H⁻¹ Σ w t J Jᵀ δ.
        res.motion_sensitivity = Hi @ last.mt
    return res


def _with_prior(
    m: FloatArray, pose: FloatArray, prior: tuple[FloatArray, FloatArray], var: float
) -> FloatArray:
    """Add the prior's information (scaled to the unit-weight normal equations) to [H | g]."""
    return np.array(_prior_rows(m.tolist(), pose, prior, var))


def _prior_rows(
    rows: Sequence[Sequence[float]], pose: FloatArray, prior: tuple[FloatArray, FloatArray], var: float
) -> list[list[float]]:
    """``_with_prior`` on the rows of [H | g] in plain floats."""
    p_pose, p_info = prior
    x, y, th = pose.tolist()
    px, py, pth = p_pose.tolist()
    dx, dy, dth = x - px, y - py, math.remainder(th - pth, 2.0 * math.pi)
    out = []
    for row, (a, b, c) in zip(rows, p_info.tolist(), strict=True):
        a, b, c = a * var, b * var, c * var
        out.append([row[0] + a, row[1] + b, row[2] + c, row[3] + (a * dx + b * dy + c * dth)])
    return out


# Flat numeric kernel, over 60 lines on purpose: the covariance products share one matrix
# pass per fit; split up they would recompute or copy it.
def _statistics(
    m: FloatArray,
    G: FloatArray,
    u: FloatArray,
    rx: FloatArray,
    ry: FloatArray,
    ranges: FloatArray,
    pose: FloatArray,
    opt: FitOptions,
    it: int,
    converged: bool,
    prior: tuple[FloatArray, FloatArray] | None = None,
    n_total: int | None = None,
) -> tuple[FitResult, FloatArray | None]:
    """The fit's covariance, bound and residual statistics from the last pass, and H⁻¹.

    A flat numeric kernel, kept flat for speed: three weighted products share one matrix
    product with [J; e], so the steps are not separate functions.
    """
    n = G.shape[1]
    e = G[3]
    J = G[0:3]
    matched = np.abs(e) < opt.inlier
    n_m = int(np.count_nonzero(matched))
    H = m[:, 0:3].copy()  # includes the prior's information when there is one
    # The weights of three products in one matrix product with [J; e]:
    # - the sandwich (HC) meat Σ (u e)² J Jᵀ: the estimate's spread from its own residuals, so
    #   heteroscedastic noise (incidence, footprint) is accounted for without a model;
    # - Censi's bound Σ J Jᵀ / (σ cos β)² over the matched points;
    # - Σ e² over the matched points (the RMS).
    if opt.incidence_weights:
        cos2 = np.maximum(rx, MIN_COS_INCIDENCE**2)  # _linearise handed cos² over in rx
    else:
        # de/dθ = n × Rp = r·sin β (unit normals), so cos² β = 1 - (de/dθ / r)².
        cos2 = J[2] / ranges
        cos2 *= cos2
        np.subtract(1.0, cos2, out=cos2)
        np.maximum(cos2, MIN_COS_INCIDENCE**2, out=cos2)
    W = np.empty((7, n))
    ue = u * e
    ue *= ue
    np.multiply(J, ue, out=W[0:3])
    np.divide(matched, cos2, out=cos2)
    np.multiply(J, cos2, out=W[3:6])
    np.multiply(e, matched, out=W[6])
    both = np.inner(W, G)
    S = both[0:3, 0:3]
    crlb_info = both[3:6, 0:3] * (1.0 / opt.sigma_range**2)
    if prior is not None:
        S = S + prior[1] * opt.sigma_range**4
    neff = float(u.sum())
    Hi = inv_sym3(H)
    Hs = Hi if neff > 3 else None
    # The first-order term ignores the 3 fitted parameters; correct its small bias.
    cov = (Hs @ S @ Hs) * (neff / max(neff - 3.0, 1.0)) if Hs is not None else np.full((3, 3), np.inf)
    rms = math.sqrt(max(float(both[6, 3]), 0.0) / n_m) if n_m else math.inf
    return FitResult(
        pose=pose,
        covariance=cov,
        information=H,
        crlb_information=crlb_info,
        matched_ratio=n_m / max(n_total or n, 1),
        n_points=n_total or n,
        n_matched=n_m,
        rms=rms,
        iterations=it,
        converged=converged,
        matched=matched,
    ), Hi


def _twist_rows(G: FloatArray, pose: FloatArray, times: FloatArray) -> FloatArray:
    """Rows (7, m): the pose Jacobian, the twist Jacobian (t times the normal in the sensor
    frame, Rᵀ n, and t·de/dθ) and the residual, so one product gives H and g."""
    # Rᵀn is written out on the pass's rows (this runs every iteration of the joint fit).
    c, s = math.cos(pose[2]), math.sin(pose[2])
    J = np.empty((7, G.shape[1]))
    J[0:3] = G[0:3]
    np.multiply(G[0], c, out=J[3])
    J[3] += s * G[1]
    np.multiply(G[1], c, out=J[4])
    J[4] -= s * G[0]
    J[3:5] *= times
    np.multiply(G[2], times, out=J[5])
    J[6] = G[3]
    return J


def _twist_information(
    field: RoomField, pts: FloatArray, times: FloatArray, pose: FloatArray, xi: FloatArray,
    scale: float, reg: FloatArray, opt: FitOptions, prior: tuple[FloatArray, FloatArray] | None,
) -> FloatArray:
    """The joint 6x6 information of every point of the scan (once the loop ran out on the
    subsample)."""
    q = deskew(pts, times, xi)
    _, G, u, _, _, _ = _linearise(field, np.ascontiguousarray(q[:, 0]), np.ascontiguousarray(q[:, 1]),
                                  pose, 1.0 / scale)
    # Rᵀn on the pass's rows, as in _twist_rows.
    c, s = math.cos(pose[2]), math.sin(pose[2])
    J = np.vstack([G[0:3], times * (c * G[0] + s * G[1]), times * (c * G[1] - s * G[0]), times * G[2]])
    H: FloatArray = (J * u) @ J.T
    H[3:, 3:] += np.diag(reg)
    if prior is not None:
        H[0:3, 0:3] += prior[1] * opt.sigma_range**2
    return H


#: The joint step's constants, built once: it runs a dozen times per joint fit.
_DAMP6 = 1e-12 * np.eye(6)
_DAMP6.flags.writeable = False
_ZERO_ROWS = ((0.0, 0.0, 0.0, 0.0),) * 3  # [H | g] of no data, for the prior alone


def _twist_step(
    field: RoomField, pk: FloatArray, tk: FloatArray, pose: FloatArray, xi: FloatArray,
    xi0: FloatArray, scale: float, k: int, reg: FloatArray, opt: FitOptions,
    prior: tuple[FloatArray, FloatArray] | None,
) -> tuple[FloatArray, FloatArray | None]:
    """One joint iteration on points ``pk`` (m, 2) at ``tk`` (m,), every k-th of the scan:
    the 6x6 H and the step (None if H is singular)."""
    q = deskew(pk, tk, xi)
    px = np.ascontiguousarray(q[:, 0])
    py = np.ascontiguousarray(q[:, 1])
    ir2 = 1.0 / np.maximum(px * px + py * py, 1e-6) if opt.incidence_weights else None
    _, G, u, _, _, _ = _linearise(field, px, py, pose, 1.0 / scale, ir2)
    J = _twist_rows(G, pose, tk)
    Hg = (J[0:6] * u) @ J.T
    H = Hg[:, 0:6]
    g = Hg[:, 6]
    # Priors keep their weight relative to the data when it is subsampled.
    reg_k = reg / k
    H[3:, 3:] += np.diag(reg_k)
    g[3:] += reg_k * (xi - xi0)
    if prior is not None:
        pm = np.array(_prior_rows(_ZERO_ROWS, pose, prior, opt.sigma_range**2 / k))
        H[0:3, 0:3] += pm[:, 0:3]
        g[0:3] += pm[:, 3]
    try:
        # Six parameters: beyond the 3x3 solver; LAPACK, with a whisker of damping.
        d = np.asarray(-np.linalg.solve(H + _DAMP6, g), dtype=np.float64)
    except np.linalg.LinAlgError:
        return H, None
    return H, d


# Flat numeric kernel, over 60 lines on purpose: the 6-parameter iteration keeps its
# de-skew and accumulation inline on the tracker's hot path.
def fit_with_twist(
    field: RoomField,
    pts: FloatArray,
    times: FloatArray,
    init: FloatArray,
    twist: FloatArray | None = None,
    options: FitOptions | None = None,
    scale_start: float = 0.3,
    twist_sigma: tuple[float, float] = (2.0, 2.0),
    iterations: int = 12,
    twist_prior: FloatArray | None = None,
    prior: tuple[FloatArray, FloatArray] | None = None,
) -> tuple[FitResult, FloatArray, FloatArray]:
    """Joint fit of the pose at the stamp and the body twist during the scan (6 parameters).

    Used when the motion is unknown (first frame, relocalization): each point is de-skewed
    with the current twist, and the twist is refined with the first-order sensitivity of a
    point measured t seconds after the stamp (t·v and t·ω·p⊥). ``twist_sigma`` (m/s, rad/s) is
    a weak prior towards standing still, which keeps a 180° scan's poorly observed motion sane.
    Returns the final pose fit (on the de-skewed points), the twist and its covariance (3x3),
    so the caller can test whether the scan shows motion at all.
    """
    opt = options or FitOptions()
    pose = np.asarray(init, dtype=np.float64).copy()
    xi = np.zeros(3) if twist is None else np.asarray(twist, dtype=np.float64).copy()
    xi0 = np.zeros(3) if twist_prior is None else np.asarray(twist_prior, dtype=np.float64)
    scale = max(scale_start, opt.scale_final)
    H = np.eye(6)
    reg = np.array([1.0 / twist_sigma[0] ** 2, 1.0 / twist_sigma[0] ** 2, 1.0 / twist_sigma[1] ** 2])
    reg *= opt.sigma_range**2
    n = int(pts.shape[0])
    step = max(1, n // 300)
    # While the scale shrinks and the estimate still moves, a subsample is enough; once it
    # has settled at the final scale, full passes polish it (at least one, so the twist
    # covariance below is the full scan's).
    sub = step > 1
    full_done = 0
    pts_sub = np.ascontiguousarray(pts[::step])
    times_sub = np.ascontiguousarray(times[::step])
    for _ in range(iterations):
        at_final = scale <= opt.scale_final * 1.0001
        k = step if sub else 1
        pk, tk = (pts_sub, times_sub) if sub else (pts, times)
        H, d = _twist_step(field, pk, tk, pose, xi, xi0, scale, k, reg, opt, prior)
        if d is None:
            break
        pose += d[0:3]
        xi += d[3:6]
        dxy, dth = abs(d[0]) + abs(d[1]), abs(d[2])
        if not sub:
            full_done += 1
            if at_final and dxy < 1e-4 and dth < 1e-5:
                break
        elif at_final and dxy < 1e-3 and dth < 1e-4:
            sub = False
        # Anneal slowly: six parameters need a few steps per scale to settle.
        scale = max(opt.scale_final, scale * 0.7)
    if full_done == 0 and step > 1:
        # Out of iterations on the subsample: the twist covariance needs the full scan's H.
        H = _twist_information(field, pts, times, pose, xi, scale, reg, opt, prior)
    q = deskew(pts, times, xi)
    res = fit(field, q, pose, opt, scale_start=opt.scale_final, prior=prior)
    try:
        tcov: FloatArray = np.asarray(np.linalg.inv(H)[3:, 3:] * opt.sigma_range**2, dtype=np.float64)
    except np.linalg.LinAlgError:
        tcov = np.full((3, 3), np.inf)
    return res, xi, tcov
