"""Surface queries and Eq. 2 marker placement (METHOD.md §4)."""

import numpy as np
import trimesh
from hypothesis import given, strategies as st
from numpy.testing import assert_allclose

from mimika.engine.meshgraph import point_triangle_closest
from mimika.engine.placement import place_markers
from mimika.engine.surface import closest_points, intersect_lines
from mimika.io import read_mesh

SPHERE = trimesh.creation.icosphere(3, radius=50.0)


@given(st.integers(0, 2**31 - 1), st.integers(4, 40), st.integers(1, 30))
def test_closest_points_match_brute_force(seed, n_faces, n_points):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(3 * n_faces, 3)) * 20
    f = np.arange(3 * n_faces).reshape(-1, 3)
    q = rng.normal(size=(n_points, 3)) * 30
    p, face, bary, d = closest_points(v, f, q, k=2)
    tri = v[f]
    _, dd = point_triangle_closest(np.repeat(q, len(f), 0), np.tile(tri, (len(q), 1, 1)))
    assert_allclose(d, dd.reshape(len(q), -1).min(1), atol=1e-9)
    assert_allclose(np.einsum("qj,qjk->qk", bary, tri[face]), p, atol=1e-7)
    assert_allclose(np.linalg.norm(p - q, axis=1), d, atol=1e-9)
    assert_allclose(bary.sum(1), 1.0)


def _brute_closest(v, f, q, chunk=20):
    """Closest face (least distance, then lowest index) and distance over every face, in chunks of points."""
    tri = v[f]
    faces, dists = [], []
    for s in range(0, len(q), chunk):
        qq = q[s:s + chunk]
        _, d = point_triangle_closest(np.repeat(qq, len(f), 0), np.tile(tri, (len(qq), 1, 1)))
        d = d.reshape(len(qq), len(f))
        faces.append(np.lexsort((np.broadcast_to(np.arange(len(f)), d.shape), d), axis=1)[:, 0])
        dists.append(d.min(axis=1))
    return np.concatenate(faces), np.concatenate(dists)


@given(st.integers(0, 2**31 - 1), st.integers(1, 60), st.integers(1, 25), st.integers(1, 9))
def test_closest_points_uneven_triangles_match_brute_force(seed, n_faces, n_points, k):
    # triangle sizes over five decades, slivers, huge faces and duplicated faces (exact ties)
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(n_faces, 1, 3)) * 20
    size = 10.0 ** rng.uniform(-3, 2, (n_faces, 1, 1))
    tri = c + rng.normal(size=(n_faces, 3, 3)) * size
    sliver = rng.random(n_faces) < 0.3  # third corner on the first edge, or nearly
    t = rng.uniform(0, 1, (int(sliver.sum()), 1))
    tri[sliver, 2] = tri[sliver, 0] + t * (tri[sliver, 1] - tri[sliver, 0]) + rng.normal(size=(len(t), 3)) * 1e-6
    huge = rng.random(n_faces) < 0.1
    tri[huge] = c[huge] + rng.normal(size=(int(huge.sum()), 3, 3)) * 300
    v = tri.reshape(-1, 3)
    f = np.arange(3 * n_faces).reshape(-1, 3)
    f = np.concatenate([f, f[rng.random(n_faces) < 0.2]])  # repeated faces tie exactly
    q = np.concatenate([rng.normal(size=(n_points, 3)) * 30, v[rng.integers(0, len(v), 3)]])
    p, face, bary, d = closest_points(v, f, q, k=k)
    bf, bd = _brute_closest(v, f, q)
    np.testing.assert_array_equal(face, bf)  # same face, ties to the lower index
    assert_allclose(d, bd, rtol=0, atol=0)
    assert_allclose(np.linalg.norm(p - q, axis=1), d, rtol=1e-12, atol=1e-9)
    assert_allclose(bary.sum(1), 1.0)


def test_closest_points_on_the_scan_match_brute_force(head_path):
    # the scan's faces range from under 1 mm to 28.6 mm in radius
    mesh = read_mesh(head_path)
    v, f = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
    rng = np.random.default_rng(7)
    q = v[rng.choice(len(v), 50, replace=False)] + rng.normal(0, 3, (50, 3))
    q[:5] = v[rng.choice(len(v), 5, replace=False)]  # on a vertex: several faces tie at distance 0
    q[5:10] += rng.normal(0, 40, (5, 3))  # well off the surface
    p, face, bary, d = closest_points(v, f, q)
    bf, bd = _brute_closest(v, f, q)
    np.testing.assert_array_equal(face, bf)
    assert_allclose(d, bd, rtol=0, atol=0)
    assert_allclose(np.einsum("qj,qjk->qk", bary, v[f[face]]), p, atol=1e-7)


