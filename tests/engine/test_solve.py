"""solve_shapes: a take solved onto a blendshape rig's shapes (docs/solve.md).

On the real ICT face, its 53 expressions as the blendshape rig and 40 markers at chosen ICT
vertices: known weights are recovered, the solution is the exact optimum of its bounded problem
(KKT conditions, and scipy's BVLS frame by frame), the regularisers do what they say, missing
markers drop out, chunks agree with one solve, and bad input is refused."""

from __future__ import annotations

import fnmatch

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear

from _rigdata import ict_face, ict_markers
from mimika.engine import ExampleShapes, Take, build_rig
from mimika.engine.solve import SMOOTH_RATE_HZ, marker_basis, settings_text, shape_points, solve_shapes
from mimika.errors import RigError


@pytest.fixture(scope="module")
def ict():
    mesh, names, deltas = ict_face()
    markers, _, layout = ict_markers()
    rig = build_rig(mesh, markers, layout)
    shapes = ExampleShapes(mesh.vertices, deltas, names)
    return rig, shapes, marker_basis(rig, shapes)


def _curves(n_frames: int, n_shapes: int, seed: int) -> np.ndarray:
    """(F, S) smooth weight curves in [0, 1]: a few bumps per shape, most shapes off at a time."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None]
    W = np.zeros((n_frames, n_shapes))
    for _ in range(3):
        on = rng.random(n_shapes) < 0.3
        c, w, h = rng.uniform(0, n_frames, n_shapes), rng.uniform(5, 30, n_shapes), rng.uniform(0.2, 1, n_shapes)
        z = np.minimum(0.5 * ((t - c) / w) ** 2, 30.0)  # the tails end at e^-30, not in float underflow
        W += on * h * np.exp(-z)
    W[W < 1e-12] = 0.0
    return np.clip(W, 0.0, 1.0)


def _positions(rig, A, W, noise=0.0, seed=0):
    m = len(rig.labels)
    P = rig.rest_markers + (W @ A.T).reshape(len(W), m, 3)
    return P + np.random.default_rng(seed).normal(0.0, noise, P.shape) if noise else P


def _objective(A, W, B, vis, sigma2, ridge, smooth, sparsity):
    r = (W @ A.T - B).reshape(len(W), -1, 3)
    data = 0.5 * np.sum(np.where(vis[:, :, None], r, 0.0) ** 2)
    return data + sigma2 * (0.5 * ridge * np.sum(W ** 2) + 0.5 * smooth * np.sum(np.diff(W, axis=0) ** 2) + sparsity * W.sum())


def test_known_weights_are_recovered(ict):
    rig, shapes, A = ict
    W = _curves(120, shapes.n_shapes, seed=1)
    c = solve_shapes(rig, shapes, _positions(rig, A, W), ridge=1e-9, smooth=0.0)
    np.testing.assert_allclose(c.weights, W, atol=1e-5)
    np.testing.assert_allclose(c.residual, 0.0, atol=1e-5)
    np.testing.assert_array_equal(c.visible, len(rig.labels))
    assert c.names == shapes.names and c.rate is None and c.first_frame == 1


def test_the_optimum_equals_scipy_bvls_frame_by_frame(ict):
    """Without smoothing each frame is its own bounded least squares: scipy's BVLS on the
    stacked data and ridge rows gives the same weights, with noise and active bounds."""
    rig, shapes, A = ict
    W = _curves(40, shapes.n_shapes, seed=2) * 1.3  # some weights beyond the upper bound
    P = _positions(rig, A, W, noise=0.3, seed=3)
    ridge = 1e-3
    c = solve_shapes(rig, shapes, P, ridge=ridge, smooth=0.0)
    sigma2 = np.sum(A * A) / A.shape[1]
    Aa = np.vstack([A, np.sqrt(ridge * sigma2) * np.eye(A.shape[1])])
    B = (P - rig.rest_markers).reshape(len(P), -1)
    ref = np.array([lsq_linear(Aa, np.r_[b, np.zeros(A.shape[1])], bounds=(0, 1), method="bvls", tol=1e-12).x for b in B])
    np.testing.assert_allclose(c.weights, ref, atol=1e-8)
    assert (c.weights == 1.0).any() and (c.weights == 0.0).any()  # both bounds active


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture], derandomize=True)
@given(
    ridge=st.floats(1e-4, 1.0),
    smooth=st.sampled_from([0.0, 0.05, 1.0, 20.0]),
    sparsity=st.sampled_from([0.0, 0.01, 0.1]),
    upper=st.sampled_from([1.0, 0.5, np.inf]),
    noise=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**16),
)
def test_kkt_conditions_hold(ict, ridge, smooth, sparsity, upper, noise, seed):
    """The returned weights satisfy the bounded problem's optimality conditions: the gradient is
    zero on free weights, >= 0 at the lower bound and <= 0 at the upper one."""
    rig, shapes, A = ict
    W = _curves(30, shapes.n_shapes, seed=seed)
    P = _positions(rig, A, W, noise=noise, seed=seed)
    c = solve_shapes(rig, shapes, P, ridge=ridge, smooth=smooth, sparsity=sparsity, upper=upper)
    X = c.weights
    assert (X >= 0).all() and (X <= upper).all()
    S = A.shape[1]
    sigma2 = np.sum(A * A) / S  # every ICT shape moves a marker
    D = np.diff(np.eye(len(X)), axis=0)  # (F-1, F) frame differences, built here, not by the module
    B = (P - rig.rest_markers).reshape(len(X), -1)
    g = X @ (A.T @ A) - B @ A + sigma2 * (ridge * X + smooth * (D.T @ D) @ X + sparsity)
    scale = np.abs(g).max() + sigma2
    at_lo, at_hi = X <= 0.0, X >= upper
    assert np.abs(g[~at_lo & ~at_hi]).max(initial=0) < 1e-7 * scale
    assert g[at_lo].min(initial=0) > -1e-7 * scale
    assert g[at_hi].max(initial=0) < 1e-7 * scale


@pytest.mark.parametrize("solver", [{"full_rounds": 0}, {"max_rounds": 2}], ids=["murty-rule", "admm"])
@pytest.mark.parametrize("smooth", [0.0, 1.0])
def test_fallbacks_reach_the_same_optimum(ict, solver, smooth):
    """Murty's one-change-a-round rule and the ADMM fallback (forced here) agree with the
    active-set method's exact answer."""
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(20, shapes.n_shapes, seed=4) * 1.2, noise=0.2, seed=5)
    ref = solve_shapes(rig, shapes, P, ridge=1e-2, smooth=smooth)
    got = solve_shapes(rig, shapes, P, ridge=1e-2, smooth=smooth, _solver=solver)
    assert got.solver["admm"] == ("max_rounds" in solver) and not ref.solver["admm"]
    np.testing.assert_allclose(got.weights, ref.weights, atol=1e-6 if "max_rounds" in solver else 1e-10)


