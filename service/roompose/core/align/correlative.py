"""Global search: multi-resolution correlative matching with branch and bound.

Olson (2009) and Hess et al. (2016): a score grid (how close each cell is to a wall) and a stack
of max-pooled copies where level h holds the maximum over the 2^h x 2^h window starting at each
cell. Summing a rotated scan's points over level h bounds from above the score of every
translation inside that window, so whole blocks of (x, y) are discarded without visiting them.
Rotations are enumerated at a step where the farthest used point moves about one cell.

The search is level-wise and vectorised: all surviving blocks of one level are scored in one
gather, greedy descents provide the lower bound (from the top, then from the best blocks of
every level from 16-cell blocks down, where they reach within a few % of the best), and
blocks whose bound falls below ``keep`` x the best exact score are pruned. Near-best distinct
leaves are kept on purpose, so the caller can see a symmetric room's twin solutions and report
ambiguity instead of guessing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from roompose.core.align import block_scores
from roompose.core.fields import RoomField
from roompose.core.types import FloatArray

#: Best-bounded blocks whose leaves are scored first (``_Scorer.leaves``).
_FIRST_LEAF_BLOCKS = 64
#: Best-bounded blocks the greedy descents of ``_branch_and_bound`` start from.
_PROBE_BLOCKS = 64
#: Levels at and below which each level's best blocks start descents (blocks of 16 cells).
_PROBE_LEVEL = 4


@dataclass(frozen=True)
class ScoreGrids:
    """uint8 score grids per level (level 0 = exact), all of one shape, flat-indexable."""

    stack: NDArray[np.uint8]  # (L, H, W): level h holds the max over 2^h x 2^h windows
    origin: tuple[float, float]
    res: float
    pad: int  # cells of padding around the room's translation box
    box: tuple[int, int, int, int]  # room translation box in cells: ix0, iy0, ix1, iy1
    max_range: float

    @property
    def width(self) -> int:
        return int(self.stack.shape[2])

    def nbytes(self) -> int:
        return int(self.stack.nbytes)


@dataclass(frozen=True, slots=True)
class Candidate:
    pose: FloatArray  # sensor pose (x, y, theta)
    score: float  # share of the maximum score, [0, 1]


def _block_min(a: NDArray[np.float32], k: int) -> NDArray[np.float32]:
    if k <= 1:
        return a
    h, w = a.shape
    hh, ww = -(-h // k) * k, -(-w // k) * k
    p = np.full((hh, ww), np.inf, dtype=np.float32)
    p[:h, :w] = a
    out: NDArray[np.float32] = p.reshape(hh // k, k, ww // k, k).min(axis=(1, 3))
    return out


def build_score_grids(
    field: RoomField, res: float | None = None, max_range: float = 30.0, depth: int | None = None
) -> ScoreGrids:
    """Score grids from the room field's distance transform (built once per room)."""
    area = field.shape[0] * field.shape[1] * field.res**2
    if res is None:
        res = 0.1 if area < 4000.0 else 0.2
    k = max(1, round(res / field.res))
    res = field.res * k
    dist = _block_min(field.dist, k)
    # Score: a Gaussian of the distance with sigma = one cell, so a point within a cell of a
    # wall scores high and one beyond ~3 cells scores nothing.
    sc = np.exp(-0.5 * (dist.astype(np.float64) / res) ** 2)
    core = np.round(255.0 * sc).astype(np.uint8)
    h0, w0 = core.shape
    if depth is None:
        depth = max(1, min(7, math.ceil(math.log2(max(2, max(h0, w0) / 3.0)))))
    pad = math.ceil(max_range / res) + (1 << depth) + 2
    h, w = h0 + 2 * pad, w0 + 2 * pad
    # One array for all levels: the compiled descents read every level from it.
    stack = np.zeros((depth + 1, h, w), dtype=np.uint8)
    stack[0, pad : pad + h0, pad : pad + w0] = core
    for lv in range(1, depth + 1):
        s = 1 << (lv - 1)
        cur = stack[lv - 1]
        nxt = cur.copy()
        # max over [i, i + 2^lv) from two windows of 2^(lv-1), per axis.
        np.maximum(nxt[:, :-s], cur[:, s:], out=nxt[:, :-s])
        out = stack[lv]
        out[:] = nxt
        np.maximum(out[:-s, :], nxt[s:, :], out=out[:-s, :])
    ox = field.origin[0] - pad * res
    oy = field.origin[1] - pad * res
    box = (pad, pad, pad + w0, pad + h0)
    return ScoreGrids(stack, (ox, oy), res, pad, box, max_range)


