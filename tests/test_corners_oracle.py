"""``core.corners``' containers and its classifier's export and training, against references
outside the module: the room schema's ``corner_model`` block, scikit-learn's own
``MLPClassifier`` trained with the documented settings, and field-by-field selections."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from roompose.core import corners as C
from roompose.core.roomschema import room_json_schema
from roompose.errors import InputError


def _data(seed: int, n: int = 120) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping classes (lbfgs does not converge within its iteration cap on them) and
    one constant feature."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 3, size=n)
    x = rng.normal(0.0, 1.0, size=(n, C.N_FEATURES)) * rng.uniform(0.001, 5.0, C.N_FEATURES)
    x[:, 0] += 0.7 * y
    x[:, 3] = 1.0
    return x, y


def _sklearn_reference(x: np.ndarray, y: np.ndarray, seed: int, max_iter: int = 200) -> tuple[np.ndarray, np.ndarray, Any]:
    from sklearn.neural_network import MLPClassifier

    mean = x.mean(axis=0)
    std = x.std(axis=0)
    scale = np.where(std > 1e-9, std, 1.0)
    clf = MLPClassifier(hidden_layer_sizes=(16, 8), activation="relu", solver="lbfgs",
                        alpha=1e-3, max_iter=max_iter, random_state=seed, tol=1e-6)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        clf.fit((x - mean) / scale, y)
    return mean, scale, clf


@pytest.mark.parametrize(("seed", "max_iter"), [(0, 200), (2, 50)])
def test_train_classifier_is_the_documented_mlp(seed: int, max_iter: int) -> None:
    """The exported model is scikit-learn's MLP (16, 8), ReLU, L-BFGS, alpha 1e-3, 200
    iterations by default (or as many as asked), tol 1e-6, seeded, trained on standardised features (a constant feature's scale
    is 1): the same weights, scale and probabilities. Seed 0 is the default. Guards every
    training setting, the standardisation and the default seed."""
    x, y = _data(seed)
    mean, scale, clf = _sklearn_reference(x, y, seed, max_iter)
    assert clf.n_iter_ == max_iter  # the cap is reached: an iteration more or less would show
    model = C.train_classifier(x, y, seed=seed, max_iter=max_iter) if seed else C.train_classifier(x, y)
    np.testing.assert_array_equal(model.mean, mean)
    np.testing.assert_array_equal(model.scale, scale)
    assert model.scale[3] == 1.0
    assert len(model.weights) == 3 and model.activation == "relu"
    for w, ref in zip(model.weights, clf.coefs_, strict=True):
        np.testing.assert_allclose(w, ref, rtol=0, atol=1e-12)
    for b, ref in zip(model.biases, clf.intercepts_, strict=True):
        np.testing.assert_allclose(b, ref, rtol=0, atol=1e-12)
    assert model.classes.tolist() == [0, 1, 2] and model.classes.dtype == np.int64
    np.testing.assert_allclose(model.predict_proba(x), clf.predict_proba((x - mean) / scale), atol=1e-9)


def test_train_classifier_needs_two_classes() -> None:
    x, _ = _data(1, 20)
    with pytest.raises(ValueError) as exc:
        C.train_classifier(x, np.ones(20, dtype=np.int64))
    assert str(exc.value) == "training a corner classifier needs at least two classes"


def _model(activation: str = "relu") -> C.CornerClassifier:
    rng = np.random.default_rng(2)
    return C.CornerClassifier(
        mean=rng.normal(size=C.N_FEATURES), scale=rng.uniform(0.5, 2.0, C.N_FEATURES),
        weights=(rng.normal(size=(C.N_FEATURES, 4)), rng.normal(size=(4, 3))),
        biases=(rng.normal(size=4), rng.normal(size=3)), classes=np.array([0, 1, 2]),
        activation=activation)


def test_to_arrays_has_the_schema_keys_and_round_trips() -> None:
    """The exported ``corner_model`` has exactly the keys the published schema describes, kind
    ``mlp`` and version 1; ``from_arrays`` gives back the same model, the activation included."""
    props = room_json_schema()["$defs"]["corner_model"]["properties"]
    for act in ("relu", "tanh"):
        m = _model(act)
        doc = m.to_arrays()
        assert sorted(doc) == sorted(props)
        assert doc["kind"] == props["kind"]["const"] and doc["version"] == 1
        assert doc["activation"] == act and doc["features"] == list(C.FEATURE_NAMES)
        back = C.CornerClassifier.from_arrays(doc)
        assert back.activation == act
        x = np.random.default_rng(3).normal(size=(7, C.N_FEATURES))
        np.testing.assert_allclose(back.predict_proba(x), m.predict_proba(x), atol=1e-15)


def test_from_arrays_refusals_are_exact_and_values_are_float() -> None:
    """The kind and feature checks name what is wrong; a model without ``features`` is refused
    as not matching (not as a type error); integer arrays are read as float64."""
    doc = _model().to_arrays()

    def refusal(bad: dict[str, object]) -> str:
        with pytest.raises(InputError) as exc:
            C.CornerClassifier.from_arrays(bad)
        return str(exc.value)

    assert refusal(dict(doc, kind="pickle")) == "$.corner_model: corner_model.kind must be 'mlp'"
    no_features = {k: v for k, v in doc.items() if k != "features"}
    want = "$.corner_model: corner_model.features do not match this version"
    assert refusal(no_features) == want
    assert refusal(dict(doc, features=list(C.FEATURE_NAMES)[:-1])) == want
    ints = dict(doc, mean=[0] * C.N_FEATURES, scale=[1] * C.N_FEATURES)
    back = C.CornerClassifier.from_arrays(ints)
    assert back.mean.dtype == np.float64 and back.scale.dtype == np.float64


def test_empty_candidates_have_every_field_empty_with_its_shape() -> None:
    """No peaks: every array has zero rows and its documented width and dtype."""
    e = C.empty_candidates()
    assert e.n == 0
    assert e.index.shape == (0,) and e.index.dtype == np.int64
    assert e.peak.shape == (0, 2) and e.refined.shape == (0, 2) and e.kappa.shape == (0,)
    assert e.arm_dir.shape == (0, 2) and e.features.shape == (0, C.N_FEATURES)
    assert e.arm_len.shape == (0, 2)
    for a in (e.peak, e.refined, e.kappa, e.arm_dir, e.features, e.arm_len):
        assert a.dtype == np.float64


def test_take_selects_the_same_rows_of_every_field() -> None:
    """``take(mask)`` keeps row i of every field where the mask is true, fields in place."""
    k = 5
    rng = np.random.default_rng(4)
    c = C.Candidates(np.arange(k, dtype=np.int64) * 10, rng.normal(size=(k, 2)), rng.normal(size=(k, 2)),
                     rng.normal(size=k), rng.normal(size=(k, 2)), rng.normal(size=(k, C.N_FEATURES)),
                     rng.normal(size=(k, 2)))
    mask = np.array([True, False, True, True, False])
    t = c.take(mask)
    rows = [0, 2, 3]
    assert t.index.tolist() == [0, 20, 30]
    for name in ("peak", "refined", "kappa", "arm_dir", "features", "arm_len"):
        np.testing.assert_array_equal(getattr(t, name), getattr(c, name)[rows])
    assert t.n == 3 and not math.isnan(float(t.kappa[0]))


def _hand_forward(m: C.CornerClassifier, x: np.ndarray) -> np.ndarray:
    """The MLP written out: standardise, hidden layers with the activation, softmax (or the
    logistic unit of a binary model), in plain float arithmetic per layer."""
    a = (x - m.mean) / m.scale
    for w, b in zip(m.weights[:-1], m.biases[:-1], strict=True):
        a = a @ w + b
        a = np.where(a > 0, a, 0.0) if m.activation == "relu" else np.tanh(a)
    z = a @ m.weights[-1] + m.biases[-1]
    if z.shape[1] == 1:
        p = 1.0 / (1.0 + np.exp(-z[:, 0]))
        return np.column_stack([1.0 - p, p])
    out = np.empty_like(z)
    for i, row in enumerate(z):
        e = np.exp(row - row.max())
        out[i] = e / e.sum()
    return out


@pytest.mark.parametrize("activation", ["relu", "tanh"])
def test_predict_proba_is_the_written_out_forward_pass(activation: str) -> None:
    """Both activations, non-unit scales, one row and many: the probabilities of the forward
    pass written out by hand, and ``predict`` the class of the largest."""
    m = _model(activation)
    x = np.random.default_rng(6).normal(size=(9, C.N_FEATURES)) * 2.0
    want = _hand_forward(m, x)
    np.testing.assert_allclose(m.predict_proba(x), want, rtol=0, atol=1e-12)
    assert m.predict(x).tolist() == m.classes[want.argmax(axis=1)].tolist()
    for i in range(len(x)):
        assert m.predict(x[i : i + 1]).tolist() == [int(m.classes[want[i].argmax()])]
    assert {int(c) for c in m.predict(x)} != {0}  # the rows do not all fall in class 0
    empty = m.predict(np.zeros((0, C.N_FEATURES)))
    assert empty.shape == (0,) and empty.dtype == np.int64


def test_softmax_is_stable_for_large_and_unequal_logits() -> None:
    """Logits of several hundred, and rows a thousand apart: each row's softmax is shifted by
    its own maximum, so nothing overflows or underflows to 0/0."""
    m = C.CornerClassifier(mean=np.zeros(C.N_FEATURES), scale=np.ones(C.N_FEATURES),
                           weights=(np.eye(C.N_FEATURES)[:, :3] * 100.0,), biases=(np.zeros(3),),
                           classes=np.array([0, 1, 2]))
    x = np.zeros((2, C.N_FEATURES))
    x[0, :3] = [4.0, 5.0, 4.5]  # logits 400, 500, 450
    x[1, :3] = [-6.0, -5.0, -7.0]  # logits -600, -500, -700
    with np.errstate(all="ignore"):
        p = m.predict_proba(x)
    assert np.isfinite(p).all()
    np.testing.assert_allclose(p, _hand_forward(m, x), rtol=0, atol=1e-15)
    assert m.predict(x).tolist() == [1, 1]


def test_a_binary_model_has_one_logistic_output() -> None:
    """One output unit and two classes: accepted, p(class 1) the logistic of the unit."""
    rng = np.random.default_rng(8)
    doc = {"kind": "mlp", "version": 1, "features": list(C.FEATURE_NAMES), "classes": [0, 1],
           "mean": [0.0] * C.N_FEATURES, "scale": [1.0] * C.N_FEATURES,
           "weights": [rng.normal(size=(C.N_FEATURES, 1)).tolist()], "biases": [[0.3]]}
    m = C.CornerClassifier.from_arrays(doc)
    assert m.activation == "relu"
    x = rng.normal(size=(5, C.N_FEATURES))
    np.testing.assert_allclose(m.predict_proba(x), _hand_forward(m, x), rtol=0, atol=1e-15)


def _valid_doc() -> dict[str, object]:
    return dict(_model().to_arrays())


@pytest.mark.parametrize(("change", "message"), [
    ({"mean": [0.0] * (C.N_FEATURES - 1)}, "$.corner_model: mean/scale must have one positive entry per feature"),
    ({"scale": [1.0] * (C.N_FEATURES + 1)}, "$.corner_model: mean/scale must have one positive entry per feature"),
    ({"scale": [1.0] * (C.N_FEATURES - 1) + [0.0]}, "$.corner_model: mean/scale must have one positive entry per feature"),
    ({"weights": [], "biases": []}, "$.corner_model: weights and biases must pair up"),
    ({"biases": [[0.0] * 4]}, "$.corner_model: weights and biases must pair up"),
    ({"weights": [[[0.0] * 4] * C.N_FEATURES, [[0.0] * 3] * 5]}, "$.corner_model.weights[1]: shape (5, 3) does not chain"),
    ({"classes": [0, 1]}, "$.corner_model: output width does not match the classes"),
    ({"classes": [0, 1, 2, 3]}, "$.corner_model: output width does not match the classes"),
    ({"activation": "sigmoid"}, "$.corner_model.activation must be relu or tanh"),
    ({"activation": None}, "$.corner_model.activation must be relu or tanh"),
    ({"biases": [[0.0] * 4, [0.0, math.inf, 0.0]]}, "$.corner_model: non-finite values"),
    ({"mean": None}, None),
])
def test_from_arrays_refuses_each_flaw_with_its_own_text(change: dict[str, object], message: str | None) -> None:
    """One flaw at a time, each refused naming itself (and only by its own check: a model with
    just that flaw). Unconvertible values are refused with the converter's words."""
    doc = _valid_doc()
    doc.update(change)
    with pytest.raises(InputError) as exc:
        C.CornerClassifier.from_arrays(doc)
    if message is None:
        assert str(exc.value).startswith("$.corner_model: ") and len(str(exc.value)) > 20
    else:
        assert str(exc.value) == message


