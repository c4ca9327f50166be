"""train_rig: fitting a rig's weights to example shapes (docs/rig.md, "Training on example shapes").

On the real ICT face (its 53 expressions as the examples) and on synthetic sheets where the true
weights are known: what training keeps (partition of unity, translation, zeros, the lips rule,
static and band vertices), that it recovers known weights, that held-out expressions improve,
and that bad input is refused."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from _rigdata import curved_grid, ict_face, ict_markers, jittered_markers
from mimika.engine import ExampleShapes, MarkerLayout, Rig, build_rig, deform, train_rig, training_error
from mimika.engine.train import marker_displacements
from mimika.errors import RecordError, RigError


@pytest.fixture(scope="module")
def ict():
    mesh, names, deltas = ict_face()
    markers, ids, layout = ict_markers()
    rig = build_rig(mesh, markers, layout)
    shapes = ExampleShapes(mesh.vertices, deltas, names)
    return rig, shapes, ids, layout, train_rig(rig, shapes)


def test_what_training_keeps(ict):
    rig, shapes, ids, _, tr = ict
    np.testing.assert_allclose(tr.weights[tr.expressive].astype(np.float64).sum(1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(tr.static, rig.static)
    np.testing.assert_array_equal(tr.band, rig.band)
    np.testing.assert_array_equal(tr.owner, rig.owner)
    # zeros stay zeros on expressive rows: the trained support is inside the built one (band
    # rows copy their border vertex's five largest trained weights, which may be other markers)
    ex = tr.expressive
    A, W = rig.weight_matrix.toarray(), tr.weight_matrix.toarray()
    assert not ((W[ex] != 0) & (A[ex] == 0)).any()
    # a marker vertex keeps weight 1 on its own marker
    np.testing.assert_allclose(W[ids, np.arange(len(ids))], 1.0, atol=1e-6)
    # the weights did change, and the band follows the trained border
    assert np.abs(tr.weights - rig.weights)[tr.expressive].max() > 0.05
    np.testing.assert_allclose(tr.weights[tr.band].sum(1), rig.weights[rig.band].sum(1), atol=1e-6)


@settings(max_examples=10, deadline=None)
@given(t=st.tuples(*[st.floats(-300, 300)] * 3))
def test_translation_is_still_exact(ict, t):
    rig, _, _, _, tr = ict
    t = np.array(t)
    np.testing.assert_allclose(deform(tr, tr.rest_markers + t), deform(rig, rig.rest_markers + t), atol=1e-4)
    np.testing.assert_allclose(deform(tr, tr.rest_markers + t)[tr.expressive], tr.vertices[tr.expressive] + t, atol=1e-4)


def test_training_error_falls_and_the_lips_rule_holds(ict):
    rig, shapes, _, layout, tr = ict
    t = tr.provenance["training"]
    assert t["shapes"] == 53 and t["ridge"] == 0.1
    np.testing.assert_allclose(t["rms_before_mm"], training_error(rig, shapes), rtol=1e-9)
    np.testing.assert_allclose(t["rms_after_mm"], training_error(tr, shapes), rtol=1e-9)
    assert t["rms_after_mm"] < 0.9 * t["rms_before_mm"]
    up = [tr.index(lab) for lab in layout.groups["upper_lip"]]
    lo = [tr.index(lab) for lab in layout.groups["lower_lip"]]
    W = tr.weight_matrix.toarray()
    for a, b in ((up, lo), (lo, up)):
        tri = np.isin(tr.triangles, a).any(1)
        own = (tr.owner >= 0) & tri[np.maximum(tr.owner, 0)]
        assert own.sum() > 100
        np.testing.assert_array_equal(W[own][:, b], 0.0)


def test_held_out_expressions_improve(ict):
    """Train on three quarters of the ICT expressions; the other quarter (never seen) improves."""
    rig, shapes, ids, _, _ = ict
    held = np.arange(shapes.n_shapes) % 4 == 0
    tr = train_rig(rig, shapes.subset(~held))
    test = shapes.subset(held)
    before, after = training_error(rig, test), training_error(tr, test)
    assert after < 0.95 * before, (before, after)
    # and the same through Eq. 8 itself, with the markers riding on their vertices
    target = tr.vertices + test.deltas
    e = {name: np.sqrt(np.mean(np.sum((deform(r, target[:, ids]) - target)[:, r.expressive] ** 2, -1)))
         for name, r in (("built", rig), ("trained", tr))}
    np.testing.assert_allclose(e["built"], before, rtol=1e-4)
    np.testing.assert_allclose(e["trained"], after, rtol=1e-4)


def test_deterministic_round_trip_and_inf_ridge(ict, tmp_path):
    rig, shapes, _, _, tr = ict
    again = train_rig(rig, shapes)
    np.testing.assert_array_equal(again.weights, tr.weights)
    np.testing.assert_array_equal(again.influences, tr.influences)
    back = Rig.load(tr.save(tmp_path / "t.rig.npz"))
    np.testing.assert_array_equal(back.weights, tr.weights)
    assert back.provenance["training"] == tr.provenance["training"]
    same = train_rig(rig, shapes, ridge=float("inf"))
    np.testing.assert_array_equal(same.weights, rig.weights)
    np.testing.assert_array_equal(same.influences, rig.influences)


def test_the_ridge_pulls_toward_the_built_weights(ict):
    """A strong ridge stays at the built weights; a weaker one fits the examples better."""
    rig, shapes, _, _, tr = ict
    stiff = train_rig(rig, shapes, ridge=1e6)
    ex = rig.expressive
    np.testing.assert_allclose(stiff.weight_matrix.toarray()[ex], rig.weight_matrix.toarray()[ex], atol=1e-4)
    errs = [train_rig(rig, shapes, ridge=r).provenance["training"]["rms_after_mm"] for r in (1e3, 1.0, 0.1, 1e-3)]
    assert all(a > b for a, b in zip(errs, errs[1:])), errs
    assert errs[0] <= tr.provenance["training"]["rms_before_mm"] + 1e-6


def test_nonnegative_training(ict):
    """nonnegative=True: no trained weight below 0, rows still sum to 1, the zeros and the lips rule
    kept, and held-out expressions still improve (at some cost against the signed fit)."""
    rig, shapes, ids, layout, signed = ict
    held = np.arange(shapes.n_shapes) % 4 == 0
    nn = train_rig(rig, shapes.subset(~held), nonnegative=True)
    ex = nn.expressive
    assert nn.weights[ex].min() >= 0.0 and nn.provenance["training"]["nonnegative"] is True
    assert nn.provenance["counts"]["negative_weights"] == 0
    np.testing.assert_allclose(nn.weights[ex].astype(np.float64).sum(1), 1.0, atol=1e-6)
    A, W = rig.weight_matrix.toarray(), nn.weight_matrix.toarray()
    assert not ((W[ex] != 0) & (A[ex] == 0)).any()
    test = shapes.subset(held)
    s_err = training_error(train_rig(rig, shapes.subset(~held)), test)
    n_err, b_err = training_error(nn, test), training_error(rig, test)
    assert n_err < 0.95 * b_err and s_err <= n_err * 1.05, (b_err, n_err, s_err)
    assert signed.weights[ex].min() < -0.05  # the signed fit does use negative weights


def _sheet(seed: int):
    v, f = curved_grid(36, 36)
    rng = np.random.default_rng(seed)
    ids = jittered_markers(v, 4, 100.0, 4.0, rng)
    labels = tuple(f"M{i}" for i in range(len(ids)))
    layout = MarkerLayout(labels=labels, groups={"all": labels}, name="sheet")
    mesh = trimesh.Trimesh(v, f, process=False)
    return mesh, ids, build_rig(mesh, {lab: v[i] for lab, i in zip(labels, ids)}, layout, falloff=0.0)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**16), n_shapes=st.integers(4, 10))
def test_known_weights_are_recovered(seed, n_shapes):
    """Examples made by Eq. 8 from weights with the rig's support: training finds those weights."""
    mesh, ids, rig = _sheet(seed)
    rng = np.random.default_rng(seed + 1)
    W0 = rig.weight_matrix.toarray()
    ex = rig.expressive
    true = W0 * rng.uniform(0.5, 1.5, W0.shape)  # same support, other weights
    true[ex] /= true[ex].sum(1, keepdims=True)
    true[ids] = np.eye(len(ids))  # marker vertices: 1 on their own marker
    dm = rng.normal(0.0, 3.0, (n_shapes, len(ids), 3))
    deltas = np.where(ex[None, :, None], np.einsum("nm,smi->sni", true, dm), 0.0)
    shapes = ExampleShapes(mesh.vertices, deltas, tuple(f"s{i}" for i in range(n_shapes)))
    np.testing.assert_allclose(marker_displacements(rig, deltas), dm, atol=1e-9)
    tr = train_rig(rig, shapes, ridge=1e-9)
    np.testing.assert_allclose(tr.weight_matrix.toarray()[ex], true[ex], atol=2e-5)
    assert tr.provenance["training"]["rms_after_mm"] < 1e-4


