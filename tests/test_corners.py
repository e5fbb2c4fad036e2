"""Curvature peaks, refinement and the corner classifier (core.corners)."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from tests.helpers import paper as H

from roompose.core import corners as C
from roompose.core import geom
from roompose.core.filters import filter_points, room_stats
from roompose.core.scanpoints import scan_to_points
from roompose.errors import InputError


def _polyline(pts: list[tuple[float, float]], spacing: float, noise: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = []
    for a, b in itertools.pairwise(pts):
        a_, b_ = np.array(a), np.array(b)
        n = int(np.hypot(*(b_ - a_)) / spacing)
        t = np.arange(n) / n
        out.append(a_ + t[:, None] * (b_ - a_))
    xy = np.vstack(out)
    # Noise along the beam (radial), like a range sensor at the origin.
    r = np.hypot(xy[:, 0], xy[:, 1])
    return xy * (1.0 + rng.normal(0.0, noise, len(xy)) / r)[:, None]


def test_right_angle_gives_one_refined_corner() -> None:
    xy = _polyline([(4.0, -2.0), (4.0, 1.0), (1.0, 1.0)], 0.015, 0.01, seed=1)
    c = C.detect(xy)
    lab = C.classify(c, None)
    corners = c.refined[lab == C.CORNER]
    assert len(corners) == 1
    assert np.hypot(*(corners[0] - [4.0, 1.0])) < 0.01
    f = c.features[lab == C.CORNER][0]
    assert abs(f[C.FEATURE_NAMES.index("arm_angle")] - math.pi / 2) < math.radians(3)


def test_straight_wall_has_no_corner() -> None:
    xy = _polyline([(3.0, -3.0), (3.0, 3.0)], 0.015, 0.01, seed=2)
    c = C.detect(xy)
    assert (C.classify(c, None) == C.NONE).all()
    b = C.boundary(xy)
    kap = C.curvature(b, 0.2)
    assert np.nanmax(np.abs(kap)) < 0.5


def test_jump_splits_segments_and_occluding_edge_is_not_a_corner() -> None:
    # A wall with a box standing in front of it: the box's ends are occlusion edges.
    wall = _polyline([(5.0, -3.0), (5.0, 3.0)], 0.02, 0.0, seed=3)
    box = np.abs(wall[:, 1]) < 0.4
    wall[box, 0] = 3.0
    b = C.boundary(wall)
    assert len(np.unique(b.seg)) == 3
    c = C.detect(wall)
    lab = C.classify(c, None)
    assert (lab == C.NONE).all()


def test_refined_corners_within_1cm_for_a_static_sensor() -> None:
    """Averaged over the frames of a standing sensor, each room corner's refined position is
    within 1 cm of the truth (the marker recess's small corners are not asserted here)."""
    per_pose = 16
    frames = H.static_frames(3, seed=21, per_pose=per_pose)
    room = H.paper_room()
    verts = room.outer
    room_corners = [j for j, v in enumerate(verts) if abs(abs(v[0]) - 5.35) < 1e-6]
    stats = room_stats(room)
    per: dict[tuple[int, int], list[np.ndarray]] = {}
    for k, f in enumerate(frames):
        sp = scan_to_points(f.scan)
        fl = filter_points(sp, stats, circular=True)
        c = C.detect(sp.xy[fl.corner_mask])
        ok = C.classify(c, None) == C.CORNER
        w = geom.transform_points(f.truth_start.as_array(), c.refined[ok])
        for p in w:
            d = np.hypot(verts[:, 0] - p[0], verts[:, 1] - p[1])
            j = int(np.argmin(d))
            if d[j] < 0.05 and j in room_corners:
                per.setdefault((k // per_pose, j), []).append(p)
    for pose in range(3):
        seen = [key for key in per if key[0] == pose and len(per[key]) >= per_pose // 2]
        assert len(seen) >= 3, f"pose {pose}: corners {sorted(per)}"
    errs = [float(np.hypot(*(np.mean(v, axis=0) - verts[j])))
            for (_, j), v in per.items() if len(v) >= per_pose // 2]
    assert max(errs) < 0.01
    assert float(np.mean(errs)) < 0.005


def _mlp_data(seed: int, classes: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(600, C.N_FEATURES))
    y = (x[:, 0] + 0.5 * x[:, 1] > 0).astype(np.int64)
    if classes == 3:
        y = np.where(x[:, 2] > 1.0, 2, y)
    return x, y


@pytest.mark.parametrize("classes", [2, 3])
def test_numpy_forward_pass_matches_scikit_learn(classes: int) -> None:
    from sklearn.neural_network import MLPClassifier

    x, y = _mlp_data(4, classes)
    clf = MLPClassifier(hidden_layer_sizes=(8,), solver="lbfgs", max_iter=200, random_state=0).fit(x, y)
    ours = C.CornerClassifier(
        mean=np.zeros(C.N_FEATURES), scale=np.ones(C.N_FEATURES),
        weights=tuple(clf.coefs_), biases=tuple(clf.intercepts_), classes=clf.classes_.astype(np.int64),
    )
    np.testing.assert_allclose(ours.predict_proba(x), clf.predict_proba(x), atol=1e-9)
    assert (ours.predict(x) == clf.predict(x)).all()


def test_classifier_arrays_round_trip_through_json() -> None:
    x, y = _mlp_data(5, 3)
    model = C.train_classifier(x, y, seed=0)
    doc = json.loads(json.dumps(model.to_arrays()))
    back = C.CornerClassifier.from_arrays(doc)
    np.testing.assert_allclose(back.predict_proba(x), model.predict_proba(x))
    assert (back.predict(x) == y).mean() > 0.95


def test_classifier_arrays_are_validated() -> None:
    x, y = _mlp_data(6, 2)
    doc = C.train_classifier(x, y).to_arrays()
    bad_features = dict(doc, features=list(C.FEATURE_NAMES)[::-1])
    bad_shape = dict(doc, weights=[w[:-1] for w in doc["weights"]])
    bad_value = dict(doc, mean=[math.nan] * C.N_FEATURES)
    bad_kind = dict(doc, kind="pickle")
    for bad in (bad_features, bad_shape, bad_value, bad_kind, {"kind": "mlp"}):
        with pytest.raises(InputError):
            C.CornerClassifier.from_arrays(bad)


def test_surveyed_classifier_precision_recall_on_held_out_frames() -> None:
    res, _ = H.surveyed()
    model = C.CornerClassifier.from_arrays(res.room.corner_model or {})
    room = H.paper_room()
    verts = room.outer
    stats = room_stats(res.room)
    tp = fp = fn = 0
    # Held out: other poses, other noise, people walking.
    for f in H.static_frames(30, seed=31, people=2):
        sp = scan_to_points(f.scan)
        fl = filter_points(sp, stats, circular=True)
        c = C.detect(sp.xy[fl.corner_mask])
        pos = np.where(np.isnan(c.refined), c.peak, c.refined)
        w = geom.transform_points(f.truth_start.as_array(), pos)
        d = np.hypot(w[:, None, 0] - verts[None, :, 0], w[:, None, 1] - verts[None, :, 1]).min(axis=1)
        truth = d < 0.05
        pred = C.classify(c, model) != C.NONE
        tp += int((pred & truth).sum())
        fp += int((pred & ~truth).sum())
        fn += int((~pred & truth).sum())
    precision = tp / max(tp + fp, 1)
    recall = tp / max(tp + fn, 1)
    assert precision >= 0.85, (tp, fp, fn)
    assert recall >= 0.5, (tp, fp, fn)
