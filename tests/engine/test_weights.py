"""Eq. 3-7 (mimika.engine.weights) on synthetic curved sheets: the properties of METHOD.md §8.

The vertex owners here come from the markers' 2-D Delaunay triangulation of the sheet (a height
field, so the vertical prism is a fair owner); the real association is tested in test_build.py.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial import Delaunay

from _rigdata import curved_grid, jittered_markers
from mimika.engine import Rig, deform
from mimika.engine import weights as W
from mimika.engine.marker_mesh import MarkerMesh
from mimika.errors import RigError


def _sheet(k=5, jitter=4.0, amp=8.0, seed=0, nx=45):
    """Sheet, markers at vertices, a Delaunay marker mesh without slivers, owners by prism."""
    rng = np.random.default_rng(seed)
    v, f = curved_grid(nx, nx, amp=amp)
    mv = jittered_markers(v, k, 100.0, jitter, rng)
    pos = v[mv]
    dl = Delaunay(pos[:, :2])
    tris = dl.simplices.copy()
    c = pos[tris][:, :, :2]
    d1, d2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    flip = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0
    tris[flip] = tris[flip][:, [0, 2, 1]]
    c = pos[tris][:, :, :2]
    e = [np.roll(c, -1, 1) - c, np.roll(c, -2, 1) - c]
    cosang = (e[0] * e[1]).sum(-1) / np.linalg.norm(e[0], axis=-1) / np.linalg.norm(e[1], axis=-1)
    keep = np.degrees(np.arccos(np.clip(cosang, -1, 1))).min(axis=1) > 20
    newid = np.cumsum(keep) - 1
    s = dl.find_simplex(v[:, :2])
    owner = np.where((s >= 0) & keep[s], newid[s], -1).astype(np.int64)
    owner[mv] = -1  # give each marker's vertex to a triangle with that corner
    mm = MarkerMesh(pos, tris[keep])
    for j, vid in enumerate(mv):
        inc = np.flatnonzero((mm.triangles == j).any(axis=1))
        owner[vid] = inc[0] if inc.size else -1
    return v, f, mv, mm, owner


def _weights(mm, v, owner, lam_fit=0.1, lam_affine=0.1, separated=None):
    pr = W.project_barycentric(mm, v, owner)
    P = W.fit_control_points(mm, v, owner, pr.barycentric, lam_fit=lam_fit)
    em, ec = W.edge_coefficients(mm, P, lam_affine=lam_affine, separated=separated)
    infl, w = W.six_weights(mm, owner, pr.barycentric, em, ec)
    return pr, P, em, ec, infl, w


def _rig(v, f, mm, owner, infl, w):
    return Rig(
        labels=tuple(f"M{i}" for i in range(len(mm.positions))),
        rest_markers=mm.positions, vertices=v, faces=f, triangles=mm.triangles,
        owner=owner, influences=infl, weights=w, static=owner < 0,
    )


sheets = st.builds(
    dict,
    k=st.integers(3, 6),
    jitter=st.sampled_from([0.0, 1.5, 4.0, 6.0]),
    amp=st.sampled_from([0.0, 2.0, 6.0, 10.0, 15.0]),
    seed=st.integers(0, 1000),
    lam=st.sampled_from([0.01, 0.1, 1.0, 10.0]),
)


@given(p=sheets)
def test_partition_of_unity_translation_and_interpolation(p):
    v, f, mv, mm, owner = _sheet(p["k"], p["jitter"], p["amp"], p["seed"], nx=30)
    _, _, _, _, infl, w = _weights(mm, v, owner, p["lam"], p["lam"])
    ex = owner >= 0
    # 1. partition of unity; static rows carry nothing
    np.testing.assert_allclose(w[ex].astype(np.float64).sum(axis=1), 1.0, atol=1e-6)
    assert not w[~ex].any()
    # 3. a vertex at a marker has weight 1 on that marker
    used = np.isin(np.arange(len(mv)), mm.triangles)
    np.testing.assert_array_equal(infl[mv[used], 0], np.flatnonzero(used))
    np.testing.assert_allclose(w[mv[used], 0], 1.0, atol=1e-6)
    # 2. translation: every expressive vertex moves by exactly t, static ones stay
    rig = _rig(v, f, mm, owner, infl, w)
    t = np.array([3.0, -7.5, 12.25])
    out = deform(rig, mm.positions + t)
    np.testing.assert_allclose(out[ex], v[ex] + t, atol=1e-4)
    np.testing.assert_array_equal(out[~ex], v[~ex])


def test_projection_is_exact_on_a_plane_and_orthogonal_there():
    v, f = curved_grid(20, 20, amp=0.0, bend=0.0)
    mv = np.array([0, 19, 399, 380, 210])
    mm = MarkerMesh(v[mv], np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]))
    owner = np.full(len(v), -1)  # reference owner: the triangle that contains the vertex in 2-D
    for t, tri in enumerate(mm.triangles):  # 4 triangles, not vertices
        c = v[mv][tri][:, :2]
        T = np.array([c[0] - c[2], c[1] - c[2]]).T
        lam = np.linalg.solve(T, (v[:, :2] - c[2]).T).T
        inside = (lam >= -1e-12).all(1) & (lam.sum(1) <= 1 + 1e-12)
        owner[inside & (owner < 0)] = t
    assert (owner >= 0).all()
    pr = W.project_barycentric(mm, v, owner)
    assert pr.orthogonal.all() and not pr.clamped.any()
    np.testing.assert_allclose(pr.projected, v, atol=1e-9)
    recon = np.einsum("kj,kjc->kc", pr.barycentric, mm.corners[owner])
    np.testing.assert_allclose(recon, v, atol=1e-9)


def _sphere_patch(R: float = 50.0):
    """Four marker triangles on a sphere of radius R: (marker mesh, T0's corners, T0's apex)."""
    ang = np.array([[0.0, 0.0], [0.3, 0.0], [0.15, 0.28], [-0.15, 0.28], [0.45, 0.28], [0.15, -0.28]])
    pts = R * np.stack([np.sin(ang[:, 0]) * np.cos(ang[:, 1]), np.sin(ang[:, 1]), np.cos(ang[:, 0]) * np.cos(ang[:, 1])], 1)
    mm = MarkerMesh(pts, np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2], [0, 5, 1]]))
    N, C = mm.edge_plane_normals[0], mm.corners[0]
    return mm, C, np.linalg.solve(N, np.einsum("jk,jk->j", N, C))


def test_central_projection_from_the_apex_on_a_curved_patch():
    """Eq. 3-4 on a patch of a sphere: v' lies in T's plane, on the line from the apex through
    v; a point on an edge plane projects onto that edge (the pyramid maps onto T)."""
    rng = np.random.default_rng(2)
    R = 50.0
    mm, C, apex = _sphere_patch(R)
    bc = rng.dirichlet([2, 2, 2], size=50)
    q = bc @ C
    q = R * q / np.linalg.norm(q, axis=1, keepdims=True)  # points on the sphere above T0
    pr = W.project_barycentric(mm, q, np.zeros(50, dtype=np.int64))
    assert not pr.orthogonal.any() and not pr.clamped.any()
    np.testing.assert_allclose((pr.projected - C[0]) @ mm.normals[0], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.cross(pr.projected - apex, q - apex), 0.0, atol=1e-7)
    np.testing.assert_allclose(np.einsum("kj,jc->kc", pr.barycentric, C), pr.projected, atol=1e-9)
    # a point on edge plane 0 (through A, B) above the edge projects onto edge AB: c = 0
    on_plane = 0.5 * (C[0] + C[1]) + 3.0 * np.cross(mm.edge_plane_normals[0][0], C[1] - C[0]) / np.linalg.norm(C[1] - C[0])
    pr2 = W.project_barycentric(mm, on_plane[None], np.zeros(1, dtype=np.int64))
    np.testing.assert_allclose(pr2.barycentric[0, 2], 0.0, atol=1e-9)


def test_outside_vertices_are_clamped_and_counted():
    pts = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0]])
    mm = MarkerMesh(pts, np.array([[0, 1, 2]]))
    q = np.array([[2.0, 2, 1], [20, 20, 0], [-5, 1, 3]])
    pr = W.project_barycentric(mm, q, np.zeros(3, dtype=np.int64))
    np.testing.assert_array_equal(pr.clamped, [False, True, True])
    assert (pr.barycentric >= 0).all()
    np.testing.assert_allclose(pr.barycentric.sum(1), 1.0)
    np.testing.assert_allclose(pr.barycentric[1], [0.0, 0.5, 0.5])


def test_strong_regularisers_give_linear_barycentric_weights():
    v, f, mv, mm, owner = _sheet(5, 3.0, 10.0, 7)
    pr = W.project_barycentric(mm, v, owner)
    li, lw = W.linear_weights(mm, owner, pr.barycentric)
    for lam in (np.inf, 1e9):
        _, _, _, _, infl, w = _weights(mm, v, owner, lam, lam)
        A = _rig(v, f, mm, owner, infl, w).weight_matrix.toarray()
        B = _rig(v, f, mm, owner, li, lw).weight_matrix.toarray()
        np.testing.assert_allclose(A, B, atol=1e-6)


def test_fit_beats_the_flat_bezier_and_regulariser_is_dimensionless():
    v, f, mv, mm, owner = _sheet(5, 3.0, 12.0, 3)
    pr = W.project_barycentric(mm, v, owner)
    ex = owner >= 0
    rms = {}
    for lam in (np.inf, 1.0, 0.1, 0.01):
        P = W.fit_control_points(mm, v, owner, pr.barycentric, lam_fit=lam)
        S = W.bezier_points(mm, owner, pr.barycentric, P)
        rms[lam] = np.sqrt(((S - v)[ex] ** 2).sum(1).mean())
    assert rms[0.01] < rms[0.1] < rms[1.0] < rms[np.inf]
    assert rms[0.1] < 0.5 * rms[np.inf]
    # the same problem in cm (all lengths / 10) gives the same weights
    mm_cm = MarkerMesh(mm.positions / 10.0, mm.triangles)
    _, _, _, _, i1, w1 = _weights(mm, v, owner)
    _, _, _, _, i2, w2 = _weights(mm_cm, v / 10.0, owner)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_allclose(w1, w2, atol=1e-5)


def test_near_affine_precision_and_negative_weights_bounded():
    """Property 5: sum_k w_k m_k is the Bezier point of the affinely expressed control points,
    and close to the fitted one; an affine marker motion reaches the skin nearly exactly."""
    v, f, mv, mm, owner = _sheet(5, 3.0, 8.0, 11)
    pr, P, em, ec, infl, w = _weights(mm, v, owner)
    ex = owner >= 0
    wm = (w[..., None].astype(np.float64) * mm.positions[infl]).sum(1)  # (n, 3)
    P_hat = (ec[..., None] * mm.positions[np.maximum(em, 0)]).sum(1)  # (E, 3)
    S_hat = W.bezier_points(mm, owner, pr.barycentric, P_hat)
    np.testing.assert_allclose(wm[ex], S_hat[ex], atol=1e-4)
    S = W.bezier_points(mm, owner, pr.barycentric, P)
    gap = np.linalg.norm(P - P_hat, axis=1).max()
    assert np.linalg.norm(wm - S, axis=1)[ex].max() <= (2.0 / 3.0) * gap + 1e-4
    # an affine motion x -> G x + t of the markers: error (G - I)(sum w m - v)
    G = np.array([[1.05, 0.02, 0.0], [-0.03, 0.97, 0.04], [0.01, 0.0, 1.02]])
    t = np.array([1.0, 2.0, -3.0])
    out = deform(_rig(v, f, mm, owner, infl, w), mm.positions @ G.T + t)
    err = np.linalg.norm(out - (v @ G.T + t), axis=1)[ex]
    bound = np.linalg.norm(G - np.eye(3), 2) * np.linalg.norm(wm - v, axis=1)[ex]
    assert (err <= bound + 1e-4).all()
    assert err.max() < 0.05 * np.abs(mm.positions).max() * np.linalg.norm(G - np.eye(3), 2)
    # 6. negative weights: few and small at the defaults
    neg = w[ex] < -1e-6
    assert w[ex].min() > -0.25
    assert neg.mean() < 0.25


def test_weight_jumps_across_edges_are_bounded_like_inside():
    """Property 4: the largest weight jump between neighbouring vertices of different triangles
    stays within twice the largest jump inside one triangle, and within 10 % of linear's."""
    v, f, mv, mm, owner = _sheet(5, 3.0, 8.0, 5, nx=60)
    pr, _, _, _, infl, w = _weights(mm, v, owner)
    li, lw = W.linear_weights(mm, owner, pr.barycentric)
    six = W.weight_jumps(_rig(v, f, mm, owner, infl, w).weight_matrix, f, owner)
    lin = W.weight_jumps(_rig(v, f, mm, owner, li, lw).weight_matrix, f, owner)
    assert 0 < six["across_max"] <= 2.0 * six["inside_max"]
    assert six["across_max"] <= 1.1 * lin["across_max"]
    assert six["across_p99"] <= 1.1 * lin["across_p99"]


