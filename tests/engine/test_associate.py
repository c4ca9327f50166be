"""Vertex association (METHOD.md §6): geometric pyramids, graph cuts, and the two combined."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from _rigsurfaces import ICT_GROUPS, cylinder, grid, ict_markers, ict_mesh, sphere
from mimika.engine import MarkerLayout
from mimika.engine.associate import Association, associate
from mimika.engine.marker_mesh import MarkerMesh
from mimika.engine.meshgraph import edge_graph, nearest_vertices, point_triangle_closest, shortest_paths
from mimika.engine.triangulate import triangulate_markers
from mimika.errors import RigError


def _labels(m):
    return tuple(f"M{i:02d}" for i in range(m))


def _in_triangles_2d(p, corners, tol=1e-9):
    """(k, T) bool: 2-D point-in-triangle of points (k, 2) in triangles (T, 3, 2), by edge signs."""
    out = np.ones((len(p), len(corners)), dtype=bool)
    for i in range(3):
        a, b = corners[:, i], corners[:, (i + 1) % 3]
        cross = (b[:, 0] - a[:, 0]) * (p[:, None, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (p[:, None, 0] - a[:, 0])
        out &= cross >= -tol
    return out


def _dist_to_segments(p, a, b):
    """(k,) distance of points (k, 2) to the nearest of segments a (s, 2) -> b (s, 2)."""
    ab = b - a
    t = np.clip(np.einsum("ksd,sd->ks", p[:, None] - a, ab) / np.sum(ab * ab, axis=1), 0, 1)
    q = a + t[..., None] * ab
    return np.linalg.norm(p[:, None] - q, axis=2).min(axis=1)


def _plane_setup(rng, n_markers=16, n=61, half=60.0):
    v, f = grid(n=n, half=half)
    g = np.linspace(-36, 36, 4)
    X, Y = np.meshgrid(g, g)
    p = np.stack([X.ravel(), Y.ravel()], axis=1)[:n_markers] + rng.uniform(-5, 5, (n_markers, 2))
    pos = np.c_[p, np.zeros(len(p))]
    mv = nearest_vertices(v, pos)
    pos = v[mv]  # markers on vertices, as the rig builder puts them
    mm = MarkerMesh(pos, triangulate_markers(pos, _labels(len(pos))))
    return v, f, mm, mv


@pytest.fixture
def plane(rng):
    return _plane_setup(rng)


# --------------------------------------------------------------------------- geometric


def test_geometric_on_a_flat_grid_matches_point_in_triangle(plane):
    v, f, mm, mv = plane
    a = associate(v, f, mm, mv, method="geometric")
    assert isinstance(a, Association) and a.owner.dtype == np.int32 and a.owner.shape == (len(v),)
    assert a.path_vertices is None and a.n_static == 0 and (a.owner >= 0).all()
    inside = _in_triangles_2d(v[:, :2], mm.corners[:, :, :2])  # (n, T)
    hull = inside.any(axis=1)
    # every vertex inside the marker mesh is owned by a triangle that contains it
    assert inside[np.arange(len(v)), a.owner][hull].all()
    # on a flat mesh pyramids do not overlap (except on the shared planes themselves)
    on_edge = (inside.sum(axis=1) > 1)
    assert a.n_multi == int((a.n_pyramids > 1).sum()) and a.n_multi <= on_edge.sum()
    # the others are in no pyramid and go to the nearest triangle (brute force)
    out = np.nonzero(a.n_pyramids == 0)[0]
    assert a.n_none == len(out) and len(out) > 0
    T = mm.n_triangles
    _, d = point_triangle_closest(np.repeat(v[out], T, axis=0), np.tile(mm.corners, (len(out), 1, 1)))
    d = d.reshape(len(out), T)
    np.testing.assert_allclose(d[np.arange(len(out)), a.owner[out]], d.min(axis=1), atol=1e-9)


@given(seed=st.integers(0, 2**32 - 1), m=st.integers(6, 20))
def test_geometric_owner_contains_the_vertex_for_random_markers(seed, m):
    rng = np.random.default_rng(seed)
    v, f = grid(n=31, half=50.0)
    pos = np.c_[rng.uniform(-40, 40, (m, 2)), np.zeros(m)]
    try:
        tris = triangulate_markers(pos, _labels(m), max_edge_factor=4.0, min_angle_deg=8.0)
    except RigError:
        return
    mm = MarkerMesh(pos, tris)
    a = associate(v, f, mm, nearest_vertices(v, pos), method="geometric")
    inside = _in_triangles_2d(v[:, :2], mm.corners[:, :, :2], tol=1e-7)
    hull = inside.any(axis=1)
    assert inside[np.arange(len(v)), a.owner][hull].all()
    assert ((a.owner >= 0) & (a.owner < mm.n_triangles)).all()


def test_geometric_far_side_of_a_cylinder_goes_to_the_nearest_pyramid():
    # markers round the front of a cylinder; the pyramids also reach the back
    v, f = cylinder(radius=60.0, height=120.0)
    th = np.radians(np.linspace(-80, 80, 9))
    T, Y = np.meshgrid(th, np.linspace(-40, 40, 5))
    pos = np.stack([60 * np.sin(T).ravel(), Y.ravel(), 60 * np.cos(T).ravel()], axis=1)
    mv = nearest_vertices(v, pos)
    pos = v[mv]
    mm = MarkerMesh(pos, triangulate_markers(pos, _labels(len(pos)), projection="cylindrical"))
    a = associate(v, f, mm, mv, method="geometric")
    assert a.n_multi > 0  # vertices in several pyramids exist
    multi = np.nonzero(a.n_pyramids > 1)[0]
    # each is given the nearest triangle among those whose pyramid holds it
    T_ = mm.n_triangles
    sd = np.stack([mm.signed_plane_distances(v[multi], np.full(len(multi), t)).min(axis=1) for t in range(T_)], axis=1)
    holds = sd >= -1e-6
    _, d = point_triangle_closest(np.repeat(v[multi], T_, axis=0), np.tile(mm.corners, (len(multi), 1, 1)))
    d = np.where(holds, d.reshape(len(multi), T_), np.inf)
    np.testing.assert_allclose(d[np.arange(len(multi)), a.owner[multi]], d.min(axis=1), atol=1e-9)
    # front vertices within the marker patch keep the triangle of their angular cell
    ang = np.arctan2(v[:, 0], v[:, 2])
    uv = np.stack([ang, v[:, 1] / 60.0], axis=1)
    cuv = np.stack([np.arctan2(mm.corners[..., 0], mm.corners[..., 2]), mm.corners[..., 1] / 60.0], axis=-1)
    inside = _in_triangles_2d(uv, cuv, tol=1e-9) & (v[:, 2] > 0)[:, None]
    sel = inside.any(axis=1) & (a.n_pyramids == 1)
    assert sel.sum() > 500
    assert inside[np.arange(len(v)), a.owner][sel].mean() > 0.97


# --------------------------------------------------------------------------- graph


def _graph_checks(v, mm, a, spacing):
    """Outside the marker hull by more than 2 spacings: static; inside, away from the marker
    edges by more than 2 spacings: owned by the triangle that contains the vertex (2-D)."""
    c2 = mm.corners[:, :, :2]
    inside = _in_triangles_2d(v[:, :2], c2)
    seg_a, seg_b = mm.positions[mm.edges[:, 0], :2], mm.positions[mm.edges[:, 1], :2]
    d_edge = _dist_to_segments(v[:, :2], seg_a, seg_b)
    far = d_edge > 2 * spacing
    out = ~inside.any(axis=1) & far
    assert a.static[out].all()
    inn = inside.any(axis=1) & far
    assert inn.sum() > 0
    assert inside[np.arange(len(v)), np.maximum(a.owner, 0)][inn].all() and (a.owner[inn] >= 0).all()


@pytest.mark.parametrize("alternate", [False, True])
def test_graph_on_a_flat_grid_cuts_outside_and_owns_inside(rng, alternate):
    v, f = grid(n=61, half=60.0, alternate=alternate)
    _, _, mm, mv = _plane_setup(rng)
    a = associate(v, f, mm, mv, method="graph")
    assert a.graph_owner is not None and a.path_vertices is not None and a.n_pyramids is None
    _graph_checks(v, mm, a, spacing=2.0)
    # the paths run along the marker edges: every path vertex is near one
    seg_a, seg_b = mm.positions[mm.edges[:, 0], :2], mm.positions[mm.edges[:, 1], :2]
    assert _dist_to_segments(v[a.path_vertices, :2], seg_a, seg_b).max() < 4 * 2.0
    assert a.n_static == int(a.static.sum()) > 0


def test_combined_keeps_the_graph_static_set(plane):
    v, f, mm, mv = plane
    g = associate(v, f, mm, mv, method="graph")
    c = associate(v, f, mm, mv)
    assert c.method == "combined"
    np.testing.assert_array_equal(c.static, g.static)
    np.testing.assert_array_equal(c.graph_owner, g.owner)
    # inside, a vertex in exactly one pyramid takes the geometric answer
    geo = associate(v, f, mm, mv, method="geometric")
    one = ~c.static & (c.n_pyramids == 1)
    np.testing.assert_array_equal(c.owner[one], geo.owner[one])
    _graph_checks(v, mm, c, spacing=2.0)


def test_combined_takes_the_graph_answer_where_pyramids_overlap():
    # a sphere cap of markers: on the back of the sphere pyramids overlap; graph says static
    v, f = sphere(radius=80.0, subdivisions=4)
    th = np.radians(np.linspace(-50, 50, 6))
    T, P = np.meshgrid(th, th)
    d = np.stack([np.sin(T) * np.cos(P), np.sin(P), np.cos(T) * np.cos(P)], axis=-1).reshape(-1, 3)
    mv = nearest_vertices(v, 80.0 * d)
    pos = v[mv]
    mm = MarkerMesh(pos, triangulate_markers(pos, _labels(len(pos))))
    geo = associate(v, f, mm, mv, method="geometric")
    c = associate(v, f, mm, mv)
    back = v[:, 2] < -40
    assert c.static[back].all() and (geo.owner[back] >= 0).all()
    multi = ~c.static & (c.n_pyramids > 1)
    np.testing.assert_array_equal(c.owner[multi], c.graph_owner[multi])
    assert c.n_multi == int(multi.sum())
    # the cap's centre is owned by the triangles round it, never static
    front = v[:, 2] > 75
    assert (c.owner[front] >= 0).all()


def test_a_sliver_triangle_region_is_handled(rng):
    v, f = grid(n=61, half=60.0)
    # four markers; the triangle (0, 1, 3) is a sliver thinner than the mesh spacing
    pos = np.array([[-30.0, 0, 0], [30.0, 0, 0], [0, 30.0, 0], [0, 1.0, 0]])
    mv = nearest_vertices(v, pos)
    pos = v[mv]
    mm = MarkerMesh(pos, np.array([[0, 1, 3], [1, 2, 3], [2, 0, 3]]))
    for method in ("graph", "combined"):
        a = associate(v, f, mm, mv, method=method)
        assert ((a.owner >= -1) & (a.owner < 3)).all()
        _graph_checks(v, mm, a, spacing=2.0)


def test_marker_mesh_holes_are_not_static():
    # a ring of triangles round a hole in the marker mesh (an open mouth): the inside is face
    v, f = grid(n=81, half=80.0)
    ring_in = np.array([[-20, 0], [-8, 6], [8, 6], [20, 0], [8, -6], [-8, -6]], dtype=float)
    ring_out = ring_in * 2.2
    pos2 = np.concatenate([ring_in, ring_out])
    mv = nearest_vertices(v, np.c_[pos2, np.zeros(len(pos2))])
    pos = v[mv]
    k = len(ring_in)
    tris = []
    for i in range(k):
        j = (i + 1) % k
        tris += [(i, k + i, k + j), (i, k + j, j)]
    mm = MarkerMesh(pos, np.array(tris)[:, ::-1])
    a = associate(v, f, mm, mv, method="graph")
    hole = _in_triangles_2d(v[:, :2], np.array([[pos[0, :2], pos[1 + i, :2], pos[2 + i, :2]] for i in range(k - 2)]))
    hole = hole.any(axis=1)
    assert a.n_hole > 0
    # vertices in the hole, nearer than the reach to a triangle, are owned
    assert (a.owner[hole & (np.abs(v[:, 1]) < 3)] >= 0).all()


# --------------------------------------------------------------------------- helpers and errors


def test_shortest_paths_follow_the_chord_on_a_regular_grid():
    v, f = grid(n=41, half=40.0)
    G = edge_graph(v, f)
    s, t = nearest_vertices(v, np.array([[-30.0, -10, 0], [30.0, 14, 0]]))
    (plain,), (lp,) = shortest_paths(G, [[s, t]])
    (straight,), (ls,) = shortest_paths(G, [[s, t]], vertices=v, straightness=1.0)
    for p in (plain, straight):
        assert p[0] == s and p[-1] == t
        assert np.all(G[p[:-1], p[1:]].A1 > 0)  # consecutive vertices share a mesh edge
    a, b = v[s, :2], v[t, :2]
    dev = lambda p: _dist_to_segments(v[p, :2], a[None], b[None]).max()  # noqa: E731
    assert dev(straight) < 3.0 < dev(plain)
    assert ls <= 1.1 * lp


def test_point_triangle_closest_matches_dense_sampling(rng):
    tri = rng.normal(size=(30, 3, 3)) * 10
    p = rng.normal(size=(30, 3)) * 15
    q, d = point_triangle_closest(p, tri)
    w = rng.dirichlet(np.ones(3), size=20000)  # (s, 3) barycentric samples
    for i in range(len(p)):
        samples = w @ tri[i]
        dmin = np.linalg.norm(samples - p[i], axis=1).min()
        assert d[i] <= dmin + 1e-9
        assert d[i] >= dmin - 0.5  # the sampling is dense
    np.testing.assert_allclose(np.linalg.norm(q - p, axis=1), d)


def test_bad_input_is_refused(plane):
    v, f, mm, mv = plane
    with pytest.raises(RigError, match="method must be one of"):
        associate(v, f, mm, mv, method="pyramids")
    with pytest.raises(RigError, match=r"marker_vertices must be \(16,\)"):
        associate(v, f, mm, mv[:-1])
    with pytest.raises(RigError, match="index the"):
        associate(v, f, mm, mv + len(v))
    with pytest.raises(RigError, match=r"\(n, 3\)"):
        associate(v[:, :2], f, mm, mv)
    # a marker edge across two pieces of mesh
    v2 = np.vstack([v, v + [500.0, 0, 0]])
    f2 = np.vstack([f, f + len(v)])
    mv2 = mv.copy()
    mv2[0] += len(v)
    with pytest.raises(RigError, match="different connected pieces"):
        associate(v2, f2, mm, mv2, method="graph")


def test_association_is_deterministic(plane):
    v, f, mm, mv = plane
    a, b = associate(v, f, mm, mv), associate(v, f, mm, mv)
    np.testing.assert_array_equal(a.owner, b.owner)
    assert (a.n_multi, a.n_none, a.n_static, a.n_hole) == (b.n_multi, b.n_none, b.n_static, b.n_hole)


# --------------------------------------------------------------------------- ICT face


@pytest.fixture(scope="module")
def ict_assoc():
    v, f, lm = ict_mesh()
    labels, mv = ict_markers(v, lm)
    layout = MarkerLayout(labels=labels, groups=ICT_GROUPS)
    pos = v[mv]
    tris = triangulate_markers(pos, labels, layout, mesh=(v, f))
    mm = MarkerMesh(pos, tris)
    return v, f, lm, labels, mm, mv, associate(v, f, mm, mv)


def _lip_vertices(v, lm, outer, inner, r=2.0, frac=0.7):
    """Face vertices within r mm of the segments from outer lip landmarks toward the inner ones."""
    out = []
    for o, i in zip(outer, inner):
        a = v[lm[o]]
        b = a + frac * (v[lm[i]] - a)
        tri = np.repeat(np.stack([a, b, b])[None], 9409, axis=0)
        _, d = point_triangle_closest(v[:9409], tri)
        out.append(np.nonzero(d < r)[0])
    return np.unique(np.concatenate(out))


def test_ict_lips_stay_apart(ict_assoc):
    v, f, lm, labels, mm, mv, a = ict_assoc
    up = _lip_vertices(v, lm, (50, 51, 52), (61, 62, 63))
    lo = _lip_vertices(v, lm, (58, 57, 56), (67, 66, 65))
    assert len(up) >= 20 and len(lo) >= 10 and not np.intersect1d(up, lo).size
    lab = np.array(labels)
    has_lower = np.isin(lab, ICT_GROUPS["lower_lip"])[mm.triangles].any(axis=1)
    has_upper = np.isin(lab, ICT_GROUPS["upper_lip"])[mm.triangles].any(axis=1)
    for owner in (a.owner, a.graph_owner):
        assert (owner[up] >= 0).all() and (owner[lo] >= 0).all()  # lips are expressive
        assert not has_lower[owner[up]].any()
        assert not has_upper[owner[lo]].any()


def test_ict_static_and_owned_regions(ict_assoc):
    v, f, lm, labels, mm, mv, a = ict_assoc
    n = len(v)
    assert a.owner.shape == (n,) and a.n_static == int(a.static.sum())
    # eyeballs, teeth and the back of the head are static; markers' own vertices are owned
    assert a.static[21451:24591].all()  # eyeballs
    assert a.static[17039:21451].all()  # teeth
    assert a.static[(v[:, 2] < -20)].all()
    assert (a.owner[mv] >= 0).all()
    # the face inside the marker mesh (front view) is owned
    tree = cKDTree(mm.positions[:, :2])
    face = np.arange(9409)
    front = face[v[face, 2] > 60]
    inside = _in_triangles_2d(v[front, :2], mm.corners[:, :, :2]).any(axis=1)
    far_from_markers = tree.query(v[front, :2])[0] > 5
    sel = front[inside & far_from_markers]
    assert len(sel) > 2000
    assert (a.owner[sel] >= 0).mean() > 0.99
    assert a.n_multi + a.n_none + a.n_hole + int((a.n_pyramids == 1).sum()) >= n - a.n_static


# found by a mutation review: the suite missed a change here
def test_graph_path_vertices_go_to_the_nearest_triangle_of_their_marker_edges(plane):
    """docs/rig-topology.md: a path vertex goes to the nearest (point-triangle distance) of the
    triangles bounding its marker edge(s), ties to the lower triangle index. The paths are
    recomputed here with the documented helper and STRAIGHTNESS."""
    from mimika.engine.associate import STRAIGHTNESS

    v, f, mm, mv = plane
    a = associate(v, f, mm, mv, method="graph")
    paths, _ = shortest_paths(edge_graph(v, f), mv[mm.edges], vertices=v, straightness=STRAIGHTNESS)
    cand = {}  # path vertex -> triangles bounding one of its marker edges
    for e, p in enumerate(paths):  # ~50 marker edges
        for t in mm.edge_triangles[e]:
            if t >= 0:
                for x in p.tolist():
                    cand.setdefault(x, set()).add(int(t))
    pv = np.array(sorted(cand))
    np.testing.assert_array_equal(pv, np.flatnonzero(a.path_vertices))
    decided = lowest_is_not_nearest = 0
    for x in pv.tolist():  # a few hundred path vertices
        ts = np.array(sorted(cand[x]))
        _, d = point_triangle_closest(np.repeat(v[x][None], len(ts), axis=0), mm.corners[ts])
        want = ts[np.lexsort((ts, d))[0]]
        assert a.owner[x] == want, (x, ts, d)
        decided += 1
        lowest_is_not_nearest += bool(want != ts[0])
    assert decided > 100 and lowest_is_not_nearest > 10  # the rule decides something here


# found by a mutation review: the suite missed a change here
def test_combined_takes_the_graph_answer_in_several_pyramids_under_dents():
    """METHOD.md §6 (combined): where the geometric method finds several pyramids, the graph
    method's answer is taken, not the nearest of those pyramids. On a curved sheet with bumps and
    dents (up to 25 mm under the marker mesh, as at the nostrils) the two answers differ at some
    dent vertices; on the ICT face and the sphere cap they happen to agree everywhere."""
    from _rigdata import curved_grid, jittered_markers

    rng = np.random.default_rng(4)
    v, f = curved_grid(60, 60, amp=50.0, bend=0.004)
    for _ in range(6):  # six Gaussian bumps and dents
        c, h, r = rng.uniform(10, 90, 2), rng.uniform(-25, 25), rng.uniform(3, 8)
        v[:, 2] += h * np.exp(-((v[:, :2] - c) ** 2).sum(axis=1) / (2 * r * r))
    mv = jittered_markers(v, 5, 100.0, 4.0, rng)
    mm = MarkerMesh(v[mv], triangulate_markers(v[mv], _labels(len(mv)), min_angle_deg=5))
    c = associate(v, f, mm, mv)
    geo = associate(v, f, mm, mv, method="geometric")
    multi = ~c.static & (c.n_pyramids > 1)
    assert c.n_hole == 0 and c.n_multi == int(multi.sum())
    assert (geo.owner[multi] != c.graph_owner[multi]).sum() >= 5  # the two methods disagree there
    np.testing.assert_array_equal(c.owner[multi], c.graph_owner[multi])
