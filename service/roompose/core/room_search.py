"""Searching one room for a scan's pose: correlative candidates, their fits, and ambiguity.

``RoomSearch`` holds what a search needs of the room (its field, score grids and symmetries)
and answers: the fit of a hint (``refine``), the best fit of a list of searches with whether a
distinct twin fits as well (``run``, ``pick``), and the candidates within reach of a pose after
a gap (``sparse_fits``). Which searches to run, and what their result means for the track, is
the localizer's (``core.localizer``, ``core.track_state``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from roompose.core.align import correlative, gn
from roompose.core.fields import RoomField, room_symmetries
from roompose.core.geom import compose
from roompose.core.localizer_options import LocalizerOptions
from roompose.core.prefilter import FilteredPoints
from roompose.core.room import Room
from roompose.core.track_state import Track
from roompose.core.types import FloatArray, Scan

Fit = tuple[gn.FitResult, FloatArray]
"""A fit and the twist (3,) of its scan."""
Prior = tuple[FloatArray, FloatArray]
"""A prior pose (3,) and its information matrix (3, 3)."""


@dataclass(frozen=True, slots=True)
class SearchArea:
    """Where a correlative search looks (``correlative.search``'s defaults: everywhere)."""

    region: tuple[float, float, float, float] | None = None  # xmin, ymin, xmax, ymax (m)
    theta_center: float = 0.0
    theta_halfwidth: float = math.pi


def box_around(center: FloatArray, r: float) -> tuple[float, float, float, float]:
    """The square region ±``r`` (m) around a pose's position."""
    return (center[0] - r, center[1] - r, center[0] + r, center[1] + r)


def position_std(cov: FloatArray) -> float:
    """The larger of the x and y std (m) of a (3, 3) covariance."""
    return math.sqrt(max(float(cov[0, 0]), float(cov[1, 1])))


class RoomSearch:
    """Searches and fits over one room's field (built once per localizer)."""

    def __init__(self, room: Room, field: RoomField, options: LocalizerOptions, fit_opt: gn.FitOptions) -> None:
        self.room = room
        self.field = field
        self.options = options
        self._fit_opt = fit_opt
        g = options.grid
        # Big rooms repeat themselves (rack aisles): the global search there uses farther
        # returns (cross aisles, outer walls tell the rows apart), more blocks and candidates.
        xmin, ymin, xmax, ymax = room.bounds()
        big = (xmax - xmin) * (ymax - ymin) > g.big_room_m2
        self.grids = (
            correlative.build_score_grids(field, max_range=g.big_search_range_m if big else g.search_range_m)
            if not field.empty else None
        )
        # Turns that map the room onto itself: their twins are reported, never guessed between.
        self.symmetries = room_symmetries(room, field)
        self._blocks = g.big_search_blocks if big else g.search_blocks
        self._candidates = g.big_search_candidates if big else g.search_candidates


    def sparse_fits(self, fp: FilteredPoints, tr: Track, dt: float) -> list[tuple[float, gn.FitResult]]:
        """Fits from the candidates within reach of the last pose, best score first."""
        assert self.grids is not None
        s = self.options.search
        # The reach: where the vehicle can have gone, widened by how unsure the last pose is
        # (after an ambiguous frame the twins' spread is in its covariance). Beyond the hint
        # radius the whole room is searched, so a "unique" pose is unique in the room.
        anchor_std = position_std(tr.cov) if tr.doubtful else 0.0
        r = min(s.hint_radius, s.sparse_base_m + s.search_speed * dt) + s.sparse_anchor_sigmas * anchor_std
        hw = min(math.pi, s.sparse_base_rad + s.search_turn_rate * dt
                 + (s.sparse_anchor_sigmas * math.sqrt(float(tr.cov[2, 2])) if tr.doubtful else 0.0))
        p = tr.T_room_sensor
        region = box_around(p, r) if r <= s.hint_radius else None
        cands = correlative.search(
            self.grids, fp.xy, region=region,
            theta_center=float(p[2]), theta_halfwidth=hw if region is not None else math.pi,
            n_points=max(s.reloc_points, s.sparse_points), keep=s.sparse_keep,
            max_candidates=s.sparse_candidates,
            max_blocks=self.region_blocks(hw) if region is not None else self._blocks,
        )
        scored: list[tuple[float, gn.FitResult]] = []
        # The last frame's twins are followed too: the rival check must see them again.
        for start in [c.pose for c in cands] + list(tr.rivals):
            res = gn.fit(self.field, fp.xy, start, self._fit_opt, scale_start=s.hint_scale_m, ranges=fp.ranges)
            d = math.hypot(*(res.pose[:2] - p[:2]))
            dth = abs(math.remainder(float(res.pose[2] - p[2]), 2 * math.pi))
            if (region is not None and d > r + s.sparse_slack_m) or not np.all(np.isfinite(res.covariance)):
                continue
            # Near-ties go to the candidate nearer the last pose.
            scored.append((res.matched_ratio - s.sparse_tie_per_m * d - s.sparse_tie_per_rad * dth, res))
        scored.sort(key=lambda sr: -sr[0])
        return scored

    def near_basins(self, fp: FilteredPoints, best: gn.FitResult) -> list[gn.FitResult]:
        """Refits of ``best`` from ``near_basin_probe_m`` along the weakest axis of its position
        covariance, both ways, that settled more than ``near_basin_min_m`` from it and match
        within ``sparse_rival_margin`` of its points, having converged (a refit that ran out of
        iterations is on a slope, not in a minimum).

        The covariance of one fit is the curvature of its own minimum: a view whose structure
        repeats a few decimetres apart (the fronts of a corridor's doors and shelves) has
        other minima that fit as well, and without a motion prior nothing picks between them
        (orebro, map from the odd scans: two minima 0.29 m apart with 94 of 110 points each,
        the fit's σ 2.4 cm, the pose reported 0.39 m off). The correlative candidates cannot
        show them: minima closer than the search's separation are merged. Only the weakest
        axis: it is the one a corridor's repeats leave free; refits along the other axis too
        cost twice as much and, on the eight CARMEN logs, made only right frames ``coasting``
        (docs/realdata.md, "Another map of the same places").
        """
        s = self.options.search
        tol = max(s.ambiguity_points, s.sparse_rival_margin * best.n_points)
        pos_cov = best.covariance[:2, :2]
        if not np.all(np.isfinite(pos_cov)):
            return []
        weakest = np.linalg.eigh(pos_cov)[1][:, -1]  # eigh: ascending, the last is the weakest
        out: list[gn.FitResult] = []
        for sign in (1.0, -1.0):
            start = best.pose.copy()
            start[:2] += sign * s.near_basin_probe_m * weakest
            f = gn.fit(self.field, fp.xy, start, self._fit_opt, scale_start=s.hint_scale_m,
                       ranges=fp.ranges)
            d = math.hypot(*(f.pose[:2] - best.pose[:2]))
            if f.converged and np.all(np.isfinite(f.covariance)) \
                    and f.n_matched >= best.n_matched - tol and d > s.near_basin_min_m:
                out.append(f)
        return out

    def distinct(self, a: FloatArray, b: FloatArray) -> bool:
        """Whether two poses (3,) are different solutions, not one solution twice."""
        s = self.options.search
        dth = abs(math.remainder(float(a[2] - b[2]), 2 * math.pi))
        return math.hypot(*(a[:2] - b[:2])) > s.distinct_xy_m or dth > s.distinct_theta

    def region_blocks(self, theta_halfwidth: float) -> int:
        """Branch-and-bound blocks per level for a region searched over ± ``theta_halfwidth``."""
        g = self.options.grid
        return round(g.search_blocks * max(1.0, theta_halfwidth / g.search_blocks_halfwidth))

    def tie_points(self, n_points: int) -> float:
        """Matched points within which two distinct poses explain a scan of ``n_points``
        equally well."""
        s = self.options.search
        return max(s.ambiguity_points, s.rival_margin * n_points)

    def rival(self, best: gn.FitResult, others: list[gn.FitResult]) -> gn.FitResult | None:
        """A distinct pose that matches about as many points as ``best`` (the search after a
        gap: ``sparse_rival_margin``)."""
        s = self.options.search
        tol = max(s.ambiguity_points, s.sparse_rival_margin * best.n_points)
        for f in others:
            if self.distinct(f.pose, best.pose) and f.n_matched >= best.n_matched - tol:
                return f
        return None


    def reflector_matches(self, scan: Scan, T_room_sensor: FloatArray) -> int:
        """How many of the device's reflector observations lie on a room landmark."""
        lms = self.room.reflectors()
        if not scan.reflectors or not lms:
            return 0
        obs = []
        for r in scan.reflectors:
            if r.x is not None and r.y is not None:
                obs.append((r.x, r.y))
            elif r.distance is not None and r.bearing is not None:
                obs.append((r.distance * math.cos(r.bearing), r.distance * math.sin(r.bearing)))
        if not obs:
            return 0
        o = np.asarray(obs)
        pose = T_room_sensor
        c, s = math.cos(pose[2]), math.sin(pose[2])
        wx = c * o[:, 0] - s * o[:, 1] + pose[0]
        wy = s * o[:, 0] + c * o[:, 1] + pose[1]
        L = np.array([[lm.x, lm.y] for lm in lms])
        d = np.hypot(wx[:, None] - L[None, :, 0], wy[:, None] - L[None, :, 1]).min(axis=1)
        return int((d < self.options.search.reflector_match_m).sum())


    def refine(self, scan: Scan, fp: FilteredPoints, init: FloatArray, scale: float,
                prior: Prior | None) -> Fit:
        """A search result's fit. The motion is unknown here: fit the pose and the twist during
        the scan jointly, and keep the twist only when the scan shows it (a standing vehicle's
        twist is noise)."""
        if not self.options.sensor.deskew or scan.duration() <= 0.0:
            return gn.fit(self.field, fp.xy, init, self._fit_opt, scale_start=scale,
                          ranges=fp.ranges, prior=prior), np.zeros(3)
        res, tw, tcov = gn.fit_with_twist(self.field, fp.xy, fp.times, init, None, self._fit_opt,
                                          scale, prior=prior)
        # A single scan pins the twist to a few cm/s only: keep it when it is significant.
        try:
            chi2 = float(tw @ np.linalg.solve(tcov, tw))
        except np.linalg.LinAlgError:
            chi2 = 0.0
        if not chi2 > self.options.search.twist_chi2:
            res = gn.fit(self.field, fp.xy, res.pose, self._fit_opt,
                         scale_start=self._fit_opt.scale_final, ranges=fp.ranges, prior=prior)
            tw = np.zeros(3)
        return res, tw


    def run(self, scan: Scan, fp: FilteredPoints, fits: list[Fit], searches: list[SearchArea],
                near: FloatArray | None, prior: Prior | None, min_areas: int = 0,
                ) -> tuple[Fit, bool] | None:
        """Run the searches in order until a pose is unambiguous; the best fit and whether it
        is ambiguous, or None. The first ``min_areas`` searches run whatever the fits say: a
        fit in doubt refitted from the same start lands in the same basin, unambiguously."""
        assert self.grids is not None
        best = self.pick(fits, fp.xy, scan, near)
        searched_region = False
        for k, area in enumerate(searches):
            # Done when unambiguous; an ambiguity found near a hint is not resolved by
            # searching the whole room, so it is reported as it is.
            if k >= min_areas and best is not None and (not best[1] or searched_region):
                break
            searched_region = searched_region or area.region is not None
            self.search_area(scan, fp, fits, area, prior)
            best = self.pick(fits, fp.xy, scan, near)
        return best


    def search_area(self, scan: Scan, fp: FilteredPoints, fits: list[Fit], area: SearchArea,
                     prior: Prior | None) -> None:
        """One correlative search of ``area``; its best candidates' fits are added to ``fits``."""
        s = self.options.search
        quick = self.quick_fits(fp, area, prior)
        fits += [self.refine(scan, fp, q.pose, s.refine_scale_m, prior) for q in quick[:s.refine_best]]

    def quick_fits(self, fp: FilteredPoints, area: SearchArea, prior: Prior | None) -> list[gn.FitResult]:
        """The correlative candidates of ``area``, each with a plain fit (no twist), the best
        matched first: what ranks them before the joint fits, and a cheap look at an area."""
        assert self.grids is not None
        s = self.options.search
        region = area.region
        small = region is not None and (region[2] - region[0]) * (region[3] - region[1]) \
            <= self.options.grid.small_region_m2
        cands = correlative.search(
            self.grids, fp.xy, region=region, theta_center=area.theta_center,
            theta_halfwidth=area.theta_halfwidth, n_points=s.reloc_points,
            # Not scaled with the heading range as the gap search is: in the warehouse bench
            # a hinted ±180° search found the same 18 of 20 at twice the cost.
            max_blocks=self.options.grid.search_blocks if small else self._blocks,
            max_candidates=self._candidates,
        )
        # A plain fit ranks the candidates; only the best few get the joint pose+twist fit.
        quick = [gn.fit(self.field, fp.xy, c.pose, self._fit_opt, scale_start=s.hint_scale_m,
                        ranges=fp.ranges, prior=prior) for c in cands]
        quick.sort(key=lambda f: -f.n_matched)
        return quick


    def pick(self, fits: list[Fit], pts: FloatArray, scan: Scan, near: FloatArray | None,
              ) -> tuple[Fit, bool] | None:
        """The best fit that matches enough, and whether a distinct twin matches as well."""
        s = self.options.search
        pairs = [ft for ft in fits if ft[0].matched_ratio >= self.options.integrity.reloc_min_matched
                 and bool(np.all(np.isfinite(ft[0].covariance)))]
        if not pairs:
            return None
        pairs.sort(key=lambda ft: -ft[0].matched_ratio)
        best = pairs[0][0]
        group = [pairs[0]] + [
            ft for ft in pairs[1:]
            if best.n_matched - ft[0].n_matched < max(s.ambiguity_points, s.ambiguity_margin * best.n_points)
            and self.distinct(ft[0].pose, best.pose)
        ]
        # A symmetric room's twins fit exactly as well even when the search did not visit them.
        for sym in self.symmetries:
            twin = compose(sym, best.pose)
            if all(math.hypot(*(twin[:2] - ft[0].pose[:2])) > s.distinct_xy_m for ft in group):
                tres = gn.fit(self.field, pts, twin, self._fit_opt, scale_start=self._fit_opt.scale_final)
                group.append((tres, pairs[0][1]))
        if len(group) == 1:
            return pairs[0], False
        return self.break_tie(group, scan, near, pairs[0])


    def break_tie(self, group: list[Fit], scan: Scan, near: FloatArray | None,
                   first: Fit) -> tuple[Fit, bool]:
        """Symmetry breakers: the device's reflectors, then the prior; else ambiguous."""
        s = self.options.search
        refl = [self.reflector_matches(scan, ft[0].pose) for ft in group]
        if max(refl) > 0 and refl.count(max(refl)) == 1:
            return group[int(np.argmax(refl))], False
        if near is not None:
            d = [math.hypot(*(ft[0].pose[:2] - near[:2]))
                 + s.prior_tie_m_per_rad * abs(math.remainder(float(ft[0].pose[2] - near[2]), 2 * math.pi))
                 for ft in group]
            order = np.argsort(d)
            if d[order[0]] < s.prior_tie_ratio * d[order[1]]:
                return group[int(order[0])], False
        return first, True