def _two_triangles():
    # A=0, B=1 on the edge; C=2 above (upper lip), D=3 below (lower lip)
    pts = np.array([[0.0, 0, 0], [10, 0, 1], [5, 6, 2], [5, -6, 2]])
    return MarkerMesh(pts, np.array([[0, 1, 2], [1, 0, 3]]))


def test_lips_rule_drops_separated_opposite_markers():
    mm = _two_triangles()
    P = W.fit_control_points(mm, mm.positions, np.full(4, -1), np.zeros((4, 3)), lam_fit=1.0)
    P = P + np.array([0.0, 0.0, 1.5])  # a bulge that needs C and D to express
    sep = np.zeros((4, 4), dtype=bool)
    em0, c0 = W.edge_coefficients(mm, P, lam_affine=0.01)
    e = int(np.flatnonzero((mm.edges == [0, 1]).all(1))[0])
    assert (np.abs(c0[e, 2:]) > 1e-3).all()
    sep[2, 3] = sep[3, 2] = True
    em1, c1 = W.edge_coefficients(mm, P, lam_affine=0.01, separated=sep)
    np.testing.assert_array_equal(em1[e], [0, 1, -1, -1])
    np.testing.assert_allclose(c1[e, 2:], 0.0)
    np.testing.assert_allclose(c1.sum(1), 1.0, atol=1e-12)
    # a vertex in the upper triangle gets no weight on D, one in the lower none on C
    bary = np.array([[0.3, 0.3, 0.4], [0.3, 0.3, 0.4]])
    infl, w = W.six_weights(mm, np.array([0, 1]), bary, em1, c1)
    assert not ((infl[0] == 3) & (w[0] != 0)).any()
    assert not ((infl[1] == 2) & (w[1] != 0)).any()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)


