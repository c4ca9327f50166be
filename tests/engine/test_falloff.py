"""The falloff band and weight smoothing (mimika.engine.falloff, build_rig's ``falloff`` and
``smooth_iterations``) on the real ICT face and the retargeted scan: partition of unity with the
head, translation exactness, a band that fades monotonically, the paper's weights back at
(0, 0), and continuity at the border of the expressive area under a real jaw-open frame."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from _rigdata import ict_face, ict_markers
from mimika.engine import Rig, build_rig, deform, fill_gaps
from mimika.engine.build import check_rig_options
from mimika.engine.falloff import MAX_FALLOFF_MM, border_distances, border_vertices, check_falloff_width, falloff_band, smooth_weights, smoothstep_falloff, top_k_rows
from mimika.engine.marker_mesh import MarkerMesh
from mimika.engine.meshgraph import mesh_edges
from mimika.engine.retarget import retarget
from mimika.engine.weights import edge_coefficients, fit_control_points, project_barycentric, separation_matrix, six_weights
from mimika.errors import RigError
from mimika.io import load_fiducial_template, read_layout, read_mesh, read_take

JAW_OPEN_ROW = 432  # Jaw.c3d row with the jaw open widest


@pytest.fixture(scope="module")
def ict():
    mesh, names, deltas = ict_face()
    markers, ids, layout = ict_markers()
    return mesh, markers, ids, layout, names, deltas


@pytest.fixture(scope="module")
def ict_rigs(ict):
    mesh, markers, _, layout, _, _ = ict
    return {
        "default": build_rig(mesh, markers, layout),
        "hard": build_rig(mesh, markers, layout, falloff=0, smooth_iterations=0),
        "band_only": build_rig(mesh, markers, layout, smooth_iterations=0),
    }


def test_falloff_0_and_smooth_0_give_the_papers_weights_exactly(ict, ict_rigs):
    """At (0, 0) the rig is METHOD §6-8's: the weights of the step functions, static = owner -1."""
    mesh, markers, _, layout, _, _ = ict
    rig = ict_rigs["hard"]
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    mm = MarkerMesh(rig.rest_markers, rig.triangles)
    pr = project_barycentric(mm, v, rig.owner)
    P = fit_control_points(mm, v, np.where(pr.clamped, -1, rig.owner), pr.barycentric, lam_fit=1.0)
    em, ec = edge_coefficients(mm, P, lam_affine=3.0, separated=separation_matrix(rig.labels, layout))
    infl, w = six_weights(mm, rig.owner, pr.barycentric, em, ec)
    np.testing.assert_array_equal(rig.weights, w)
    np.testing.assert_array_equal(rig.influences, infl)
    np.testing.assert_array_equal(rig.static, rig.owner < 0)
    assert not rig.band.any() and rig.provenance["counts"]["band"] == 0
    # and both steps are the identity at 0
    ex = rig.owner >= 0
    i0, w0, band, _ = falloff_band(v, f, infl, w, ex, 0.0)
    i1, w1 = smooth_weights(f, infl, w, ex, np.zeros_like(ex), 0)
    for a, b in ((i0, infl), (w0, w), (i1, infl), (w1, w)):
        np.testing.assert_array_equal(a, b)
    assert not band.any()
    # the owners (association) do not depend on either step
    np.testing.assert_array_equal(ict_rigs["default"].owner, rig.owner)


def test_partition_of_unity_with_the_head_on_every_vertex(ict_rigs):
    for rig in ict_rigs.values():
        total = rig.weights.astype(np.float64).sum(1) + rig.head_weight
        np.testing.assert_allclose(total, 1.0, atol=1e-6)
        assert ((rig.head_weight >= 0) & (rig.head_weight <= 1)).all()
    rig = ict_rigs["default"]
    assert rig.band.sum() > 200 and not (rig.band & rig.static).any() and not (rig.band & rig.expressive).any()
    # band rows use five marker slots; the sixth (the head's in a UsdSkel export) is 0
    np.testing.assert_array_equal(rig.weights[rig.band, 5], 0.0)


