"""Phase 5: corners and marker landmarks, the corner classifier's labels, and the walls.

Corners found in many frames at the same room position label every curvature peak of the data
set, and the corner MLP is trained on them. When the corners close into simple polygons whose
edges are all supported by the reference points, they become the ``walls``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from roompose.core import corners as corner_mod
from roompose.core.deskew import deskew
from roompose.core.geom import transform_points
from roompose.core.survey.frames import Frame
from roompose.core.types import FloatArray


@dataclass(frozen=True)
class Labelled:
    """The consistent corners and the labelled curvature peaks of the sampled frames."""

    corners: FloatArray  # (c, 2) corner landmarks, standard frame
    features: FloatArray  # (p, N_FEATURES) every sampled frame's candidate features
    labels: NDArray[np.int64]  # (p,) NONE / CORNER / MARKER


def _cluster(pts: FloatArray, frame_of: NDArray[np.int64], radius: float, min_frames: int) -> FloatArray:
    """Centres (c, 2) of tight clusters of points (n, 2) seen in at least ``min_frames``."""
    if len(pts) == 0:
        return np.zeros((0, 2))
    tree = cKDTree(pts)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    n = len(pts)
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else coo_matrix((n, n))
    ncomp, lab = connected_components(adj, directed=False)
    out = []
    for c in range(ncomp):  # loop over clusters (tens), not points
        m = lab == c
        if len(np.unique(frame_of[m])) >= min_frames:
            p = pts[m]
            med = np.median(p, axis=0)
            if float(np.median(np.hypot(*(p - med).T))) < 0.03:
                out.append(med)
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def _supported_edges(corners: FloatArray, tree: cKDTree) -> NDArray[np.bool_]:
    """(k, k): corner pairs whose straight edge runs along reference points."""
    k = len(corners)
    edges = np.zeros((k, k), dtype=bool)
    for i in range(k):
        for j in range(i + 1, k):
            a, b = corners[i], corners[j]
            length = float(np.hypot(*(b - a)))
            if length < 0.1:
                continue
            t = np.linspace(0.04 / length, 1 - 0.04 / length, max(int(length / 0.02), 3))
            s = a[None, :] + t[:, None] * (b - a)[None, :]
            d, _ = tree.query(s, distance_upper_bound=0.05)
            edges[i, j] = edges[j, i] = bool((d < 0.04).mean() >= 0.9)
    return edges


def _drop_composite_edges(corners: FloatArray, edges: NDArray[np.bool_]) -> None:
    """An edge that passes another corner is the union of two shorter edges: drop it."""
    k = len(corners)
    for i in range(k):
        for j in range(i + 1, k):
            if not edges[i, j]:
                continue
            a, b = corners[i], corners[j]
            ab = b - a
            L2 = float(ab @ ab)
            t = ((corners - a) @ ab) / L2
            perp = np.abs((corners[:, 0] - a[0]) * ab[1] - (corners[:, 1] - a[1]) * ab[0]) / math.sqrt(L2)
            inner = (t > 0.02) & (t < 0.98) & (perp < 0.05)
            inner[[i, j]] = False
            if inner.any():
                edges[i, j] = edges[j, i] = False


def _cycle(edges: NDArray[np.bool_], members: NDArray[np.intp]) -> list[int] | None:
    """The corner order around a component whose every corner has two edges, if it closes."""
    cyc = [int(members[0])]
    prev = -1
    while True:
        cur = cyc[-1]
        # Every corner has two edges (the caller's condition): one leads back to ``prev``, so
        # after the first step the other is the only way on (the first step takes either).
        nxt = next(int(q) for q in np.flatnonzero(edges[cur]) if q != prev)
        if nxt == cyc[0]:
            break
        prev = cur
        cyc.append(nxt)
        if len(cyc) > len(members):
            break
    return cyc if len(cyc) == len(members) else None


def _area(p: FloatArray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))


def polygons(corners: FloatArray, ref: FloatArray) -> list[FloatArray]:
    """Simple polygons through the corners (c, 2) whose every edge runs along reference points
    (m, 2); the outer (largest) first."""
    if len(corners) < 3 or len(ref) == 0:
        return []
    edges = _supported_edges(corners, cKDTree(ref))
    _drop_composite_edges(corners, edges)
    deg = edges.sum(axis=1)
    ncomp, lab = connected_components(coo_matrix(edges), directed=False)
    polys: list[FloatArray] = []
    for c in range(ncomp):
        members = np.flatnonzero(lab == c)
        if len(members) < 3 or not (deg[members] == 2).all():
            continue
        cyc = _cycle(edges, members)
        if cyc is not None:
            polys.append(corners[cyc])
    polys.sort(key=_area, reverse=True)
    return polys


def _detect_world(frames: list[Frame], poses: FloatArray, tw: FloatArray, which: Sequence[int],
                  ) -> tuple[list[corner_mod.Candidates], list[FloatArray]]:
    """Corner candidates of the frames ``which`` and their positions in the room frame."""
    cands, worlds = [], []
    for k in which:
        f = frames[k]
        xy = deskew(f.xy, f.times, tw[k], series=False)[f.cmask]
        c = corner_mod.detect(xy, circular=f.circular)
        pos = np.where(np.isnan(c.refined), c.peak, c.refined)
        cands.append(c)
        worlds.append(transform_points(poses[k], pos) if c.n else np.zeros((0, 2)))
    return cands, worlds


def _consistent_corners(cands: list[corner_mod.Candidates], cworld: list[FloatArray],
                        n_sampled: int, ref: FloatArray) -> FloatArray:
    """Rule-labelled corners seen at the same room position in many sampled frames."""
    rule_pts = [w[corner_mod.rule_labels(c) == corner_mod.CORNER] for c, w in zip(cands, cworld, strict=True)]
    cf = np.repeat(np.arange(n_sampled), [len(r) for r in rule_pts]).astype(np.int64)
    allc = np.vstack(rule_pts) if rule_pts else np.zeros((0, 2))
    corners = _cluster(allc, cf, 0.05, max(3, int(0.05 * n_sampled)))
    if len(corners):
        # A corner lies on the boundary: clusters off the reference points are artefacts.
        dref, _ = cKDTree(ref).query(corners)
        corners = corners[dref < 0.04]
    return corners


def label_corners(frames: list[Frame], poses: FloatArray, tw: FloatArray, ref: FloatArray,
                  marker: tuple[float, float] | None, label_frames: int) -> Labelled:
    """Corners seen consistently across frames (poses (n, 3), standard frame) label the data
    set: every candidate near one is a CORNER (a MARKER near the marker), the rest NONE."""
    n = len(frames)
    stride = max(1, n // max(label_frames, 1))
    which = list(range(0, n, stride))
    cands, cworld = _detect_world(frames, poses, tw, which)
    corners = _consistent_corners(cands, cworld, len(which), ref)
    is_marker_corner = np.zeros(len(corners), dtype=bool)
    if marker is not None and len(corners):
        is_marker_corner = np.hypot(corners[:, 0] - marker[0], corners[:, 1] - marker[1]) < 0.6
    feats = np.vstack([c.features for c in cands]) if cands else np.zeros((0, corner_mod.N_FEATURES))
    labels = np.zeros(len(feats), dtype=np.int64)
    if len(corners) and len(feats):
        wpos = np.vstack(cworld)
        d = np.hypot(wpos[:, None, 0] - corners[None, :, 0], wpos[:, None, 1] - corners[None, :, 1])
        j = d.argmin(axis=1)
        hit = d[np.arange(len(d)), j] < 0.06
        labels = np.where(hit, np.where(is_marker_corner[j], corner_mod.MARKER, corner_mod.CORNER), corner_mod.NONE)
    return Labelled(corners, feats, labels)