def test_inputs_are_not_mutated_and_results_are_deterministic():
    v, f, mv, mm, owner = _sheet(4, 2.0, 6.0, 1, nx=30)
    v0, o0 = v.copy(), owner.copy()
    a = _weights(mm, v, owner)
    b = _weights(mm, v, owner)
    np.testing.assert_array_equal(v, v0)
    np.testing.assert_array_equal(owner, o0)
    np.testing.assert_array_equal(a[4], b[4])
    np.testing.assert_array_equal(a[5], b[5])


def test_pack_sorts_largest_first_and_pads_with_the_first_marker():
    slots = np.array([[4, 2, 7, -1, 3, -1], [1, 2, 3, -1, -1, -1]])
    wts = np.array([[0.2, 0.5, -0.1, 0.0, 0.4, 0.0], [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]])
    infl, w = W.pack_influences(slots, wts, np.array([False, False]))
    np.testing.assert_array_equal(infl[0], [2, 3, 4, 2, 2, 7])
    np.testing.assert_allclose(w[0], [0.5, 0.4, 0.2, 0, 0, -0.1], atol=1e-7)
    np.testing.assert_array_equal(infl[1], [2, 1, 3, 2, 2, 2])


def test_bad_parameters_are_refused():
    mm = _two_triangles()
    with pytest.raises(RigError, match=r"lam_fit must be a number > 0 and at most 1e\+12, or inf"):
        W.fit_control_points(mm, mm.positions, np.zeros(4, dtype=int), np.full((4, 3), 1 / 3), lam_fit=0.0)
    with pytest.raises(RigError, match=r"lam_affine must be a number > 0 and at most 1e\+12, or inf"):
        W.edge_coefficients(mm, np.zeros((5, 3)), lam_affine=-1.0)
    with pytest.raises(RigError, match=r"owner must be \(4,\)"):
        W.project_barycentric(mm, mm.positions, np.zeros(3, dtype=int))
    with pytest.raises(RigError, match=r"control points must be \(5, 3\)"):
        W.edge_coefficients(mm, np.zeros((4, 3)), lam_affine=1.0)


