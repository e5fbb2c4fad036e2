"""Does a closed polygon cross itself? A Shamos–Hoey sweep, O(n log n) for n edges.

Only *proper* crossings count: two edges whose interiors cross at a single point (each edge's
end points strictly on opposite sides of the other's line). Touching edges (a shared vertex, a
vertex on another edge) and collinear overlaps do not, so adjacent edges never match.

Why a sweep and not a vectorised all-pairs test: an uploaded room is untrusted, and any
pruning of the all-pairs test (by bounding box, by x-range) has inputs that defeat it (a comb
of long edges over the whole width is O(n²) again). The sweep's bound holds for every input.

Method (Shamos and Hoey 1976): visit the edges' end points in lexicographic (x, y) order —
a sweep line turned by an infinitesimal angle, so vertical edges need no special case and
every above/below decision is an orientation test (which the turn does not change). The edges
the line currently cuts are kept in a treap ordered bottom to top; a crossing, if there is
one, is between two edges that are neighbours in that order at some event before the
leftmost crossing, so only new neighbours are tested: O(n) tests, O(log n) expected per
insertion and deletion.
"""

from __future__ import annotations

import random

import numpy as np

from roompose.core.types import FloatArray

_NIL = -1


def _orient(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> float:
    """Twice the signed area of (a, b, c): > 0 when c is left of a→b."""
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


# Flat kernel, over 60 lines on purpose: the treap lives in flat int lists read by closures, so
# the sweep over an untrusted upload needs no node objects or attribute lookups.
def first_proper_crossing(poly: FloatArray) -> tuple[int, int] | None:
    """Two edges of the closed polygon ``poly`` (k, 2) that properly cross, or None.

    Edge i runs from vertex i to vertex i + 1 (mod k). Returns (i, j) with i < j.
    """
    n = len(poly)
    if n < 4:
        return None
    p = np.asarray(poly, dtype=np.float64)
    q = np.roll(p, -1, axis=0)
    # Orient every edge from its lexicographically smaller end ("left") to the larger.
    swap = (q[:, 0] < p[:, 0]) | ((q[:, 0] == p[:, 0]) & (q[:, 1] < p[:, 1]))
    a = np.where(swap[:, None], q, p)
    b = np.where(swap[:, None], p, q)
    live = np.nonzero((a[:, 0] != b[:, 0]) | (a[:, 1] != b[:, 1]))[0]  # zero-length edges never cross
    ax, ay = a[:, 0].tolist(), a[:, 1].tolist()
    bx, by = b[:, 0].tolist(), b[:, 1].tolist()

    # Events: (x, y, kind) with deletions (kind 0) before insertions (kind 1) at one point:
    # an edge ending and one starting there share only that point, which is no proper crossing.
    m = len(live)
    ex = np.concatenate([b[live, 0], a[live, 0]])
    ey = np.concatenate([b[live, 1], a[live, 1]])
    kind = np.concatenate([np.zeros(m, np.int64), np.ones(m, np.int64)])
    order = np.lexsort((kind, ey, ex))
    edge_of = np.concatenate([live, live])[order].tolist()
    kind_of = kind[order].tolist()

    left = [_NIL] * n
    right = [_NIL] * n
    parent = [_NIL] * n
    rng = random.Random(0x5EED)  # fixed: the same document always takes the same time
    prio = [rng.random() for _ in range(n)]
    root = _NIL

    def crosses(i: int, j: int) -> bool:
        d1 = _orient(ax[j], ay[j], bx[j], by[j], ax[i], ay[i])
        d2 = _orient(ax[j], ay[j], bx[j], by[j], bx[i], by[i])
        if not d1 * d2 < 0:
            return False
        d3 = _orient(ax[i], ay[i], bx[i], by[i], ax[j], ay[j])
        d4 = _orient(ax[i], ay[i], bx[i], by[i], bx[j], by[j])
        return d3 * d4 < 0

    def below(s: int, t: int) -> bool:
        """Is edge s, entering at its left end, below the active edge t there?"""
        o = _orient(ax[t], ay[t], bx[t], by[t], ax[s], ay[s])
        if o == 0:  # s starts on t: the side s leaves to decides
            o = _orient(ax[t], ay[t], bx[t], by[t], bx[s], by[s])
            if o == 0:  # collinear: any fixed order
                return s < t
        return o < 0

    def rotate_up(x: int) -> None:
        nonlocal root
        y = parent[x]
        z = parent[y]
        if left[y] == x:
            left[y] = right[x]
            if right[x] != _NIL:
                parent[right[x]] = y
            right[x] = y
        else:
            right[y] = left[x]
            if left[x] != _NIL:
                parent[left[x]] = y
            left[x] = y
        parent[y] = x
        parent[x] = z
        if z == _NIL:
            root = x
        elif left[z] == y:
            left[z] = x
        else:
            right[z] = x

    def neighbour(x: int, side: list[int], other: list[int]) -> int:
        """In-order predecessor (side=left) or successor (side=right) of x."""
        if side[x] != _NIL:
            x = side[x]
            while other[x] != _NIL:
                x = other[x]
            return x
        y = parent[x]
        while y != _NIL and side[y] == x:
            x, y = y, parent[y]
        return y

    def insert(s: int) -> None:
        nonlocal root
        if root == _NIL:
            root = s
            return
        t = root
        while True:
            side = left if below(s, t) else right
            if side[t] == _NIL:
                side[t] = s
                parent[s] = t
                break
            t = side[t]
        while parent[s] != _NIL and prio[s] < prio[parent[s]]:
            rotate_up(s)

    def delete(s: int) -> None:
        nonlocal root
        while left[s] != _NIL or right[s] != _NIL:
            if right[s] == _NIL or (left[s] != _NIL and prio[left[s]] < prio[right[s]]):
                rotate_up(left[s])
            else:
                rotate_up(right[s])
        y = parent[s]
        if y == _NIL:
            root = _NIL
        elif left[y] == s:
            left[y] = _NIL
        else:
            right[y] = _NIL
        parent[s] = _NIL

    def found(i: int, j: int) -> tuple[int, int]:
        return (i, j) if i < j else (j, i)

    for s, k in zip(edge_of, kind_of, strict=True):
        if k == 1:
            insert(s)
            for nb in (neighbour(s, left, right), neighbour(s, right, left)):
                if nb != _NIL and crosses(s, nb):
                    return found(s, nb)
        else:
            lo = neighbour(s, left, right)
            hi = neighbour(s, right, left)
            delete(s)
            if lo != _NIL and hi != _NIL and crosses(lo, hi):
                return found(lo, hi)
    return None