def test_smoothing_lowers_the_weight_error_under_noise_and_costs_residual(ict):
    rig, shapes, A = ict
    W = _curves(200, shapes.n_shapes, seed=6)
    P = _positions(rig, A, W, noise=0.3, seed=7)
    alone = solve_shapes(rig, shapes, P, ridge=1e-3, smooth=0.0)
    smooth = solve_shapes(rig, shapes, P, ridge=1e-3, smooth=1.0)
    err = lambda c: np.sqrt(np.mean((c.weights - W) ** 2))  # noqa: E731
    assert err(smooth) < 0.85 * err(alone)
    assert np.abs(np.diff(smooth.weights, axis=0)).mean() < 0.7 * np.abs(np.diff(alone.weights, axis=0)).mean()
    assert np.mean(smooth.residual ** 2) > np.mean(alone.residual ** 2)  # the data fit gives way a little


def test_the_solution_is_optimal_against_perturbations(ict):
    """No feasible nudge of the solution lowers the objective (smoothing and L1 on)."""
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(25, shapes.n_shapes, seed=8), noise=0.5, seed=9)
    p = dict(ridge=1e-3, smooth=0.5, sparsity=0.02)
    c = solve_shapes(rig, shapes, P, **p)
    sigma2 = np.sum(A * A) / A.shape[1]
    B = (P - rig.rest_markers).reshape(len(P), -1)
    vis = np.ones(P.shape[:2], bool)
    best = _objective(A, c.weights, B, vis, sigma2, **p)
    rng = np.random.default_rng(10)
    for _ in range(20):
        Y = np.clip(c.weights + rng.normal(0, 0.01, c.weights.shape), 0.0, 1.0)
        assert _objective(A, Y, B, vis, sigma2, **p) >= best - 1e-9 * abs(best)


def test_sparsity_switches_shapes_off(ict):
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(60, shapes.n_shapes, seed=11), noise=0.3, seed=12)
    dense = solve_shapes(rig, shapes, P)
    sparse = solve_shapes(rig, shapes, P, sparsity=0.05)
    assert (sparse.weights > 1e-6).sum() < 0.6 * (dense.weights > 1e-6).sum()


def test_ridge_settles_shapes_the_markers_cannot_see(ict):
    """A shape that moves no marker (here: a copy of another shape's deltas away from the
    markers is not available, so a shape of zeros) gets weight 0, not an arbitrary value."""
    rig, shapes, A = ict
    blind = ExampleShapes(shapes.neutral, np.concatenate([shapes.deltas[:5], np.zeros_like(shapes.deltas[:1])]),
                          (*shapes.names[:5], "blind"))
    P = _positions(rig, A[:, :5], _curves(10, 5, seed=13), noise=0.1, seed=14)
    c = solve_shapes(rig, blind, P)
    np.testing.assert_array_equal(c.weights[:, 5], 0.0)


def test_shapes_that_move_no_marker_do_not_change_the_others(ict):
    """A rig's tongue, teeth or eyeballs move no marker: adding such shapes must not weaken the
    ridge and smoothing on the shapes the markers see (sigma^2 is their mean only)."""
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(40, shapes.n_shapes, seed=24), noise=0.3, seed=25)
    more = ExampleShapes(shapes.neutral, np.concatenate([shapes.deltas, np.zeros_like(shapes.deltas[:20])]),
                         (*shapes.names, *(f"tongue{i}" for i in range(20))))
    a, b = solve_shapes(rig, shapes, P), solve_shapes(rig, more, P)
    np.testing.assert_allclose(b.weights[:, :shapes.n_shapes], a.weights, atol=1e-9)
    np.testing.assert_array_equal(b.weights[:, shapes.n_shapes:], 0.0)


def test_smoothing_is_defined_at_60_hz(ict):
    """The frame-difference term is weighted by (rate / 60)^2, so a smoothing spans the same time
    at any rate: a 120 Hz take with smooth s is the 60 Hz problem with smooth 4 s, and a take
    upsampled to 120 Hz solves like the original at the frames they share."""
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(60, shapes.n_shapes, seed=26), noise=0.3, seed=27)
    fast = solve_shapes(rig, shapes, Take(rig.labels, P, 2 * SMOOTH_RATE_HZ), smooth=2.0)
    np.testing.assert_allclose(fast.weights, solve_shapes(rig, shapes, P, smooth=8.0).weights, atol=1e-10)
    slow = solve_shapes(rig, shapes, Take(rig.labels, P, SMOOTH_RATE_HZ), smooth=10.0)
    up = np.empty((2 * len(P) - 1, *P.shape[1:]))
    up[0::2], up[1::2] = P, 0.5 * (P[:-1] + P[1:])
    fine = solve_shapes(rig, shapes, Take(rig.labels, up, 2 * SMOOTH_RATE_HZ), smooth=10.0)
    same_frames = np.abs(fine.weights[0::2] - slow.weights).max()
    per_frame = np.abs(solve_shapes(rig, shapes, up, smooth=10.0).weights[0::2] - slow.weights).max()  # 60 Hz rule
    assert same_frames < 0.5 * per_frame