def _select_points(pts: FloatArray, max_range: float, n_points: int) -> FloatArray:
    r = np.hypot(pts[:, 0], pts[:, 1])
    keep = pts[r <= max_range]
    if keep.shape[0] > n_points:
        keep = keep[np.linspace(0, keep.shape[0] - 1, n_points).astype(np.intp)]
    return keep


@dataclass(frozen=True, slots=True)
class _Blocks:
    """Search blocks: rotation index and lower-left cell (x, y) of each, all (k,) int64."""

    t: NDArray[np.int64]
    x: NDArray[np.int64]
    y: NDArray[np.int64]

    def __getitem__(self, sel: NDArray[np.intp] | NDArray[np.bool_] | slice) -> _Blocks:
        return _Blocks(self.t[sel], self.x[sel], self.y[sel])

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True, slots=True)
class _Scorer:
    """Scores blocks of one search: the rotated points' flat offsets into the padded grids.

    Points of one rotation that fall in the same cell read the same cell at every translation,
    so each rotation keeps its distinct cells and how many points fall in each (``weights``;
    padding cells weigh 0): a scan's 250 points fill about 135 cells at 0.1 m, and the sum of
    weight x cell is the same integer as the sum over the points."""

    grids: ScoreGrids
    cells: NDArray[np.int32]  # (n_theta, m) flat offsets of the distinct cells per rotation
    weights: NDArray[np.uint16]  # (n_theta, m) points per cell
    n_points: int  # points per rotation (every row of weights sums to it)
    ix1: int  # exclusive end of the translation box (cells)
    iy1: int

    @staticmethod
    def of(grids: ScoreGrids, pts: FloatArray, thetas: FloatArray, ix1: int, iy1: int) -> _Scorer:
        """The scorer of the sensor-frame points ``pts`` (n, 2) turned by each of ``thetas``."""
        cells, weights = block_scores.rotated_cells(pts, thetas, grids.res, grids.width)
        return _Scorer(grids, cells, weights, int(pts.shape[0]), ix1, iy1)

    def score(self, level: int, b: _Blocks) -> NDArray[np.int64]:
        """Summed level-``level`` score of every block (an upper bound below level 0)."""
        return self._shifted_scores(level, b, (0,))[:, 0]

    def _shifted_scores(self, level: int, b: _Blocks, shifts: tuple[int, ...]) -> NDArray[np.int64]:
        """(k, len(shifts)) level-``level`` scores of every block moved by each flat cell
        offset in ``shifts`` (``block_scores.shifted_scores``)."""
        return block_scores.shifted_scores(self.grids.stack[level].reshape(-1), self.cells, self.weights,
                                           b.t, b.x, b.y, self.grids.width, shifts, self.n_points)

    def _child_mask(self, b: _Blocks, half: int) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """x and y of the four half-size blocks of every block, and which lie inside the box."""
        x4, y4 = block_scores.children_xy(b.x, b.y, half)
        return x4, y4, (x4 < self.ix1) & (y4 < self.iy1)

    def children(self, b: _Blocks, half: int) -> _Blocks:
        """The four half-size blocks of every block that lie inside the translation box."""
        x4, y4, ok = self._child_mask(b, half)
        return _Blocks(np.repeat(b.t, 4)[ok], x4[ok], y4[ok])

    def child_scores(self, level: int, b: _Blocks, half: int) -> NDArray[np.int64]:
        """(k, 4) level-``level`` scores of the four half-size blocks of every block, in
        ``_child_mask`` order, inside the box or not.

        The four children of a block share its rotation, so a child's cells are the parent's
        shifted by a constant (the padding keeps the cells of children outside the box inside
        the grid)."""
        W = self.grids.width
        return self._shifted_scores(level, b, (0, half, half * W, half * W + half))

    def score_children(self, level: int, b: _Blocks, half: int) -> tuple[_Blocks, NDArray[np.int64]]:
        """``children(b, half)`` and their level-``level`` scores (``score``), in that order."""
        t, x, y, s = block_scores.inside_children(b.t, b.x, b.y, self.child_scores(level, b, half),
                                                  half, self.ix1, self.iy1)
        return _Blocks(t, x, y), s

    def leaves(self, b: _Blocks, bounds: NDArray[np.int64], keep: float,
               best_lb: int) -> tuple[_Blocks, NDArray[np.int64], int]:
        """``score_children(0, b, 1)`` without the children no leaf of which can reach ``keep``
        x the best score, and the best score (at least ``best_lb``).

        The best-bounded blocks are scored first; of the others only those bounded at least
        ``keep`` x the best leaf so far: the leaves of the rest are below it, so the caller's
        final cut would drop them, and none can raise the best. The leaves returned are the
        ones that cut keeps, in ``score_children`` order (the caller's sort of them is then
        the same)."""
        x4, y4, ok = self._child_mask(b, 1)
        ok4 = ok.reshape(-1, 4)
        out = np.full((len(b), 4), -1, dtype=np.int64)  # -1: not scored
        first = _top(bounds, _FIRST_LEAF_BLOCKS)
        done = np.zeros(len(b), dtype=bool)
        for sel in (first, None):
            if sel is None:
                sel = np.flatnonzero(~done & (bounds >= keep * best_lb))
            s4 = self.child_scores(0, b[sel], 1)
            out[sel] = s4
            done[sel] = True
            inside = s4[ok4[sel]]
            if inside.shape[0]:
                best_lb = max(best_lb, int(inside.max()))
        flat = out.reshape(-1)
        scored = ok & (flat >= 0)
        return _Blocks(np.repeat(b.t, 4)[scored], x4[scored], y4[scored]), flat[scored], best_lb