@settings(max_examples=8)
@given(t=st.tuples(*[st.floats(-200, 200, allow_subnormal=False)] * 3))
def test_translation_exact_on_expressive_vertices_and_a_share_in_the_band(ict_rigs, t):
    rig = ict_rigs["default"]
    t = np.asarray(t)
    out = deform(rig, rig.rest_markers + t)
    np.testing.assert_allclose(out[rig.expressive], rig.vertices[rig.expressive] + t, atol=1e-4)
    s = 1.0 - rig.head_weight.astype(np.float64)
    np.testing.assert_allclose(out[rig.band], rig.vertices[rig.band] + s[rig.band, None] * t, atol=1e-4)
    np.testing.assert_array_equal(out[rig.static], rig.vertices[rig.static])


def test_band_fades_monotonically_with_geodesic_distance(ict, ict_rigs):
    """s = smoothstep of the distance from the nearest border vertex; each band vertex moves by
    s times the border vertex's (five-weight) motion, so between 0 and 1 times it, and less the
    farther out it lies; beyond the band nothing moves."""
    mesh, _, ids, _, names, deltas = ict
    rig = ict_rigs["band_only"]
    falloff = rig.provenance["parameters"]["falloff"]
    dist, src = border_distances(rig.vertices, rig.faces, rig.expressive, falloff)
    s = 1.0 - rig.head_weight.astype(np.float64)
    b = rig.band
    np.testing.assert_allclose(s[b], smoothstep_falloff(dist[b], falloff), atol=2e-6)
    order = np.argsort(dist[b])
    assert (np.diff(s[b][order]) <= 1e-6).all()  # non-increasing with distance
    assert np.isfinite(dist[b]).all() and (dist[b] < falloff).all()
    # paths run outward: inside the area (but for its border) there is no distance
    inner = rig.expressive & ~np.isin(np.arange(rig.n_vertices), border_vertices(rig.faces, rig.expressive))
    assert np.isinf(dist[inner]).all()
    # the sixth slot is the head's in a UsdSkel export: weight 0, padded with the first marker
    np.testing.assert_array_equal(rig.weights[b, 5], 0.0)
    np.testing.assert_array_equal(rig.influences[b, 5], rig.influences[b, 0])
    # under the real jawOpen expression
    pos = rig.rest_markers + deltas[names.index("jawOpen")][ids]
    d = deform(rig, pos) - rig.vertices
    mag = np.linalg.norm(d, axis=1)
    dropped = rig.provenance["counts"]["band_dropped_max"] * np.linalg.norm(pos - rig.rest_markers, axis=1).max()
    ratio_ok = mag[b] <= s[b] * (mag[src[b]] + 1.05 * dropped) + 1e-9
    assert ratio_ok.all()
    assert mag[src[b]].max() > 5.0  # the jaw moves the border a lot
    np.testing.assert_array_equal(d[rig.static], 0.0)
    # along one source, farther band vertices move less
    k = int(np.bincount(src[b]).argmax())
    same = np.flatnonzero(b & (src == k))
    assert len(same) >= 3
    o = same[np.argsort(dist[same])]
    assert (np.diff(mag[o]) <= 1e-6).all()


def _border_jump(rig: Rig, hard: Rig, disp: np.ndarray) -> float:
    """Largest |displacement difference| over mesh edges with one end in the expressive area and
    the other outside it (the hard rig's border, so both rigs are measured on the same edges)."""
    e = mesh_edges(rig.faces)
    ex = hard.expressive
    e = e[ex[e[:, 0]] != ex[e[:, 1]]]
    return float(np.linalg.norm(disp[e[:, 0]] - disp[e[:, 1]], axis=1).max())