def test_excluded_shapes_stay_at_zero_and_the_rest_solve_without_them(ict):
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(30, shapes.n_shapes, seed=28), noise=0.3, seed=29)
    P[4] = np.nan
    c = solve_shapes(rig, shapes, P, exclude=["eyeLook*", "jawForward"])
    off = np.array([n.startswith("eyeLook") or n == "jawForward" for n in shapes.names])
    assert off.sum() == 9 and c.parameters["exclude"] == [n for n, o in zip(shapes.names, off) if o]
    keep = np.arange(30) != 4
    np.testing.assert_array_equal(c.weights[np.ix_(keep, off)], 0.0)
    assert np.isnan(c.weights[4]).all()  # an unsolved frame is NaN for every shape, excluded ones too
    alone = solve_shapes(rig, shapes.subset(~off), P)
    np.testing.assert_allclose(c.weights[:, ~off], alone.weights, atol=1e-12)
    np.testing.assert_allclose(c.residual, alone.residual, atol=1e-12)
    for bad, msg in (("eyelook*", "matches none of the 53 shapes"), ("*", "at least one shape"), ([""], "strings")):
        with pytest.raises(RigError, match=msg):
            solve_shapes(rig, shapes, P, exclude=bad)


def test_marker_weights(ict):
    """Weight 0 is a missing marker; scaling every weight alike changes nothing; a heavier marker
    is fitted closer; bad weights are refused."""
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(25, shapes.n_shapes, seed=30), noise=0.5, seed=31)
    base = solve_shapes(rig, shapes, P)
    drop = rig.labels[:3]
    gone = P.copy()
    gone[:, :3] = np.nan
    # (the regularisers' scale sigma^2 leaves a weight-0 marker out too, so compare them with a
    # negligible ridge and no smoothing)
    exact = dict(ridge=1e-9, smooth=0.0)
    zero = solve_shapes(rig, shapes, P, marker_weights={lab: 0 for lab in drop}, **exact)
    np.testing.assert_allclose(zero.weights, solve_shapes(rig, shapes, gone, **exact).weights, atol=1e-6)
    np.testing.assert_array_equal(zero.visible, len(rig.labels) - 3)
    np.testing.assert_allclose(solve_shapes(rig, shapes, P, marker_weights={"*": 3.0}).weights, base.weights, atol=1e-10)
    k = 7
    heavy = solve_shapes(rig, shapes, P, marker_weights={rig.labels[k]: 20.0})
    miss = lambda c: np.linalg.norm((c.weights @ A.T).reshape(len(P), -1, 3)[:, k] + rig.rest_markers[k] - P[:, k], axis=1)  # noqa: E731
    assert miss(heavy).mean() < 0.9 * miss(base).mean()  # bounded by what the shapes can do at that marker
    assert heavy.parameters["marker_weights"] == {rig.labels[k]: 20.0}
    for bad, msg in (({"Nope*": 1}, "matches none of the rig's"), ({"*": -1}, "must be a finite number >= 0"),
                     ({"*": 0}, "at least one marker"), (["Chin"], "must map marker labels")):
        with pytest.raises(RigError, match=msg):
            solve_shapes(rig, shapes, P, marker_weights=bad)


def test_bounds(ict):
    rig, shapes, A = ict
    W = _curves(30, shapes.n_shapes, seed=15) * 2.0 - 0.3
    P = _positions(rig, A, W)
    np.testing.assert_allclose(solve_shapes(rig, shapes, P, ridge=1e-9, smooth=0.0, lower=-np.inf, upper=np.inf).weights, W, atol=1e-5)
    c = solve_shapes(rig, shapes, P, ridge=1e-9, smooth=0.0, lower=-0.1, upper=1.5)
    assert c.weights.min() == -0.1 and c.weights.max() == 1.5


def test_shape_bounds(ict):
    """A shape's own range: the solve equals scipy's BVLS with per-shape bounds frame by frame,
    a signed shape goes negative, later patterns win, and only shapes off the global range are
    recorded."""
    rig, shapes, A = ict
    W = _curves(20, shapes.n_shapes, seed=40) * 1.2
    W[:, shapes.names.index("jawLeft")] -= 0.4  # a shape driven below 0
    P = _positions(rig, A, W, noise=0.2, seed=41)
    own = {"jaw*": (0.0, 0.5), "jawLeft": (-1.0, 1.0), "mouthSmile_L": (0.0, np.inf)}
    ridge = 1e-3
    c = solve_shapes(rig, shapes, P, ridge=ridge, smooth=0.0, shape_bounds=own)
    lo, hi = np.zeros(shapes.n_shapes), np.ones(shapes.n_shapes)
    for k, n in enumerate(shapes.names):
        if n.startswith("jaw"):
            hi[k] = 0.5
    j, m = shapes.names.index("jawLeft"), shapes.names.index("mouthSmile_L")
    lo[j], hi[j], hi[m] = -1.0, 1.0, np.inf
    sigma2 = np.sum(A * A) / A.shape[1]
    Aa = np.vstack([A, np.sqrt(ridge * sigma2) * np.eye(A.shape[1])])
    B = (P - rig.rest_markers).reshape(len(P), -1)
    ref = np.array([lsq_linear(Aa, np.r_[b, np.zeros(A.shape[1])], bounds=(lo, hi), method="bvls", tol=1e-12).x for b in B])
    np.testing.assert_allclose(c.weights, ref, atol=1e-8)
    assert c.weights[:, j].min() < -0.1 and c.weights[:, shapes.names.index("jawOpen")].max() <= 0.5
    assert c.parameters["shape_bounds"] == {n: [float(lo[k]), float(hi[k])] for k, n in enumerate(shapes.names)
                                            if (lo[k], hi[k]) != (0.0, 1.0)}
    assert "shape_bounds" not in solve_shapes(rig, shapes, P, shape_bounds={"jawOpen": (0, 1)}).parameters
    with_smooth = solve_shapes(rig, shapes, P, shape_bounds=own)  # the banded path keeps the bounds too
    assert (with_smooth.weights >= lo - 1e-12).all() and (with_smooth.weights <= hi + 1e-12).all()
    for bad, msg in (({"nope*": (0, 1)}, "matches none of the 53 shapes"), ({"jawOpen": (1, 0)}, "lower < upper"),
                     ({"jawOpen": "0:1"}, r"must be a \(lower, upper\) pair"), ({"jawOpen": (0, "x")}, "two numbers"),
                     ([("jawOpen", (0, 1))], "must map shape names")):
        with pytest.raises(RigError, match=msg):
            solve_shapes(rig, shapes, P, shape_bounds=bad)
    with pytest.raises(RigError, match="needs every lower bound >= 0, got 'jawLeft' bounded -1:1"):
        solve_shapes(rig, shapes, P, sparsity=0.1, shape_bounds=own)
    # an excluded shape's bounds do not matter, so they do not block the L1 term
    solve_shapes(rig, shapes, P, sparsity=0.1, shape_bounds=own, exclude=["jawLeft"])