# found by a mutation review: the suite missed a change here
def test_shared_opposite_marker_is_counted_once():
    # B=1 interior with valence 3: marker 3 lies across both AB and BC of triangle 0
    pts = np.array([[0.0, 0, 0], [10, 0, 0], [5, 8, 0], [8, 3, -6.0]])
    mm = MarkerMesh(pts, np.array([[0, 1, 2], [1, 0, 3], [2, 1, 3]]))
    assert mm.opposite[0, 0] == mm.opposite[0, 1] == 3
    P = 0.5 * (pts[mm.edges[:, 0]] + pts[mm.edges[:, 1]]) + np.array([0, 0, 2.0])
    em, ec = W.edge_coefficients(mm, P, lam_affine=0.01)
    bary = np.array([[0.2, 0.5, 0.3]])
    infl, w = W.six_weights(mm, np.array([0]), bary, em, ec)
    np.testing.assert_allclose(w.astype(np.float64).sum(1), 1.0, atol=1e-6)
    nz = infl[0][w[0] != 0]
    assert len(nz) == len(set(nz.tolist()))


# found by a mutation review: the suite missed a change here
def test_vertex_beyond_the_apex_is_projected_orthogonally():
    mm, C, apex = _sphere_patch()
    q = (apex + (apex - C.mean(0)) * 0.5)[None]  # beyond the apex, away from T
    pr = W.project_barycentric(mm, q, np.zeros(1, dtype=np.int64))
    assert pr.orthogonal[0]
    h = (q[0] - C[0]) @ mm.normals[0]
    np.testing.assert_allclose(pr.projected[0], q[0] - h * mm.normals[0], atol=1e-9)