def _top(scores: NDArray[np.int64], k: int) -> NDArray[np.intp]:
    """Indices of ``k`` highest scores (all when there are no more), in no order."""
    if len(scores) <= k:
        return np.arange(len(scores))
    out: NDArray[np.intp] = np.argpartition(-scores, k)[:k]
    return out


def _best_first(scores: NDArray[np.int64], b: _Blocks, k: int) -> NDArray[np.bool_]:
    """Mask of the ``k`` highest ``scores`` (n,) of the blocks ``b``, n > k; ties at the k-th
    value go to the blocks of lowest hash of (t, x, y).

    The coarse bounds saturate (every point within a block's window of a wall reads 255), so
    many blocks tie at the budget's cut. A fixed key per block makes the blocks kept
    independent of which lower blocks are in the list and where: a better lower bound, which
    only drops lower blocks, then changes nothing the search reports. A hash, not the list's
    order, so that the tied blocks kept are spread over the headings and the box rather than
    taken from its first headings."""
    v = int(np.partition(scores, len(scores) - k)[len(scores) - k])
    sel: NDArray[np.bool_] = scores > v
    tied = np.flatnonzero(scores == v)
    need = k - int(np.count_nonzero(sel))
    if need < len(tied):
        # Multiplicative hashing of the heading and cell, kept to 32 bits.
        key = ((b.t[tied] * 73856093) ^ (b.x[tied] * 19349663) ^ (b.y[tied] * 83492791)) & 0xFFFFFFFF
        tied = tied[np.argpartition(key, need)[:need]] if need > 0 else tied[:0]
    sel[tied] = True
    return sel


def _window(grids: ScoreGrids, region: tuple[float, float, float, float] | None) -> tuple[int, int, int, int]:
    """Translation box in cells (ix0, iy0, ix1, iy1): the room's, cut to ``region`` (m)."""
    res = grids.res
    ix0, iy0, ix1, iy1 = grids.box
    if region is not None:
        ix0 = max(ix0, math.floor((region[0] - grids.origin[0]) / res))
        iy0 = max(iy0, math.floor((region[1] - grids.origin[1]) / res))
        ix1 = min(ix1, math.ceil((region[2] - grids.origin[0]) / res) + 1)
        iy1 = min(iy1, math.ceil((region[3] - grids.origin[1]) / res) + 1)
    return ix0, iy0, ix1, iy1