def test_shape_ridge(ict):
    """A shape's own ridge: the solve equals scipy's BVLS with per-shape ridge rows frame by frame;
    the KKT conditions hold with smoothing (the banded path, and the ADMM fallback); every shape at
    the global ridge is the plain solve bit for bit; a large ridge damps its shape toward 0 and
    only shapes off the global ridge are recorded."""
    rig, shapes, A = ict
    S = A.shape[1]
    W = _curves(24, S, seed=60) * 1.1
    P = _positions(rig, A, W, noise=0.3, seed=61)
    ridge = 1e-3
    own = {"mouth*": 0.05, "mouthSmile_L": 1e-5, "cheekPuff_L": 3.0}
    r = np.full(S, ridge)
    for k, n in enumerate(shapes.names):
        if n.startswith("mouth"):
            r[k] = 0.05
    r[shapes.names.index("mouthSmile_L")], r[shapes.names.index("cheekPuff_L")] = 1e-5, 3.0
    sigma2 = np.sum(A * A) / S
    B = (P - rig.rest_markers).reshape(len(P), -1)
    c = solve_shapes(rig, shapes, P, ridge=ridge, smooth=0.0, shape_ridge=own)
    Aa = np.vstack([A, np.diag(np.sqrt(r * sigma2))])
    ref = np.array([lsq_linear(Aa, np.r_[b, np.zeros(S)], bounds=(0, 1), method="bvls", tol=1e-12).x for b in B])
    np.testing.assert_allclose(c.weights, ref, atol=1e-8)
    assert c.parameters["shape_ridge"] == {n: float(r[k]) for k, n in enumerate(shapes.names) if r[k] != ridge}
    D = np.diff(np.eye(len(W)), axis=0)
    X = solve_shapes(rig, shapes, P, ridge=ridge, smooth=1.0, shape_ridge=own).weights  # the banded path
    g = X @ (A.T @ A) - B @ A + sigma2 * (r * X + 1.0 * (D.T @ D) @ X)
    scale = np.abs(g).max() + sigma2
    assert np.abs(g[(X > 0) & (X < 1)]).max(initial=0) < 1e-7 * scale and g[X <= 0].min(initial=0) > -1e-7 * scale
    mild = {"mouth*": 0.05, "cheekPuff_L": 3.0}  # the ADMM fallback (forced) reaches the active set's optimum
    exact = solve_shapes(rig, shapes, P, ridge=1e-2, smooth=1.0, shape_ridge=mild)
    admm = solve_shapes(rig, shapes, P, ridge=1e-2, smooth=1.0, shape_ridge=mild, _solver={"max_rounds": 2})
    assert admm.solver["admm"] and not exact.solver["admm"]
    np.testing.assert_allclose(admm.weights, exact.weights, atol=1e-6)
    plain = solve_shapes(rig, shapes, P, ridge=ridge)
    same = solve_shapes(rig, shapes, P, ridge=ridge, shape_ridge={"*": ridge})
    np.testing.assert_array_equal(same.weights, plain.weights)
    assert "shape_ridge" not in same.parameters
    puff = shapes.names.index("cheekPuff_L")
    damped = solve_shapes(rig, shapes, P, ridge=ridge, shape_ridge={"cheekPuff_L": 100.0})
    assert np.abs(damped.weights[:, puff]).max() < 0.2 * np.abs(plain.weights[:, puff]).max()
    for bad, msg in (({"nope*": 0.1}, "matches none of the 53 shapes"), ({"jawOpen": 0}, "shape ridge 'jawOpen'"),
                     ({"jawOpen": "x"}, "shape ridge 'jawOpen'"), ([("jawOpen", 0.1)], "must map shape names")):
        with pytest.raises(RigError, match=msg):
            solve_shapes(rig, shapes, P, shape_ridge=bad)


def test_missing_markers_drop_out_and_empty_frames_are_nan(ict):
    rig, shapes, A = ict
    W = _curves(12, shapes.n_shapes, seed=16)
    P = _positions(rig, A, W)
    P[3, [0, 5, 9]] = np.nan  # three markers missing: frame 3 is still determined
    P[7] = np.nan  # nothing visible
    c = solve_shapes(rig, shapes, P, ridge=1e-9, smooth=0.0)
    np.testing.assert_array_equal(c.visible, [len(rig.labels) - 3 * (f == 3) - len(rig.labels) * (f == 7) for f in range(12)])
    assert np.isnan(c.weights[7]).all() and np.isnan(c.residual[7])
    keep = np.arange(12) != 7
    np.testing.assert_allclose(c.weights[keep], W[keep], atol=1e-4)
    # the residual is the RMS over the markers a frame used
    noisy = P + np.random.default_rng(23).normal(0.0, 0.5, P.shape)
    c = solve_shapes(rig, shapes, noisy)
    r = (c.weights[3] @ A.T).reshape(-1, 3) + rig.rest_markers - noisy[3]
    np.testing.assert_allclose(c.residual[3], np.sqrt(np.nanmean(np.sum(r ** 2, axis=1))), rtol=1e-12)
    # with smoothing the empty frame still comes out NaN, never a value from its neighbours
    assert np.isnan(solve_shapes(rig, shapes, P, smooth=1.0).weights[7]).all()