@pytest.fixture(scope="module")
def scan_jaw(samples):
    """Jaw.c3d retargeted onto the scanned head (default rig), the same markers rigged with the
    hard border, and the head-space marker positions of the jaw-open frame."""
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    take = read_take(samples / "animface" / "Jaw.c3d")
    mesh = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    res = retarget(fill_gaps(take, layout), layout, mesh, template=load_fiducial_template())
    rig = res.rig
    markers = dict(zip(rig.labels, rig.rest_markers))
    hard = build_rig(mesh, markers, layout, triangles=rig.triangles, falloff=0.0, smooth_iterations=0)
    # Retarget.take is already in the target's head space: no head transform to undo
    head = res.take.positions[JAW_OPEN_ROW][rig.order_of(res.take.labels)]
    return rig, hard, head


def test_continuity_at_the_border_on_the_scan_jaw_open(scan_jaw):
    """The largest displacement jump across the hard border's edges is the tear. Measured
    (docs/rig.md): 29.5 mm with the hard border, 6.0 mm with the defaults (26 mm band, 5 smoothing steps)."""
    rig, hard, head = scan_jaw
    np.testing.assert_array_equal(rig.owner, hard.owner)
    d_rig = deform(rig, head) - rig.vertices
    d_hard = deform(hard, head) - hard.vertices
    j_rig, j_hard = _border_jump(rig, hard, d_rig), _border_jump(hard, hard, d_hard)
    assert j_hard > 10.0  # the tear is real
    assert j_rig < 0.3 * j_hard
    # the border vertices themselves barely change (the band is outside, smoothing is mild)
    bv = border_vertices(hard.faces, hard.expressive)
    assert np.median(np.linalg.norm(d_rig[bv] - d_hard[bv], axis=1)) < 0.25 * np.median(np.linalg.norm(d_hard[bv], axis=1))


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_falloff_is_refused(ict, bad):
    mesh, markers, _, layout, _, _ = ict
    with pytest.raises(RigError, match="falloff must be a finite distance >= 0 mm"):
        build_rig(mesh, markers, layout, falloff=bad)


@pytest.mark.parametrize("bad", [-1, 1.5])
def test_bad_smooth_iterations_are_refused(ict, bad):
    mesh, markers, _, layout, _, _ = ict
    with pytest.raises(RigError, match=r"smooth_iterations must be an integer in 0\.\.1000"):
        build_rig(mesh, markers, layout, smooth_iterations=bad)


def test_smoothing_keeps_markers_lips_rule_and_lowers_jumps(ict, ict_rigs):
    mesh, markers, ids, layout, _, _ = ict
    rig, hard = ict_rigs["default"], ict_rigs["hard"]
    # weight 1 at each marker's vertex (fixed rows)
    np.testing.assert_array_equal(rig.weights[ids], hard.weights[ids])
    # no weight on lower-lip markers for vertices of upper-lip triangles, and vice versa
    W = rig.weight_matrix.toarray()
    for a, b in (("upper_lip", "lower_lip"), ("lower_lip", "upper_lip")):
        own_m = [rig.index(x) for x in layout.groups[a]]
        other = [rig.index(x) for x in layout.groups[b]]
        tri = np.isin(rig.triangles, own_m).any(1) & ~np.isin(rig.triangles, other).any(1)
        own = rig.expressive & tri[np.maximum(rig.owner, 0)]
        assert own.sum() > 100
        np.testing.assert_array_equal(W[own][:, other], 0.0)
    # the largest weight jump inside the area falls
    e = mesh_edges(rig.faces)
    e = e[rig.expressive[e[:, 0]] & rig.expressive[e[:, 1]]]
    jump = lambda r: np.abs(r.weight_matrix[e[:, 0]] - r.weight_matrix[e[:, 1]]).max(axis=1).toarray().ravel()  # noqa: E731
    assert np.percentile(jump(rig), 99) < 0.9 * np.percentile(jump(hard), 99)