def test_intersect_lines_hits_sphere(rng):
    d = rng.normal(size=(50, 3))
    p, face, bary, t, hit = intersect_lines(SPHERE.vertices, SPHERE.faces, np.zeros((50, 3)), d)
    assert hit.all()
    # the icosphere's faces are inside the true sphere by at most the sagitta
    r = np.linalg.norm(p, axis=1)
    assert (r <= 50 + 1e-9).all() and (r > 48.5).all()
    assert_allclose(np.abs(t), r)
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    assert_allclose(p / r[:, None], np.sign(t)[:, None] * u, atol=1e-9)
    assert_allclose(np.einsum("qj,qjk->qk", bary, SPHERE.vertices[SPHERE.faces[face]]), p, atol=1e-9)


def test_intersect_lines_miss_and_max_distance():
    o = np.array([[0, 0, 100.0], [200, 0, 0]])
    d = np.array([[0, 0, -1.0], [0, 0, 1]])
    p, face, _, t, hit = intersect_lines(SPHERE.vertices, SPHERE.faces, o, d, max_distance=40)
    assert not hit.any() and (face == -1).all() and np.isnan(p).all() and np.isnan(t).all()
    p, _, _, t, hit = intersect_lines(SPHERE.vertices, SPHERE.faces, o, d, max_distance=60)
    assert hit.tolist() == [True, False]
    assert_allclose(p[0], [0, 0, 50.0], atol=1e-9)


def test_place_markers_nearest_hit_and_fallback():
    # inside the sphere near its top: the line along Z hits top (near) and bottom (far)
    pred = np.array([[0, 0, 40.0], [0, 0, -45.0], [80.0, 0, 0]])
    normals = np.array([[0, 0, 1.0], [0, 0, 1], [0, 1.0, 0]])  # the third line misses the sphere
    pl = place_markers(SPHERE.vertices, SPHERE.faces, pred, normals, tolerance=20)
    top, *_ = intersect_lines(SPHERE.vertices, SPHERE.faces, np.array([[0, 0, 60.0]]), np.array([[0, 0, -1.0]]))
    assert_allclose(pl.points[0], top[0], atol=1e-9)
    assert_allclose(pl.points[1], -top[0], atol=1e-9)  # the icosphere is point-symmetric
    assert pl.fallback.tolist() == [False, False, True]
    cp, *_ = closest_points(SPHERE.vertices, SPHERE.faces, pred[2:])
    assert_allclose(pl.points[2], cp[0])
    near = np.argmin(np.linalg.norm(SPHERE.vertices[None] - pl.points[:, None], axis=2), axis=1)
    assert pl.vertices.tolist() == near.tolist()
    assert_allclose(pl.distance, np.linalg.norm(pl.points - pred, axis=1))


def test_place_markers_tolerance_forces_fallback():
    pred = np.array([[0, 0, 30.0]])
    pl = place_markers(SPHERE.vertices, SPHERE.faces, pred, np.array([[1.0, 0, 0]]), tolerance=5.0)
    assert pl.fallback.tolist() == [True]
    cp, *_ = closest_points(SPHERE.vertices, SPHERE.faces, pred)
    assert_allclose(pl.points, cp)
    assert 19 < pl.distance[0] < 20.01


def test_relative_tolerance_projects_far_predictions_but_refuses_another_sheet():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=50.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    d = np.array([[0.0, 0.0, 1.0]])
    far = d * 58.0  # 8 mm off the surface, along its normal
    strict = place_markers(v, f, far, d, tolerance=1.0)
    assert strict.fallback.all()
    loose = place_markers(v, f, far, d, tolerance=1.0, relative=1.5)
    assert not loose.fallback.any()
    assert_allclose(np.linalg.norm(loose.points, axis=1), 50.0, atol=0.1)
    # two sheets 7 mm apart; a point 0.5 mm above sheet A whose line is nearly parallel to A:
    # its hits (A at 3.4 mm, B at 47 mm) are far beyond 1.5x its 0.5 mm surface distance, so
    # the closest point is taken, not a point across the gap
    a = trimesh.creation.box(extents=(200, 200, 1.0))
    b = a.copy()
    b.apply_translation([0, 0, 8.0])
    both = trimesh.util.concatenate([a, b])
    p = np.array([[0.0, 0.0, 1.0]])
    n = np.array([[1.0, 0.0, 0.15]])
    res = place_markers(np.asarray(both.vertices), np.asarray(both.faces), p, n, tolerance=0.1, relative=1.5)
    assert res.fallback.all()
    assert_allclose(res.points, [[0.0, 0.0, 0.5]], atol=1e-9)
    wide = place_markers(np.asarray(both.vertices), np.asarray(both.faces), p, n, tolerance=60.0)
    assert not wide.fallback.any() and abs(wide.points[0, 2] - 0.5) < 1e-9  # the nearest hit, on A