def test_stats_summarise_the_solved_frames(ict):
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(20, shapes.n_shapes, seed=32), noise=0.3, seed=33)
    P[[2, 9]] = np.nan
    c = solve_shapes(rig, shapes, Take(rig.labels, P, 60.0, first_frame=101))
    st = c.stats()
    ok = np.isfinite(c.residual)
    assert st["solved_frames"] == 18 and st["worst_frame"] == 101 + int(np.nanargmax(c.residual))
    np.testing.assert_allclose(st["residual_rms_mm"], np.sqrt(np.nanmean(c.residual ** 2)), rtol=1e-12)
    np.testing.assert_allclose(st["worst_mm"], np.nanmax(c.residual), rtol=0)
    np.testing.assert_allclose(st["active_per_frame"], (np.abs(c.weights[ok]) > 1e-3).sum(axis=1).mean(), rtol=1e-12)
    np.testing.assert_allclose(st["peak"], np.nanmax(np.abs(c.weights), axis=0), rtol=0)
    none = solve_shapes(rig, shapes, np.full_like(P[:3], np.nan)).stats()
    assert none["solved_frames"] == 0 and none["residual_rms_mm"] is None and not none["peak"].any()


@pytest.mark.parametrize("ridge,smooth,context", [
    (1e-3, 0.0, 0),  # frames independent: exact
    (1e-2, 0.01, 12),  # a reach of 1 frame: each 50-frame chunk sees 12 frames either side
    (1e-3, 1.0, 200),  # the defaults: a reach of 32 frames, 380 frames of context, the whole take here
    (1e-5, 10.0, 200),  # a reach of 1,000 frames: the context grows with it (a fixed 256 failed by 0.1)
])
def test_chunks_agree_with_one_solve(ict, ridge, smooth, context):
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(200, shapes.n_shapes, seed=17), noise=0.3, seed=18)
    whole = solve_shapes(rig, shapes, P, ridge=ridge, smooth=smooth)
    parts = solve_shapes(rig, shapes, P, ridge=ridge, smooth=smooth, chunk=50)
    assert parts.solver["chunks"] == 4 and parts.solver["context_frames"] == context
    np.testing.assert_allclose(parts.weights, whole.weights, atol=1e-10 if smooth == 0 else 1e-6, rtol=0)


def test_a_take_is_used_in_the_rigs_label_order_and_keeps_its_timing(ict):
    rig, shapes, A = ict
    W = _curves(15, shapes.n_shapes, seed=19)
    P = _positions(rig, A, W)
    perm = np.random.default_rng(20).permutation(len(rig.labels))
    take = Take(tuple(rig.labels[i] for i in perm), P[:, perm], 120.0, first_frame=101)
    c = solve_shapes(rig, shapes, take, ridge=1e-9, smooth=0.0)
    np.testing.assert_allclose(c.weights, W, atol=1e-5)
    assert c.rate == 120.0 and c.frames[0] == 101 and c.frames[-1] == 115


def test_same_inputs_give_identical_curves(ict):
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(40, shapes.n_shapes, seed=21), noise=0.3, seed=22)
    a, b = (solve_shapes(rig, shapes, P, smooth=0.5) for _ in range(2))
    assert a.weights.tobytes() == b.weights.tobytes()


def test_shape_points(ict):
    _, shapes, _ = ict
    w = np.zeros(shapes.n_shapes)
    w[[2, 7]] = [0.5, 1.0]
    np.testing.assert_allclose(shape_points(shapes, w), shapes.neutral + 0.5 * shapes.deltas[2] + shapes.deltas[7], atol=1e-12)
    pts = shape_points(shapes, np.stack([w, np.full_like(w, np.nan)]))
    assert pts.shape == (2, *shapes.neutral.shape) and np.isnan(pts[1]).all()
    with pytest.raises(RigError, match="weights must be"):
        shape_points(shapes, w[:-1])


def test_bad_input_is_refused(ict):
    rig, shapes, A = ict
    P = rig.rest_markers[None]
    other = ExampleShapes(shapes.neutral[:-1], shapes.deltas[:, :-1], shapes.names)
    cases = [
        (dict(shapes=other), "must have the rig mesh's"),
        (dict(take=P[:, :-1]), r"must be \(m, 3\) or \(F, m, 3\)"),
        (dict(take="markers"), "must be a Take or numbers"),
        (dict(take=np.full_like(P, np.inf)), "finite or NaN"),
        (dict(take=P[:0]), r"at least one frame, got shape \(0, \d+, 3\)"),  # numpy's reshape ValueError before
        (dict(ridge=0.0), "ridge must be"),
        (dict(ridge=float("nan")), "ridge must be"),
        (dict(smooth=-1.0), "smooth must be"),
        (dict(sparsity=float("inf")), "sparsity must be"),
        # absurd magnitudes: an OverflowError traceback (1e-320, 1e308), LinAlgError (1e20), NaN curves (1e308)
        (dict(ridge=1e-320), r"ridge must be from 1e-12 to 1e\+12, got 1e-320"),
        (dict(ridge=1.7e308), r"ridge must be from 1e-12 to 1e\+12"),
        (dict(smooth=1.7e308), r"smooth must be at most 1e\+12"),
        (dict(smooth=1e20), r"smooth must be at most 1e\+12"),
        (dict(sparsity=1.7e308), r"sparsity must be at most 1e\+12"),
        (dict(shape_ridge={"jawOpen": 1e-320}), r"shape ridge 'jawOpen' must be from 1e-12 to 1e\+12"),
        (dict(marker_weights={"Chin": 1e300}), r"marker weight 'Chin' must be 0 or from 1e-12 to 1e\+12"),
        (dict(lower=1.0, upper=1.0), "lower < upper"),
        (dict(lower=1e300, upper=float("inf")), r"allow a weight within 1e\+06 of 0"),  # forced 1e300, residual inf
        (dict(lower=-float("inf"), upper=-2e6), r"allow a weight within 1e\+06 of 0"),
        (dict(shape_bounds={"jawOpen": (1e30, 2e30)}), r"shape bounds 'jawOpen' must allow a weight within 1e\+06 of 0"),
        (dict(lower=float("nan")), "lower must be a number"),
        (dict(lower=-1.0, sparsity=0.1), "needs lower >= 0"),
        (dict(chunk=0), "chunk"),
        (dict(shapes=ExampleShapes(shapes.neutral, np.zeros_like(shapes.deltas[:2]), ("a", "b"))), "move none of the rig's markers"),
    ]
    for kw, msg in cases:
        args = dict(rig=rig, shapes=shapes, take=P)
        args.update(kw)
        with pytest.raises(RigError, match=msg):
            solve_shapes(**args)
    # a bound far out on the side that forces nothing is harmless
    assert np.isfinite(solve_shapes(rig, shapes, P, lower=-1e300, upper=1e300).weights).all()