def test_from_arrays_reads_defaults_and_widens_integers() -> None:
    """Without ``activation`` the model is ReLU; a missing array is refused naming its key;
    a 1-unit output needs two classes; integer weights are float64."""
    doc = _valid_doc()
    del doc["activation"]
    assert C.CornerClassifier.from_arrays(doc).activation == "relu"
    assert C.CornerClassifier.from_arrays(dict(_valid_doc(), activation="tanh")).activation == "tanh"
    missing = {k: v for k, v in _valid_doc().items() if k != "mean"}
    with pytest.raises(InputError) as exc:
        C.CornerClassifier.from_arrays(missing)
    assert str(exc.value) == "$.corner_model: 'mean'"
    one = dict(_valid_doc(), weights=[[[1] * 4] * C.N_FEATURES, [[2]] * 4], biases=[[0] * 4, [0]])
    with pytest.raises(InputError) as exc:
        C.CornerClassifier.from_arrays(dict(one, classes=[1]))
    assert str(exc.value) == "$.corner_model: output width does not match the classes"
    m = C.CornerClassifier.from_arrays(dict(one, classes=[0, 2]))
    assert all(w.dtype == np.float64 for w in m.weights) and all(b.dtype == np.float64 for b in m.biases)
    assert m.classes.dtype == np.int64