# found by a mutation review: the suite missed a change here
def test_largest_weight_absorbs_float32_rounding_exactly():
    slots = np.tile(np.arange(6), (200, 1))
    rng = np.random.default_rng(0)
    wts = rng.dirichlet(np.ones(6), size=200)
    infl, w = W.pack_influences(slots, wts, np.zeros(200, bool))
    np.testing.assert_array_equal(w[:, 0], (1.0 - w[:, 1:].astype(np.float64).sum(1)).astype(np.float32))


# found by a mutation review: the suite missed a change here
def test_lips_rule_also_drops_a_marker_separated_from_an_edge_end():
    pts = np.array([[0.0, 0, 0], [10, 0, 1], [5, 6, 2], [5, -6, 2]])
    mm = MarkerMesh(pts, np.array([[0, 1, 2], [1, 0, 3]]))
    P = W.fit_control_points(mm, mm.positions, np.full(4, -1), np.zeros((4, 3)), lam_fit=1.0) + [0, 0, 1.5]
    sep = np.zeros((4, 4), bool)
    sep[2, 0] = sep[0, 2] = True  # C separated from A, an end of the other triangle (A, B, D)
    em, ec = W.edge_coefficients(mm, P, lam_affine=0.01, separated=sep)
    e = int(np.flatnonzero((mm.edges == [0, 1]).all(1))[0])
    assert em[e, 2] == -1 and ec[e, 2] == 0.0


# found by a mutation review: the suite missed a change here
def test_fit_of_one_vertex_matches_the_closed_form():
    pts = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0]])
    mm = MarkerMesh(pts, np.array([[0, 1, 2]]))
    v = np.array([[5.0, 0.0, 3.0]])
    bary = np.array([[0.5, 0.5, 0.0]])
    for lam in (0.1, 1.0, 10.0):
        P = W.fit_control_points(mm, v, np.array([0]), bary, lam_fit=lam)
        e = int(np.flatnonzero((mm.edges == [0, 1]).all(1))[0])
        mid = 0.5 * (pts[0] + pts[1])
        r = v[0] - 0.25 * pts[0] - 0.25 * pts[1]  # S - corner term = 2 * 0.25 * P
        lam_e = lam * (0.25 + 0.25)              # D_e = (2 ab)^2 = 0.25
        want = (0.5 * r + lam_e * mid) / (0.25 + lam_e)
        np.testing.assert_allclose(P[e], want, atol=1e-9)