def _clashes(c, groups) -> int:
    """(frame, group) cells where two or more of a group's shapes are non-zero."""
    idx = [[k for k, n in enumerate(c.names) if any(fnmatch.fnmatchcase(n, p) for p in g)] for g in groups]
    return int(sum(((c.weights[:, g] != 0).sum(axis=1) >= 2).sum() for g in idx))


@pytest.mark.parametrize("smooth", [0.0, 1.0])
def test_exclusive_groups_leave_one_shape_of_a_group_per_frame(ict, smooth):
    """Noise makes the fit mix a pair of contradicting shapes; with the pair exclusive no frame
    has two of a group, and the other weights are the optimum with the losers held at 0: the
    KKT conditions hold on every weight but the group members at 0."""
    rig, shapes, A = ict
    W = _curves(60, shapes.n_shapes, seed=11)
    P = _positions(rig, A, W, noise=0.6, seed=12)
    groups = [("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"), ("eyeLookIn_L", "eyeLookOut_L", "eyeLookUp_L")]
    plain = solve_shapes(rig, shapes, P, smooth=smooth)
    c = solve_shapes(rig, shapes, P, smooth=smooth, exclusive=groups)
    assert _clashes(plain, groups) > 0 and _clashes(c, groups) == 0
    assert c.solver["exclusive_rounds"] >= 1 and c.solver["exclusive_held"] > 0
    assert c.parameters["exclusive"] == [list(g) for g in groups]
    X = c.weights
    S = A.shape[1]
    sigma2 = np.sum(A * A) / S
    D = np.diff(np.eye(len(X)), axis=0)
    B = (P - rig.rest_markers).reshape(len(X), -1)
    g = X @ (A.T @ A) - B @ A + sigma2 * (1e-3 * X + smooth * (D.T @ D) @ X)
    member = np.isin(np.arange(S), [shapes.names.index(n) for grp in groups for n in grp])
    held = member[None, :] & (X == 0)  # held by the groups, or at the lower bound: either may push
    scale = np.abs(g).max() + sigma2
    free = (X > 0) & (X < 1)
    assert np.abs(g[free]).max() < 1e-7 * scale
    assert g[(X <= 0) & ~held].min(initial=0) > -1e-7 * scale and g[X >= 1].max(initial=0) < 1e-7 * scale
    # the residual grows a little: the groups take away freedom the noise used
    assert np.sqrt(np.mean(c.residual ** 2)) >= np.sqrt(np.mean(plain.residual ** 2))


def test_exclusive_frames_alone_equal_scipy_bvls_without_the_held_shapes(ict):
    """Without smoothing each frame is its own problem: its weights are BVLS's on the shapes left
    once the group members it holds at 0 are dropped."""
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(30, shapes.n_shapes, seed=13), noise=0.5, seed=14)
    groups = [("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"), ("mouthSmile_L", "mouthFrown_L")]
    c = solve_shapes(rig, shapes, P, smooth=0.0, exclusive=groups)
    S = A.shape[1]
    sigma2 = np.sum(A * A) / S
    B = (P - rig.rest_markers).reshape(len(P), -1)
    member = np.isin(np.arange(S), [shapes.names.index(n) for grp in groups for n in grp])
    for f in range(len(P)):
        keep = ~(member & (c.weights[f] == 0))
        Aa = np.vstack([A[:, keep], np.sqrt(1e-3 * sigma2) * np.eye(keep.sum())])
        ref = lsq_linear(Aa, np.r_[B[f], np.zeros(keep.sum())], bounds=(0, 1), method="bvls", tol=1e-12).x
        np.testing.assert_allclose(c.weights[f, keep], ref, atol=1e-8)
    assert _clashes(c, groups) == 0


def test_exclusive_groups_that_never_clash_change_nothing(ict):
    """Groups of shapes the plain solve never has non-zero together: the same weights, bit for bit,
    and no round past the first."""
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(40, shapes.n_shapes, seed=15), noise=0.2, seed=15)
    plain = solve_shapes(rig, shapes, P, smooth=0.0)
    nz = plain.weights != 0
    apart = [(i, j) for i in range(shapes.n_shapes) for j in range(i + 1, shapes.n_shapes)
             if nz[:, i].any() and nz[:, j].any() and not (nz[:, i] & nz[:, j]).any()]
    assert len(apart) >= 2
    groups = [(shapes.names[i], shapes.names[j]) for i, j in apart[:2]]
    c = solve_shapes(rig, shapes, P, smooth=0.0, exclusive=groups)
    np.testing.assert_array_equal(c.weights, plain.weights)
    assert c.solver["exclusive_rounds"] == 0 and c.solver["exclusive_held"] == 0


def test_exclusive_groups_with_chunks_signed_and_excluded_shapes(ict):
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(90, shapes.n_shapes, seed=16), noise=0.6, seed=17)
    groups = [("jawLeft", "jawRight"), ("mouthLeft", "mouthRight", "mouthPucker")]
    c = solve_shapes(rig, shapes, P, smooth=1.0, chunk=25, exclusive=groups,
                     shape_bounds={"mouthLeft": (-1, 1)}, exclude=["jawRight"])
    assert c.solver["chunks"] == 4 and _clashes(c, groups) == 0
    assert (c.weights[:, shapes.names.index("jawRight")] == 0).all()
    assert c.parameters["exclusive"] == [["jawLeft", "jawRight"], ["mouthLeft", "mouthPucker", "mouthRight"]]
    # the same groups given twice over by patterns are the same groups
    again = solve_shapes(rig, shapes, P, smooth=1.0, chunk=25, exclusive=[("jaw[LR]*",), ("mouthLeft", "mouthPuck*", "mouth*ight")],
                         shape_bounds={"mouthLeft": (-1, 1)}, exclude=["jawRight"])
    np.testing.assert_array_equal(again.weights, c.weights)