def test_top_k_rows_keeps_the_largest(rng):
    A = sp.random(50, 30, density=0.4, random_state=np.random.RandomState(3), format="csr")
    A.data -= 0.3
    K = top_k_rows(A, 6).toarray()
    D = A.toarray()
    for i in range(0, 50, 7):  # a few rows against the dense sort
        nz = np.flatnonzero(D[i])
        keep = nz[np.lexsort((nz, -D[i, nz]))][:6]
        np.testing.assert_array_equal(np.flatnonzero(K[i]), np.sort(keep))
        np.testing.assert_array_equal(K[i, keep], D[i, keep])


def test_border_vertices_are_the_expressive_ends_of_crossing_edges(ict_rigs):
    rig = ict_rigs["hard"]
    bv = border_vertices(rig.faces, rig.expressive)
    assert rig.expressive[bv].all() and len(bv) > 50
    e = mesh_edges(rig.faces)
    cross = rig.expressive[e[:, 0]] != rig.expressive[e[:, 1]]
    np.testing.assert_array_equal(np.union1d(e[cross][:, 0], e[cross][:, 1])[rig.expressive[np.union1d(e[cross][:, 0], e[cross][:, 1])]], bv)


# found by a mutation review: the suite missed a change here
def test_smoothstep_profile():
    np.testing.assert_allclose(smoothstep_falloff(np.array([0.0, 2.5, 5, 7.5, 10, 12]), 10.0),
                               [1, 0.84375, 0.5, 0.15625, 0, 0], atol=1e-12)


# found by a mutation review: the suite missed a change here
def test_smoothing_keeps_a_row_whose_rescale_would_reach_two():
    infl = np.array([[1, 2, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0], [2, 1, 0, 0, 0, 0]], np.int32)
    w = np.array([[2, -1, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0], [2, -1, 0, 0, 0, 0]], np.float32)
    allowed = np.array([[1, 1, 1], [0, 1, 1], [1, 1, 1]], bool)  # vertex 1 may not use marker 0
    i2, w2 = smooth_weights(np.array([[0, 1, 2]]), infl, w, np.ones(3, bool), np.array([1, 0, 1], bool), 1,
                            allowed_markers=allowed)
    np.testing.assert_array_equal(w2[1], w[1])


def test_smoothing_does_not_mix_across_edges_that_edge_ok_refuses():
    """build_rig passes the lips and eyelids rule as ``edge_ok``: no averaging across such an edge."""
    # a strip of quads, top row 0..3, bottom row 4..7; vertices 0, 1, 4, 5 on marker 0, the rest on marker 1
    faces = np.array([[i, i + 1, i + 4] for i in range(3)] + [[i + 1, i + 5, i + 4] for i in range(3)])
    side = np.array([0, 0, 1, 1, 0, 0, 1, 1])
    infl = np.zeros((8, 6), np.int32)
    infl[:, 0] = side
    w = np.zeros((8, 6), np.float32)
    w[:, 0] = 1.0
    ex, fixed = np.ones(8, bool), np.zeros(8, bool)
    mixed_i, mixed_w = smooth_weights(faces, infl, w, ex, fixed, 3)
    assert (mixed_w[:, 1] > 0).all()  # without the rule every row takes some of the other side
    i2, w2 = smooth_weights(faces, infl, w, ex, fixed, 3, edge_ok=lambda i, j: side[i] == side[j])
    np.testing.assert_array_equal(i2[:, 0], side)
    np.testing.assert_array_equal(w2, w)


def test_a_falloff_wider_than_any_head_is_refused_by_the_rig_options():
    """--falloff 1e300 (or 1e30, 1e6) built a rig whose every static vertex moved with the face's
    border at nearly full weight; build_rig's options take at most MAX_FALLOFF_MM, while
    falloff_band itself takes any width (a default one on a mesh of any size)."""
    assert check_rig_options({"falloff": MAX_FALLOFF_MM})["falloff"] == MAX_FALLOFF_MM
    for bad in (1e300, 1e30, MAX_FALLOFF_MM * 1.001):
        with pytest.raises(RigError, match=r"falloff must be at most 1500 mm"):
            check_rig_options({"falloff": bad})
    assert check_falloff_width(1e6, maximum=float("inf")) == 1e6