def test_edge_expressions_fit_only_vertices_that_project_inside():
    """build_rig's Eq. 6-7 step: a clamped vertex (projected outside its triangle) has no say in
    the control points, however far it lies; the same vertex inside its triangle does."""
    v, f, mv, mm, owner = _sheet(k=4, amp=10.0, seed=3)
    far = np.flatnonzero(owner >= 0)[0]
    centroid = mm.centroids
    owner = owner.copy()
    owner[far] = int(np.argmax(np.linalg.norm(centroid[:, :2] - v[far, :2], axis=1)))  # the farthest triangle
    moved = v.copy()
    moved[far, 2] += 50.0
    results = []
    for verts in (v, moved):
        pr = W.project_barycentric(mm, verts, owner)
        assert pr.clamped[far]
        results.append(W.edge_expressions(mm, verts, owner, pr, lam_fit=0.1, lam_affine=0.1))
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_allclose(results[0][1], results[1][1], rtol=0, atol=0)
    # the fit with that vertex counted (plain fit_control_points on all owners) does move
    pr = W.project_barycentric(mm, moved, owner)
    P_all = W.fit_control_points(mm, moved, owner, pr.barycentric, lam_fit=0.1)
    _, c_all = W.edge_coefficients(mm, P_all, lam_affine=0.1)
    assert np.abs(c_all - results[1][1]).max() > 1e-3


# found by a mutation review: the suite missed a change here
def test_central_projection_does_not_depend_on_the_triangles_winding():
    """Eq. 3-4 on the sphere patch wound the other way (normals toward the centre, as on a
    concave patch of a face; the determinant of the edge-plane normals changes sign): the edge
    planes, the apex and v' are the same, and the barycentric coordinates follow the corners."""
    rng = np.random.default_rng(3)
    R = 50.0
    mm, C, apex = _sphere_patch(R)
    inv = MarkerMesh(mm.positions, mm.triangles[:, ::-1])
    assert np.linalg.det(inv.edge_plane_normals[0]) * np.linalg.det(mm.edge_plane_normals[0]) < 0
    q = rng.dirichlet([2, 2, 2], size=50) @ C
    q = R * q / np.linalg.norm(q, axis=1, keepdims=True)  # points on the sphere above T0
    own = np.zeros(50, dtype=np.int64)
    pr, pi = W.project_barycentric(mm, q, own), W.project_barycentric(inv, q, own)
    assert not pi.orthogonal.any() and not pi.clamped.any()
    np.testing.assert_allclose(np.cross(pi.projected - apex, q - apex), 0.0, atol=1e-7)
    np.testing.assert_allclose(pi.projected, pr.projected, atol=1e-9)
    np.testing.assert_allclose(pi.barycentric, pr.barycentric[:, ::-1], atol=1e-9)


# found by a mutation review: the suite missed a change here
def test_weight_jumps_sort_mesh_edges_into_across_and_inside():
    """Property 4's metric on a hand-made case: vertices 0-2 in triangle 0, vertex 3 in triangle
    1, vertex 4 static (its edges do not count)."""
    faces = np.array([[0, 1, 2], [1, 3, 2], [2, 3, 4]])
    owner = np.array([0, 0, 0, 1, -1])
    wm = sp.csr_matrix(np.array([[1.0, 0.0, 0.0], [0.9, 0.1, 0.0], [0.8, 0.2, 0.0], [0.3, 0.2, 0.5], [0.0, 0.0, 0.0]]))
    j = W.weight_jumps(wm, faces, owner)
    inside, across = [0.1, 0.2, 0.1], [0.6, 0.5]  # edges (0,1) (0,2) (1,2); (1,3) (2,3)
    np.testing.assert_allclose(j["inside_max"], 0.2)
    np.testing.assert_allclose(j["across_max"], 0.6)
    np.testing.assert_allclose(j["ratio"], 3.0)
    np.testing.assert_allclose(j["inside_p99"], np.percentile(inside, 99))
    np.testing.assert_allclose(j["across_p99"], np.percentile(across, 99))