def test_bad_exclusive_groups_are_refused(ict):
    rig, shapes, A = ict
    P = rig.rest_markers[None]
    cases = [
        ("jawLeft,jawRight", "exclusive must be a list of groups of shape names, got 'jawLeft,jawRight'"),
        (["jawLeft", "jawRight"], "an exclusive group must be a list of shape names or patterns, got 'jawLeft'"),
        ([("jawLeft", 3)], "an exclusive group must be a list of shape names or patterns"),
        ([("jawLeft", "jawRigth")], "exclusive pattern 'jawRigth' matches none of the 53 shapes"),
        ([("jawLeft", "jawL*")], r"an exclusive group needs two or more shapes, got \['jawLeft', 'jawL\*'\] naming only 'jawLeft'"),
        ([("jawLeft", "jawRight"), ()], r"an exclusive group needs two or more shapes, got \[\]$"),
    ]
    for groups, msg in cases:
        with pytest.raises(RigError, match=msg):
            solve_shapes(rig, shapes, P, exclusive=groups)
    with pytest.raises(RigError, match="exclusive shapes must be allowed weight 0 .*, got 'jawOpen' bounded 0.1:1"):
        solve_shapes(rig, shapes, P, exclusive=[("jawOpen", "mouthClose")], shape_bounds={"jawOpen": (0.1, 1)})


def test_the_largest_weight_of_a_clash_wins():
    from mimika.engine.solve import _exclusive_losers

    W = np.array([[0.5, 0.2, 0.0, 0.1],    # a clash of 0 and 1 (0 wins); 3 is in no group
                  [0.0, 0.3, 0.0, 0.9],    # one non-zero member: no clash
                  [-0.6, 0.4, 0.1, 0.0],   # signed: |-0.6| wins over 0.4 and 0.1
                  [0.2, 0.2, 0.0, 0.0]])   # a tie: the first wins
    groups = [np.array([0, 1, 2])]
    lose = _exclusive_losers(W, groups, np.zeros(W.shape, bool))
    np.testing.assert_array_equal(lose, [[0, 1, 0, 0], [0, 0, 0, 0], [0, 1, 1, 0], [0, 1, 0, 0]])
    held = np.zeros(W.shape, bool)
    held[0, 1] = True
    assert not _exclusive_losers(W, groups, held)[0, 1]  # only new ones are returned
    # a shape in two groups: b loses to a; c, beaten only by b, which is held, no longer mixes
    chain = [np.array([0, 1]), np.array([1, 2])]
    np.testing.assert_array_equal(_exclusive_losers(np.array([[0.5, 0.4, 0.3], [0.3, 0.4, 0.5], [0.4, 0.5, 0.3]]), chain,
                                                    np.zeros((3, 3), bool)), [[0, 1, 0], [0, 1, 0], [1, 0, 1]])


@pytest.mark.parametrize("smooth", [0.0, 1.0])
def test_exclusive_groups_reach_the_same_weights_through_the_admm_fallback(ict, smooth):
    """The held weights stay 0 in ADMM too (forced here): the same clash-free weights."""
    rig, shapes, A = ict
    P = _positions(rig, A, _curves(20, shapes.n_shapes, seed=18), noise=0.6, seed=19)
    groups = [("jawLeft", "jawRight"), ("mouthLeft", "mouthRight")]
    ref = solve_shapes(rig, shapes, P, ridge=1e-2, smooth=smooth, exclusive=groups)
    got = solve_shapes(rig, shapes, P, ridge=1e-2, smooth=smooth, exclusive=groups, _solver={"max_rounds": 2})
    assert got.solver["admm"] and ref.solver["exclusive_held"] > 0
    np.testing.assert_allclose(got.weights, ref.weights, atol=1e-6)
    assert _clashes(got, groups) == 0


def test_exclusive_groups_hold_nothing_in_frames_no_marker_sees(ict, monkeypatch):
    """With smoothing the weights bridge a gap of unsolved frames, mixing a pair where the face
    goes from one side to the other; those frames are NaN, so nothing is held there (nothing
    counted, nothing pulling the neighbours), and the solved frames still never mix the pair."""
    import mimika.engine.solve as solve_mod

    rig, shapes, A = ict
    F = 200
    W = _curves(F, shapes.n_shapes, seed=20)
    t = np.arange(F)
    jl, jr = shapes.names.index("jawLeft"), shapes.names.index("jawRight")
    W[:, jl] = 0.6 * np.sin(np.pi * t / 100) * (t < 100)
    W[:, jr] = 0.6 * np.sin(np.pi * (t - 100) / 100) * (t >= 100)
    P = _positions(rig, A, W, noise=0.3, seed=21)
    P[85:115] = np.nan
    pins = []
    real = solve_mod._box_qp

    def spy(*args, pin=None, **kw):
        pins.append(pin.copy())
        return real(*args, pin=pin, **kw)

    monkeypatch.setattr(solve_mod, "_box_qp", spy)
    groups = [("jawLeft", "jawRight")]
    c = solve_shapes(rig, shapes, P, smooth=1.0, exclusive=groups)
    assert np.isnan(c.weights[85:115]).all() and ((c.weights[:, [jl, jr]] > 0).sum(axis=1) <= 1).all()
    assert len(pins) == c.solver["exclusive_rounds"] + 1 and c.solver["exclusive_held"] > 0
    assert not pins[-1][85:115].any() and int(pins[-1].sum()) == c.solver["exclusive_held"]