def test_bad_input_is_refused(ict):
    rig, shapes, _, _, _ = ict
    for ridge in (0.0, -1.0, float("nan"), 5e-324, "x"):
        with pytest.raises(RigError, match="ridge must be a number >= 1e-12"):
            train_rig(rig, shapes, ridge=ridge)
    with pytest.raises(RigError, match="of a face's size"):
        train_rig(rig, ExampleShapes(shapes.neutral, shapes.deltas[:2] * 1e160, shapes.names[:2]))
    for bad in ({"parameters": "x"}, {"parameters": {"falloff": None}}, {"parameters": {"falloff": -2.0}}):
        odd = Rig(**{f: getattr(rig, f) for f in ("labels", "rest_markers", "vertices", "faces", "triangles", "owner",
                                                  "influences", "weights", "static")}, provenance=bad)
        with pytest.raises(RigError, match="rig provenance"):
            train_rig(odd, shapes)
    with pytest.raises(RigError, match="must be ExampleShapes"):
        train_rig(rig, shapes.deltas)
    other = ExampleShapes(shapes.neutral[:-1], shapes.deltas[:, :-1], shapes.names)
    with pytest.raises(RigError, match=f"rig mesh's {rig.n_vertices} vertices"):
        train_rig(rig, other)
    moved = shapes.neutral.copy()
    moved[17] += [0.0, 1.0, 0.0]
    with pytest.raises(RigError, match="1 mm apart at vertex 17$"):  # no unit hint: not a change of scale
        train_rig(rig, ExampleShapes(moved, shapes.deltas, shapes.names))
    for unit, k in (("cm", 0.1), ("m", 0.001)):  # a file in cm or m read as mm: the message says what to add
        with pytest.raises(RigError, match=rf"apart at vertex \d+; its neutral is {k:g} times the mesh's size: a shapes "
                                           rf"file in {unit}\? give it units = \"{unit}\" \(docs/solve.md, the shapes file\)$"):
            train_rig(rig, ExampleShapes(shapes.neutral * k, shapes.deltas * k, shapes.names))
    still = ExampleShapes(shapes.neutral, np.zeros((2,) + shapes.neutral.shape), ("a", "b"))
    with pytest.raises(RigError, match="move none of the rig's markers"):
        train_rig(rig, still)
    nan = shapes.deltas[:2].copy()
    nan[0, 5, 1] = np.nan
    with pytest.raises(RecordError, match="must be finite"):
        ExampleShapes(shapes.neutral, nan, ("a", "b"))
    with pytest.raises(RecordError, match="number the 2 shapes"):
        ExampleShapes(shapes.neutral, shapes.deltas[:2], ("a",))