def _corner_walls(corner: tuple[float, float], spacing: float) -> np.ndarray:
    """Noise-free points every ``spacing`` along two 3 m walls meeting at a right angle in
    ``corner`` (the first running up to it along y, the second away from it along -x)."""
    cx, cy = corner
    up = np.arange(0.0, 3.0, spacing)
    a = np.column_stack([np.full_like(up, cx), cy - 3.0 + up])
    b = np.column_stack([cx - up, np.full_like(up, cy)])
    return np.vstack([a, b])


@pytest.mark.parametrize("corner", [(4.0, 1.0), (8.0, 2.0)])
def test_arm_lengths_are_the_chords_of_the_straight_walls(corner: tuple[float, float]) -> None:
    """Each arm takes the wall's points from ``arm_gap`` to ``max(arm_length, arm_rel · range)``
    of arc away from the corner; on a straight, fully sampled wall its length (first to last
    point) is that span less at most two point spacings, on both sides of the corner."""
    spacing = 0.015
    p = C.CornerParams()
    c = C.detect(_corner_walls(corner, spacing))
    found = C.classify(c, None) == C.CORNER
    assert found.sum() == 1
    assert c.refined[found][0] == pytest.approx(corner, abs=1e-6)
    span = max(p.arm_length, p.arm_rel * math.hypot(*corner)) - p.arm_gap
    for length in c.arm_len[found][0]:
        assert span - 2 * spacing <= length <= span