def _rotations(sel: FloatArray, res: float, theta_center: float, theta_halfwidth: float,
               theta_step: float | None) -> FloatArray:
    """Headings to enumerate (rad): the 90th-percentile point moves about one cell per step."""
    r = np.hypot(sel[:, 0], sel[:, 1])
    r90 = float(np.percentile(r, 90)) if sel.shape[0] else 1.0
    step = theta_step or float(np.clip(res / max(r90, 0.5), math.radians(0.25), math.radians(3.0)))
    if theta_halfwidth >= math.pi - 1e-9:
        return np.arange(-math.pi, math.pi, step)
    m = max(1, math.ceil(theta_halfwidth / step))
    out: FloatArray = np.asarray(theta_center + step * np.arange(-m, m + 1), dtype=np.float64)
    return out


def _descend(sc: _Scorer, lv: int, b: _Blocks) -> tuple[_Blocks, NDArray[np.int64]]:
    """Greedy descents from the level-``lv`` blocks ``b``: the leaf each reaches and its score
    (the best of them is a lower bound of the best score).

    The descents run side by side (``block_scores.descend``); each takes its first best child
    inside the box (a block's first child, at its own corner, always is)."""
    x, y, leaf = block_scores.descend(sc.grids.stack, sc.cells, sc.weights, b.t, b.x, b.y, lv,
                                      sc.ix1, sc.iy1, sc.n_points)
    return _Blocks(b.t, x, y), leaf


def _branch_and_bound(sc: _Scorer, top: int, blocks: _Blocks, scores: NDArray[np.int64],
                      keep: float, max_blocks: int) -> tuple[_Blocks, NDArray[np.int64]]:
    """Level by level down to single cells, pruning blocks bounded below ``keep`` x the best;
    the leaves at least ``keep`` x the best seen, best first."""
    # Greedy descents from the best few blocks give the lower bound the pruning needs. From the
    # top they reach 30-70 % of the best on the real logs' searches, which prunes nothing (the
    # budget alone cut those levels); from 16-cell blocks down they reach within a few % of it.
    probes = [_descend(sc, top, blocks[_top(scores, _PROBE_BLOCKS)])] if top > 0 else []
    best_lb = max((int(p[1].max(initial=0)) for p in probes), default=0)
    for lv in range(top, 0, -1):
        if lv <= _PROBE_LEVEL and lv < top and len(blocks):
            probes.append(_descend(sc, lv, blocks[_top(scores, _PROBE_BLOCKS)]))
            best_lb = max(best_lb, int(probes[-1][1].max(initial=0)))
        alive = scores >= keep * best_lb
        blocks, scores = blocks[alive], scores[alive]
        if len(blocks) > max_blocks:
            # Bounded work: keep the most promising blocks (the search becomes approximate).
            sel = _best_first(scores, blocks, max_blocks)
            blocks, scores = blocks[sel], scores[sel]
        if lv == 1:
            blocks, scores, best_lb = sc.leaves(blocks, scores, keep, best_lb)
        else:
            blocks, scores = sc.score_children(lv - 1, blocks, 1 << (lv - 1))
    # The descents' leaves that the levels did not reach (the budget cut the way to them) join
    # the result: the search reports the best it has seen. Appended, so that when the levels
    # found them all the list and its order are what the levels alone give.
    none = np.zeros(0, dtype=np.int64)
    pt = np.concatenate([none] + [p[0].t for p in probes])
    px = np.concatenate([none] + [p[0].x for p in probes])
    py = np.concatenate([none] + [p[0].y for p in probes])
    ps = np.concatenate([none] + [p[1] for p in probes])
    best_lb = max(best_lb, int(scores.max(initial=0)), int(ps.max(initial=0)))
    alive = scores >= keep * best_lb
    blocks, scores = blocks[alive], scores[alive]
    up = ps >= keep * best_lb
    if up.any():
        key = (pt[up] << 42) | (py[up] << 21) | px[up]
        key, first = np.unique(key, return_index=True)  # a leaf two descents reached: once
        new = ~np.isin(key, (blocks.t << 42) | (blocks.y << 21) | blocks.x)
        pick = np.flatnonzero(up)[np.sort(first[new])]
        blocks = _Blocks(np.concatenate([blocks.t, pt[pick]]), np.concatenate([blocks.x, px[pick]]),
                         np.concatenate([blocks.y, py[pick]]))
        scores = np.concatenate([scores, ps[pick]])
    order = np.argsort(-scores)
    return blocks[order], scores[order]


