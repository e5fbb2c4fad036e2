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
from dataclasses import dataclass

import numpy as np

from roompose.core.fields import RoomField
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


def _solve3(m: FloatArray) -> tuple[float, float, float] | None:
    """Solve H d = -g for the 3x4 block [H | g] with Cramer's rule (np.linalg is ~20 µs here)."""
    a, b, c, g0 = m[0]
    _, d, e, g1 = m[1]
    _, _, f, g2 = m[2]
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    det = a * A + b * B + c * C
    if not det > 1e-300 * max(1.0, abs(a * d * f)):
        return None
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    inv = -1.0 / det
    return (
        inv * (A * g0 + B * g1 + C * g2),
        inv * (B * g0 + D * g1 + E * g2),
        inv * (C * g0 + E * g1 + F * g2),
    )


def inv3(h: FloatArray) -> FloatArray | None:
    """Inverse of a symmetric positive-definite 3x3 matrix by its adjugate (None if singular)."""
    a, b, c = float(h[0, 0]), float(h[0, 1]), float(h[0, 2])
    d, e, f = float(h[1, 1]), float(h[1, 2]), float(h[2, 2])
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    det = a * A + b * B + c * C
    if not (det > 0.0 and math.isfinite(det)) or det < 1e-12 * abs(a * d * f):
        return None
    D = a * f - c * c
    E = b * c - a * e
    F = a * d - b * b
    k = 1.0 / det
    return np.array([[A * k, B * k, C * k], [B * k, D * k, E * k], [C * k, E * k, F * k]])