def test_no_points_make_an_empty_boundary_of_the_declared_types() -> None:
    b = C.boundary(np.zeros((0, 2)))
    for a in (b.xy, b.smooth):
        assert a.shape == (0, 2)
    for a in (b.arc, b.seg, b.seg_start, b.seg_end, b.near_side):
        assert a.shape == (0,)
    assert b.near_side.dtype == np.bool_
    assert b.seg.dtype == b.seg_start.dtype == b.seg_end.dtype == np.int64


@pytest.mark.parametrize("n", [5, 8, 10])
def test_fewer_points_than_two_arms_and_a_corner_give_no_candidates(n: int) -> None:
    """A corner needs ``min_arm_points`` on each arm and three around its peak: 10 points or
    fewer, even bent at a right angle, give no candidates at all (and 11 may)."""
    p = C.CornerParams()
    assert 2 * p.min_arm_points + 3 == 11
    k = n // 2
    xy = np.vstack([np.column_stack([np.full(k, 4.0), np.linspace(0.0, 0.5, k)]),
                    np.column_stack([np.linspace(3.95, 3.5, n - k), np.full(n - k, 0.5)])])
    c = C.detect(xy)
    assert len(c.peak) == 0 and c.features.shape == (0, C.N_FEATURES)


@pytest.mark.parametrize("i", [0, 4])
def test_an_arm_of_one_point_or_none_has_no_length(i: int) -> None:
    """Bug caught (``_refine_at``): an arm with fewer than two points given a length (1 m) it
    does not have. The arm lengths are classifier features and what the survey reports per
    corner, so a candidate at the very start of a wall would look like one with a metre of
    wall behind it. Oracle: the boundary's own points; ``i`` 0 has no point before it on its
    segment within the arm gap, ``i`` 4 has one."""
    p = C.CornerParams()
    b = C.boundary(_corner_walls((4.0, 1.0), 0.015))
    _, _, (left, right), _, (n_left, n_right), _ = C._refine_at(b, i, -math.inf, math.inf, p)
    assert n_left == (0 if i == 0 else 1) and n_right >= p.min_arm_points
    assert left == 0.0
    pts = C._arm(b, i, float(b.arc[i]) + p.arm_gap,
                 float(b.arc[i]) + max(p.arm_length, p.arm_rel * float(np.hypot(*b.xy[i]))))
    assert right == pytest.approx(float(np.hypot(*(pts[-1] - pts[0]))))