def _distinct(grids: ScoreGrids, thetas: FloatArray, leaves: _Blocks, scores: NDArray[np.int64],
              n: int, max_candidates: int, separation: tuple[float, float]) -> list[Candidate]:
    """Non-maximum suppression of the sorted leaves: distinct solutions are more than
    ``separation`` (m, rad) apart in position or heading."""
    res = grids.res
    px = grids.origin[0] + (leaves.x + 0.5) * res
    py = grids.origin[1] + (leaves.y + 0.5) * res
    th = thetas[leaves.t]
    out: list[Candidate] = []
    taken = np.zeros(scores.shape[0], dtype=bool)
    for i in range(min(scores.shape[0], 2000)):
        if taken[i]:
            continue
        pose = np.array([px[i], py[i], float(th[i])])
        out.append(Candidate(pose, float(scores[i]) / (255.0 * n)))
        if len(out) >= max_candidates:
            break
        dth = np.abs(np.remainder(th - th[i] + math.pi, 2 * math.pi) - math.pi)
        near = (np.hypot(px - px[i], py - py[i]) < separation[0]) & (dth < separation[1])
        taken |= near
    return out


def search(
    grids: ScoreGrids,
    pts: FloatArray,
    region: tuple[float, float, float, float] | None = None,
    theta_center: float = 0.0,
    theta_halfwidth: float = math.pi,
    n_points: int = 120,
    keep: float = 0.92,
    max_candidates: int = 6,
    max_blocks: int = 8_000,
    theta_step: float | None = None,
    separation: tuple[float, float] = (0.5, math.radians(10.0)),
) -> list[Candidate]:
    """Best sensor poses for the sensor-frame points ``pts`` (n, 2), best first.

    ``region`` = (xmin, ymin, xmax, ymax) limits the translation (default: the room's box);
    ``theta_center ± theta_halfwidth`` limits the heading. Returns up to ``max_candidates``
    distinct local maxima with score ≥ ``keep`` x the best: further apart than ``separation``
    (m, rad) in position or heading.
    """
    sel = _select_points(pts, grids.max_range, n_points)
    n = sel.shape[0]
    if n < 5:
        return []
    ix0, iy0, ix1, iy1 = _window(grids, region)
    if ix1 <= ix0 or iy1 <= iy0:
        return []
    thetas = _rotations(sel, grids.res, theta_center, theta_halfwidth, theta_step)
    sc = _Scorer.of(grids, sel, thetas, ix1, iy1)
    # The coarsest level actually useful for this box.
    span = max(ix1 - ix0, iy1 - iy0)
    top = min(grids.stack.shape[0] - 1, max(0, math.ceil(math.log2(max(span, 1)))))
    sz = 1 << top
    bx = np.arange(ix0, ix1, sz, dtype=np.int64)
    by = np.arange(iy0, iy1, sz, dtype=np.int64)
    blocks = _Blocks(np.repeat(np.arange(len(thetas)), len(bx) * len(by)),
                     np.tile(np.repeat(bx, len(by)), len(thetas)),
                     np.tile(np.tile(by, len(bx)), len(thetas)))
    leaves, scores = _branch_and_bound(sc, top, blocks, sc.score(top, blocks), keep, max_blocks)
    if scores.shape[0] == 0:
        return []
    return _distinct(grids, thetas, leaves, scores, n, max_candidates, separation)