def _linearise(
    field: RoomField,
    px: FloatArray,
    py: FloatArray,
    pose: FloatArray,
    inv_scale: float,
    inv_r2: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """One pass: returns [H | g] (3x4), G (4,n: nx, ny, de/dθ, e), weights, rx, ry.

    With ``inv_r2`` the returned ``rx`` is replaced by cos²(incidence) per point (the
    statistics need it and the pose update does not need rx), saving a recomputation.

    With ``inv_r2`` (1/range² per point) each residual is weighted by its noise: a range error
    moves a point along its beam, so its distance to the wall varies with σ·cos(incidence);
    grazing beams are precise across the wall (capped at ``MIN_COS_INCIDENCE``).
    """
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rx = c * px - s * py
    ry = s * px + c * py
    inv = 1.0 / field.res
    w = field.shape[1]
    # Grid coordinates with the cell scale folded into the scalars; the caller keeps points
    # inside the grid, so one clipped take on the flat index suffices.
    gi = (ry * inv + (pose[1] - field.origin[1]) * inv).astype(np.intp)
    gj = (rx * inv + (pose[0] - field.origin[0]) * inv).astype(np.intp)
    gi *= w
    gi += gj
    fid = field.nearest_flat.take(gi, mode="clip")
    f = field.features_t.take(fid, axis=1)
    G = np.empty((4, px.shape[0]))
    G[0:2] = f[0:2]
    nx, ny = G[0], G[1]
    np.multiply(ny, rx, out=G[2])
    G[2] -= nx * ry
    # e = n·(R p + t) - d, with n·t - d folded per point into one fused expression.
    np.multiply(nx, rx + pose[0], out=G[3])
    G[3] += ny * (ry + pose[1])
    G[3] -= f[2]
    if field.n_lines >= 0:
        ci = np.flatnonzero(fid >= field.n_lines)
        if ci.size:
            # Reflector posts: exact point-to-circle residual, normal from the centre.
            crx, cry = rx[ci], ry[ci]
            dx = crx + (pose[0] - f[0, ci])
            dy = cry + (pose[1] - f[1, ci])
            dist = np.maximum(np.hypot(dx, dy), 1e-9)
            cnx, cny = dx / dist, dy / dist
            G[0, ci] = cnx
            G[1, ci] = cny
            G[2, ci] = cny * crx - cnx * cry
            G[3, ci] = dist - f[2, ci]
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
    m = (G[0:3] * u) @ G.T
    return m, G, u, rx, ry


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
    n = int(pts.shape[0])
    z = np.zeros((3, 3))
    if n < 3 or field.features.shape[0] == 0:
        return FitResult(pose, np.full((3, 3), np.inf), z, z, 0.0, n, 0, math.inf, 0, False,
                         np.zeros(n, dtype=bool))
    # Keep the points that fall inside the field's grid at the initial pose (with half the
    # margin to spare for the motion of the fit), so the lookups need no per-axis clipping.
    if ranges is None:
        ranges = np.hypot(pts[:, 0], pts[:, 1])
    hh, ww = field.shape
    lim = 1.0
    reach = float(ranges.max()) + lim
    ox, oy = pose[0] - field.origin[0], pose[1] - field.origin[1]
    n_total = n  # points beyond the field's grid count as unmatched
    if ox - reach < 0 or oy - reach < 0 or ox + reach > ww * field.res or oy + reach > hh * field.res:
        c0, s0 = math.cos(pose[2]), math.sin(pose[2])
        gx = c0 * pts[:, 0] - s0 * pts[:, 1] + ox
        gy = s0 * pts[:, 0] + c0 * pts[:, 1] + oy
        inside = (gx > lim) & (gx < ww * field.res - lim) & (gy > lim) & (gy < hh * field.res - lim)
    else:
        inside = None  # every point is inside whatever the heading
    if inside is not None and not inside.all():
        pts = pts[inside]
        ranges = ranges[inside]
        if times is not None:
            times = times[inside]
        n = int(pts.shape[0])
        if n < 3:
            return FitResult(pose, np.full((3, 3), np.inf), z, z, 0.0, n, 0, math.inf, 0, False,
                             np.zeros(n, dtype=bool))
    px_all = np.ascontiguousarray(pts[:, 0])
    py_all = np.ascontiguousarray(pts[:, 1])
    ir2_all = 1.0 / np.maximum(ranges, 1e-3) ** 2 if opt.incidence_weights else None
    if n > 2 * opt.coarse_points:
        step = n // opt.coarse_points
        px_c, py_c = px_all[::step], py_all[::step]
        ir2_c = ir2_all[::step] if ir2_all is not None else None
    else:
        px_c, py_c, ir2_c = px_all, py_all, ir2_all
    scale = max(scale_start if scale_start is not None else opt.scale_start, opt.scale_final)
    converged = False
    # A good prior (tracking) starts straight on every point at the final scale.
    fine = px_c is px_all or scale <= 1.5 * opt.scale_final
    if fine:
        scale = opt.scale_final
    it = 0
    m = G = np.zeros((4, 0))
    u = rx = ry = np.zeros(0)
    while it < opt.max_iterations:
        it += 1
        px, py, ir2 = (px_all, py_all, ir2_all) if fine else (px_c, py_c, ir2_c)
        m, G, u, rx, ry = _linearise(field, px, py, pose, 1.0 / scale, ir2)
        if prior is not None:
            m = _with_prior(m, pose, prior, opt.sigma_range**2 * (px.shape[0] / n))
        d = _solve3(m)
        if d is None:
            break
        pose[0] += d[0]
        pose[1] += d[1]
        pose[2] += d[2]
        small = abs(d[0]) + abs(d[1]) < opt.tol_xy and abs(d[2]) < opt.tol_theta
        at_final = scale <= opt.scale_final * 1.0001
        if fine and at_final and it == 1 and abs(d[0]) + abs(d[1]) < opt.one_step_xy \
                and abs(d[2]) < opt.one_step_theta:
            # Tracking from a good prediction: the problem is linear to well below the noise
            # over a step this small, so the step is the solution. Move the residuals with it
            # (e += J·d) and take the statistics from this pass instead of another one.
            G[3] += d[0] * G[0] + d[1] * G[1] + d[2] * G[2]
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
    pose[2] = math.remainder(pose[2], 2.0 * math.pi)
    if not converged or int(G.shape[1]) != n:
        m, G, u, rx, ry = _linearise(field, px_all, py_all, pose, 1.0 / opt.scale_final, ir2_all)
        if prior is not None:
            m = _with_prior(m, pose, prior, opt.sigma_range**2)
    res = _statistics(m, G, u, rx, ry, ranges, pose, opt, it, converged, prior, n_total)
    if times is not None:
        # A world twist error δ displaces point i by t_i·(δv + δω × r_i): t_i times its own
        # pose Jacobian, so the fitted pose moves by -H⁻¹ Σ w t J Jᵀ δ.
        Hi = inv3(res.information)
        if Hi is not None:
            Jw = G[0:3] * (u * times)
            res.motion_sensitivity = Hi @ (Jw @ G[0:3].T)
    return res


def _with_prior(
    m: FloatArray, pose: FloatArray, prior: tuple[FloatArray, FloatArray], var: float
) -> FloatArray:
    """Add the prior's information (scaled to the unit-weight normal equations) to [H | g]."""
    p_pose, p_info = prior
    diff = pose - p_pose
    diff[2] = math.remainder(float(diff[2]), 2.0 * math.pi)
    out = m.copy()
    pi = p_info * var
    out[:, 0:3] += pi
    out[:, 3] += pi @ diff
    return out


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
) -> FitResult:
    n = G.shape[1]
    e = G[3]
    J = G[0:3]
    e2 = e * e
    matched = e2 < opt.inlier**2
    n_m = int(np.count_nonzero(matched))
    H = m[:, 0:3].copy()  # includes the prior's information when there is one
    # Weights of the two other 3x3 products, computed in one matrix product:
    # - the sandwich (HC) meat Σ (u e)² J Jᵀ: the estimate's spread from its own residuals, so
    #   heteroscedastic noise (incidence, footprint) is accounted for without a model;
    # - Censi's bound Σ J Jᵀ / (σ cos β)² over the matched points.
    if opt.incidence_weights:
        cos2 = np.maximum(rx, MIN_COS_INCIDENCE**2)  # _linearise handed cos² over in rx
    else:
        cosb = J[0] * rx
        cosb += J[1] * ry
        cosb *= cosb
        cos2 = np.maximum(cosb / (ranges * ranges), MIN_COS_INCIDENCE**2)
    W = np.empty((6, n))
    np.multiply(J, (u * u) * e2, out=W[0:3])
    np.multiply(J, matched / (opt.sigma_range**2 * cos2), out=W[3:6])
    both = W @ J.T
    S = both[0:3]
    crlb_info = both[3:6]
    if prior is not None:
        S = S + prior[1] * opt.sigma_range**4
    neff = float(u.sum())
    Hi = inv3(H) if neff > 3 else None
    # The first-order term ignores the 3 fitted parameters; correct its small bias.
    cov = (Hi @ S @ Hi) * (neff / max(neff - 3.0, 1.0)) if Hi is not None else np.full((3, 3), np.inf)
    rms = float(math.sqrt(float(e2 @ matched) / n_m)) if n_m else math.inf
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
    )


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
    from roompose.core.deskew import deskew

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
    for _ in range(iterations):
        # While the scale is still wide a subsample is enough; the last steps use every point.
        k = step if scale > opt.scale_final * 1.0001 else 1
        pk, tk = (pts[::k], times[::k]) if k > 1 else (pts, times)
        q = deskew(pk, tk, xi)
        px = np.ascontiguousarray(q[:, 0])
        py = np.ascontiguousarray(q[:, 1])
        ir2 = 1.0 / np.maximum(px * px + py * py, 1e-6) if opt.incidence_weights else None
        _, G, u, _, _ = _linearise(field, px, py, pose, 1.0 / scale, ir2)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        # Normal in the sensor frame: Rᵀ n.
        snx = c * G[0] + s * G[1]
        sny = -s * G[0] + c * G[1]
        J = np.vstack([G[0], G[1], G[2], tk * snx, tk * sny, tk * G[2]])
        Jw = J * u
        H = Jw @ J.T
        g = Jw @ G[3]
        # Priors keep their weight relative to the data when it is subsampled.
        H[3:, 3:] += np.diag(reg / k)
        g[3:] += reg / k * (xi - xi0)
        if prior is not None:
            pm = _with_prior(np.zeros((3, 4)), pose, prior, opt.sigma_range**2 / k)
            H[0:3, 0:3] += pm[:, 0:3]
            g[0:3] += pm[:, 3]
        try:
            d = -np.linalg.solve(H + 1e-12 * np.eye(6), g)
        except np.linalg.LinAlgError:
            break
        pose += d[0:3]
        xi += d[3:6]
        if scale <= opt.scale_final * 1.0001 and abs(d[0]) + abs(d[1]) < 1e-4 and abs(d[2]) < 1e-5:
            break
        # Anneal slowly: six parameters need a few steps per scale to settle.
        scale = max(opt.scale_final, scale * 0.7)
    q = deskew(pts, times, xi)
    res = fit(field, q, pose, opt, scale_start=opt.scale_final, prior=prior)
    try:
        tcov: FloatArray = np.asarray(np.linalg.inv(H)[3:, 3:] * opt.sigma_range**2, dtype=np.float64)
    except np.linalg.LinAlgError:
        tcov = np.full((3, 3), np.inf)
    return res, xi, tcov