def test_a_neutral_frame_calibrates_the_shapes_zero(ict):
    """The markers sit off the rig's rest by a constant offset (put on again another day): every
    frame is shapes plus that offset. Solved from the rig's rest, the offset is explained by shapes
    that are not there; calibrated on a frame where the actor is neutral, the weights come back."""
    rig, shapes, A = ict
    W = _curves(30, shapes.n_shapes, seed=40)
    k = 6
    W[k] = 0.0  # the actor's neutral in this take
    rng = np.random.default_rng(41)
    offset = rng.normal(0.0, 1.5, rig.rest_markers.shape)
    P = _positions(rig, A, W) + offset
    take = Take(rig.labels, P, 60.0, first_frame=101)
    plain = solve_shapes(rig, shapes, take, ridge=1e-9, smooth=0.0)
    assert np.abs(plain.weights - W).max() > 0.05 and "calibration" not in plain.parameters
    c = solve_shapes(rig, shapes, take, ridge=1e-9, smooth=0.0, neutral=101 + k)
    np.testing.assert_allclose(c.weights, W, atol=1e-5)
    np.testing.assert_allclose(c.residual, 0.0, atol=1e-5)
    cal = c.parameters["calibration"]
    d = np.linalg.norm(offset, axis=1)
    assert cal["frame"] == 101 + k and cal["offset_max_marker"] == rig.labels[int(np.argmax(d))]
    np.testing.assert_allclose([cal["offset_rms_mm"], cal["offset_max_mm"]], [np.sqrt(np.mean(d ** 2)), d.max()], rtol=1e-12)
    # the pose given as positions is the same calibration; bare positions count frames from 1
    same = solve_shapes(rig, shapes, take, ridge=1e-9, smooth=0.0, neutral=P[k])
    assert same.weights.tobytes() == c.weights.tobytes() and same.parameters["calibration"]["frame"] is None
    bare = solve_shapes(rig, shapes, P, ridge=1e-9, smooth=0.0, neutral=1 + k)
    assert bare.weights.tobytes() == c.weights.tobytes()
    # the rig's rest as the neutral is the default solve, bit for bit
    rest = solve_shapes(rig, shapes, take, neutral=rig.rest_markers)
    assert rest.weights.tobytes() == solve_shapes(rig, shapes, take).weights.tobytes()
    assert rest.parameters["calibration"]["offset_max_mm"] == 0.0


def test_a_neutral_must_see_every_marker_the_solve_uses(ict):
    rig, shapes, A = ict
    W = _curves(10, shapes.n_shapes, seed=42)
    W[0] = 0.0
    P = _positions(rig, A, W)
    P[0, [3, 8]] = np.nan
    with pytest.raises(RigError, match=rf"seen in the neutral frame 1, got 2 missing: {rig.labels[3]}, {rig.labels[8]} "):
        solve_shapes(rig, shapes, P, neutral=1)
    with pytest.raises(RigError, match=r"seen in the neutral, got 2 missing"):
        solve_shapes(rig, shapes, P, neutral=P[0])
    # dropped from the solve, they need no neutral; the others are calibrated on frame 1
    c = solve_shapes(rig, shapes, P, ridge=1e-9, smooth=0.0, neutral=1,
                     marker_weights={rig.labels[3]: 0, rig.labels[8]: 0})
    np.testing.assert_allclose(c.weights[1:], W[1:], atol=1e-5)
    np.testing.assert_array_equal(c.visible[1:], len(rig.labels) - 2)


@pytest.mark.parametrize("neutral,msg", [
    (0, r"frame number of the take in 1:4 \(or a range of them, first <= last\), got 0"),
    ((3, 2), r"in 1:4 \(or a range of them, first <= last\), got \(3, 2\)"),
    ((0, 2), r"in 1:4 .*, got \(0, 2\)"),
    ([2, 5], r"in 1:4 .*, got \[2, 5\]"),
    (5, r"in 1:4 .*, got 5"),
    (2.5, r"in 1:4 .*, got 2.5"),
    (float("nan"), r"in 1:4 .*, got nan"),
    (np.zeros((3, 3)), r"neutral positions must be \(\d+, 3\)"),
    ("frame 1", r"neutral must be a frame number or \(\d+, 3\) marker positions, got 'frame 1'"),
    (True, r"neutral positions must be"),
    ("inf", r"neutral positions must be"),
])
def test_bad_neutral_is_refused(ict, neutral, msg):
    rig, shapes, _ = ict
    P = np.repeat(rig.rest_markers[None], 4, axis=0)
    with pytest.raises(RigError, match=msg):
        solve_shapes(rig, shapes, P, neutral=neutral)
    with pytest.raises(RigError, match="finite or NaN"):
        solve_shapes(rig, shapes, P, neutral=np.full_like(rig.rest_markers, np.inf))


def test_a_hold_of_neutral_frames_averages_their_noise(ict):
    """Calibrating on one noisy frame carries its noise into every frame; the mean of a hold of
    neutral frames (each marker over the frames it is seen in) carries a fraction of it."""
    rig, shapes, A = ict
    W = _curves(60, shapes.n_shapes, seed=43)
    W[:20] = 0.0  # the take starts with a neutral hold
    offset = np.random.default_rng(44).normal(0.0, 1.5, rig.rest_markers.shape)
    P = _positions(rig, A, W, noise=0.3, seed=45) + offset
    P[3, [2, 4]] = np.nan  # missing in some frames of the hold: they are averaged over the others
    take = Take(rig.labels, P, 60.0, first_frame=1001)
    c = solve_shapes(rig, shapes, take, neutral=(1001, 1020))
    seen = np.isfinite(P[:20]).all(axis=2)
    mean = np.array([P[:20][seen[:, j], j].mean(axis=0) for j in range(len(rig.labels))])
    np.testing.assert_allclose(solve_shapes(rig, shapes, take, neutral=mean).weights, c.weights, rtol=0, atol=1e-12)
    assert c.parameters["calibration"]["frame"] == [1001, 1020]
    one = solve_shapes(rig, shapes, take, neutral=1001)
    true = solve_shapes(rig, shapes, take, neutral=rig.rest_markers + offset)  # the zero without noise
    err = lambda x: np.sqrt(np.mean((x.weights - true.weights) ** 2))  # noqa: E731
    assert err(c) < 0.5 * err(one)
    assert solve_shapes(rig, shapes, take, neutral=(1005, 1005)).weights.tobytes() == \
        solve_shapes(rig, shapes, take, neutral=1005).weights.tobytes()
    P[:20, 7] = np.nan  # a marker seen in none of the hold's frames
    with pytest.raises(RigError, match=rf"seen in at least one of the neutral frames 1001:1020, got 1 missing: {rig.labels[7]} "):
        solve_shapes(rig, shapes, Take(rig.labels, P, 60.0, first_frame=1001), neutral=(1001, 1020))


def test_settings_text_counts_in_the_singular_and_the_plural():
    assert settings_text(1e-3, 1, 0, "0:1", exclusive=1, held=3).endswith(", 1 exclusive group holding 3 weights at 0")
    assert settings_text(1e-3, 1, 0, "0:1", exclusive=2).endswith(", 2 exclusive groups")
