"""Marker triangulation (METHOD.md §5): automatic Delaunay with the paper's rules, by hand, validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay

from _rigsurfaces import ICT_GROUPS, cylinder, grid, ict_markers, ict_mesh
from mimika.engine import MarkerLayout
from mimika.engine.marker_mesh import MarkerMesh
from mimika.engine.surface import vertex_normals
from mimika.engine.triangulate import explain_triangulation, triangles_from_layout, triangulate_markers, validate_triangulation
from mimika.errors import TriangulationError


def _labels(m: int) -> tuple[str, ...]:
    return tuple(f"M{i:02d}" for i in range(m))


def _normals(pos, tris):
    c = pos[tris]
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _min_angles(pos, tris):
    c = pos[tris]
    out = []
    for i in range(3):
        u, w = c[:, (i + 1) % 3] - c[:, i], c[:, (i + 2) % 3] - c[:, i]
        cos = np.sum(u * w, axis=1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return np.min(out, axis=0)


def _one_patch(tris) -> bool:
    """Edge-connected (independent of the implementation: a union over shared sorted edges)."""
    T = len(tris)
    e = np.sort(np.stack([tris, np.roll(tris, -1, axis=1)], axis=-1).reshape(-1, 2), axis=1)
    _, inv = np.unique(e, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    owner = np.repeat(np.arange(T), 3)
    # triangles x edges incidence, then triangle adjacency
    inc = coo_matrix((np.ones(len(inv)), (owner, inv))).tocsr()
    n, _ = connected_components(inc @ inc.T, directed=False)
    return n == 1


def _check_topology(pos, tris, outward):
    """Manifold (MarkerMesh accepts it: edges <= 2, consistent orientation), outward, one patch."""
    mm = MarkerMesh(pos, tris)
    assert mm.edges.shape[0] > 0
    assert (np.sum(_normals(pos, tris) * outward, axis=1) > 0).all()
    assert _one_patch(tris)
    # no bow-tie: the triangles round every marker form one fan
    for k in np.unique(tris):
        sub = tris[(tris == k).any(axis=1)]
        assert _one_patch(sub), f"marker {k} is a bow-tie"


def _jittered(rng, n_side=6, spacing=20.0, jitter=0.25):
    g = (np.arange(n_side) - (n_side - 1) / 2) * spacing
    X, Y = np.meshgrid(g, g)
    p = np.stack([X.ravel(), Y.ravel()], axis=1) + rng.uniform(-jitter, jitter, (n_side * n_side, 2)) * spacing
    return np.c_[p, np.zeros(len(p))]


# --------------------------------------------------------------------------- automatic


def test_plane_markers_give_an_outward_manifold_patch(rng):
    pos = _jittered(rng)
    tris = triangulate_markers(pos, _labels(len(pos)))
    assert tris.dtype == np.int32 and tris.shape[1] == 3
    _check_topology(pos, tris, np.array([0.0, 0.0, 1.0]))
    assert (_min_angles(pos, tris) >= 12.0 - 1e-9).all()
    # each kept triangle is a Delaunay triangle of the markers
    dl = {tuple(sorted(t)) for t in Delaunay(pos[:, :2]).simplices}
    assert {tuple(sorted(t)) for t in tris.tolist()} <= dl


def test_triangulation_is_deterministic(rng):
    pos = _jittered(rng)
    a = triangulate_markers(pos, _labels(len(pos)))
    b = triangulate_markers(pos.copy(), _labels(len(pos)))
    np.testing.assert_array_equal(a, b)


def test_long_edges_are_dropped_and_reported(rng):
    pos = _jittered(rng, jitter=0.05)
    far = np.vstack([pos, [[400.0, 0.0, 0.0]]])  # one marker far off to the side
    rep = explain_triangulation(far, _labels(len(far)))
    assert len(far) - 1 not in rep.triangles
    assert rep.unused == (_labels(len(far))[-1],)
    assert rep.counts()["long_edge"] >= 1
    with_far = [why for lab, why in rep.dropped if _labels(len(far))[-1] in lab]
    assert with_far and set(with_far) <= {"long_edge", "sliver"}


@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(8, 40),
    max_edge_factor=st.floats(1.5, 4.0),
    min_angle=st.floats(5.0, 25.0),
)
def test_random_plane_markers_obey_every_rule(seed, m, max_edge_factor, min_angle):
    rng = np.random.default_rng(seed)
    pos = np.c_[rng.uniform(-50, 50, (m, 2)), np.zeros(m)]
    labels = _labels(m)
    # two separated groups (an upper and a lower lip) and two more (eyelids)
    roles = rng.integers(0, 5, m)
    groups = {g: tuple(labels[i] for i in np.nonzero(roles == k)[0]) for k, g in enumerate(["upper_lip", "lower_lip", "upper_eyelid_L", "lower_eyelid_L"])}
    layout = MarkerLayout(labels=labels, groups=groups)
    try:
        tris = triangulate_markers(pos, labels, layout, max_edge_factor=max_edge_factor, min_angle_deg=min_angle)
    except TriangulationError as exc:
        assert "broke a rule" in str(exc)
        return
    _check_topology(pos, tris, np.array([0.0, 0.0, 1.0]))
    # no triangle joins separated groups
    for ga, gb in layout.separations:
        ia = np.isin(np.array(labels), groups.get(ga, ()))
        ib = np.isin(np.array(labels), groups.get(gb, ()))
        assert not (ia[tris].any(axis=1) & ib[tris].any(axis=1)).any()
    # the angle and edge rules, measured independently
    assert (_min_angles(pos, tris) >= min_angle - 1e-9).all()
    dl = Delaunay(pos[:, :2]).simplices
    e = np.unique(np.sort(np.stack([dl, np.roll(dl, -1, axis=1)], axis=-1).reshape(-1, 2), axis=1), axis=0)
    spacing = np.median(np.linalg.norm(pos[e[:, 0]] - pos[e[:, 1]], axis=1))
    c = pos[tris]
    assert (np.linalg.norm(c - np.roll(c, -1, axis=1), axis=2) <= max_edge_factor * spacing + 1e-9).all()
    # every kept triangle is one of Delaunay's
    assert {tuple(sorted(t)) for t in tris.tolist()} <= {tuple(sorted(t)) for t in dl.tolist()}


def test_cylindrical_projection_orients_a_wrapping_set_outward(rng):
    # markers on a cylinder of radius 80 mm about +Y, from -100 to +100 degrees round the face
    th = np.radians(np.linspace(-100, 100, 11))
    y = np.linspace(-60, 60, 7)
    T, Y = np.meshgrid(th, y)
    T = T + rng.uniform(-0.03, 0.03, T.shape)
    pos = np.stack([80 * np.sin(T).ravel(), Y.ravel(), 80 * np.cos(T).ravel()], axis=1)
    tris = triangulate_markers(pos, _labels(len(pos)), projection="cylindrical")
    radial = pos[tris].mean(axis=1) * np.array([1.0, 0.0, 1.0])
    _check_topology(pos, tris, radial)
    # the wide set is covered: the markers at both sides (|angle| > 90 deg) are used
    used = np.unique(tris)
    assert (np.abs(T.ravel()[used]) > np.radians(90)).sum() >= 8
    # the planar projection folds the sides over: some triangles face into the cylinder
    planar = triangulate_markers(pos, _labels(len(pos)))
    rad = pos[planar].mean(axis=1) * np.array([1.0, 0.0, 1.0])
    assert (np.sum(_normals(pos, planar) * rad, axis=1) < 0).sum() >= 5
    # given the surface, those are dropped as backfacing
    v, f = cylinder(radius=80.0, height=200.0)
    rep = explain_triangulation(pos, _labels(len(pos)), mesh=(v, f))
    assert rep.counts()["backfacing"] >= 5
    rad = pos[rep.triangles].mean(axis=1) * np.array([1.0, 0.0, 1.0])
    assert (np.sum(_normals(pos, rep.triangles) * rad, axis=1) > 0).all()


def test_facing_auto_follows_a_tilted_set(rng):
    pos = _jittered(rng)
    a = np.radians(35)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    tilted = pos @ R.T
    n_true = R @ np.array([0.0, 0.0, 1.0])
    tris = triangulate_markers(tilted, _labels(len(pos)), facing="auto")
    _check_topology(tilted, tris, n_true)
    # same triangles as the untilted set
    flat = triangulate_markers(pos, _labels(len(pos)))
    assert {tuple(sorted(t)) for t in tris.tolist()} == {tuple(sorted(t)) for t in flat.tolist()}


def test_facing_direction_is_respected(rng):
    pos = _jittered(rng)
    back = triangulate_markers(pos, _labels(len(pos)), facing=[0, 0, -1])
    assert (_normals(pos, back)[:, 2] < 0).all()


def test_a_hole_in_the_mesh_drops_the_triangles_across_it(rng):
    v, f = grid(n=81, half=80.0)
    # an open mouth: remove the faces in a slot |x| < 30, |y| < 4
    cen = v[f].mean(axis=1)
    slot = (np.abs(cen[:, 0]) < 30) & (np.abs(cen[:, 1]) < 4)
    f = f[~slot]
    xs = np.array([-24.0, -8.0, 8.0, 24.0])
    pos = np.concatenate([np.c_[xs, np.full(4, 10.0), np.zeros(4)], np.c_[xs + 0.5, np.full(4, -10.0), np.zeros(4)],
                          np.c_[xs, np.full(4, 28.0), np.zeros(4)], np.c_[xs + 0.5, np.full(4, -28.0), np.zeros(4)]])  # fmt: skip
    labels = _labels(len(pos))
    without = triangulate_markers(pos, labels)
    rep = explain_triangulation(pos, labels, mesh=(v, f))
    # without the mesh the rows are joined across the slot, with it they are not
    above, below = pos[:, 1] > 0, pos[:, 1] < 0
    joins = lambda t: (above[t].any(axis=1) & below[t].any(axis=1))  # noqa: E731
    assert joins(without).any()
    # the two sides stay apart; only one side is kept (one connected patch)
    assert not joins(rep.triangles).any()
    assert rep.counts()["detour"] + rep.counts()["surface_gap"] >= 1
    _check_topology(pos, rep.triangles, np.array([0.0, 0.0, 1.0]))


def test_separations_split_upper_and_lower_lip():
    # an upper row and a lower row of lip markers with the mouth corners in neither group
    up = np.array([[-20, 5, 0], [-7, 6, 0], [7, 6, 0], [20, 5, 0]], dtype=float)
    lo = up * np.array([1, -1, 1])
    corners = np.array([[-33, 0, 0], [33, 0, 0]], dtype=float)
    ring_up = np.array([[-30, 25, 0], [-10, 28, 0], [10, 28, 0], [30, 25, 0]], dtype=float)
    ring_lo = ring_up * np.array([1, -1, 1])
    pos = np.concatenate([up, lo, corners, ring_up, ring_lo])
    labels = ("UL0", "UL1", "UL2", "UL3", "LL0", "LL1", "LL2", "LL3", "Lend", "Rend", "N0", "N1", "N2", "N3", "C0", "C1", "C2", "C3")
    layout = MarkerLayout(labels=labels, groups={"upper_lip": labels[:4], "lower_lip": labels[4:8]})
    free = triangulate_markers(pos, labels)
    tris = triangulate_markers(pos, labels, layout, max_edge_factor=4.0, min_angle_deg=5.0)
    ul, ll = np.zeros(len(labels), bool), np.zeros(len(labels), bool)
    ul[:4], ll[4:8] = True, True
    assert (ul[free].any(axis=1) & ll[free].any(axis=1)).any()  # Delaunay alone joins the lips
    assert not (ul[tris].any(axis=1) & ll[tris].any(axis=1)).any()
    rep = explain_triangulation(pos, labels, layout, max_edge_factor=4.0, min_angle_deg=5.0)
    assert rep.counts()["separation"] >= 3


def test_bad_input_is_refused():
    with pytest.raises(TriangulationError, match="finite"):
        triangulate_markers(np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), ("a", "b", "c"))
    with pytest.raises(TriangulationError, match=r"\(4, 3\)"):
        triangulate_markers(np.zeros((3, 3)), ("a", "b", "c", "d"))
    with pytest.raises(TriangulationError, match="projection"):
        triangulate_markers(np.eye(3), ("a", "b", "c"), projection="spherical")
    with pytest.raises(TriangulationError, match="collinear"):
        triangulate_markers(np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]), ("a", "b", "c", "d"))


# --------------------------------------------------------------------------- by hand

SQUARE = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0], [5, 5, 1]], dtype=float)
SQ_LABELS = ("Mouth_Up", "Mouth_Lend", "Mouth_Down", "Mouth_Rend", "Chin")
FAN = [(0, 1, 4), (1, 2, 4), (2, 3, 4), (3, 0, 4)]  # counter-clockwise seen from +Z


def _layout(triangles, labels=SQ_LABELS):
    return MarkerLayout(labels=labels, triangles=tuple(tuple(labels[k] for k in t) for t in triangles))


def test_layout_triangles_are_validated_and_kept():
    tris = triangles_from_layout(_layout(FAN), SQ_LABELS, SQUARE)
    np.testing.assert_array_equal(tris, np.array(FAN))
    assert tris.dtype == np.int32
    # labels may come in another order than the layout's
    order = SQ_LABELS[::-1]
    again = triangles_from_layout(_layout(FAN), order, SQUARE[::-1])
    np.testing.assert_array_equal(np.array(order)[again], np.array(SQ_LABELS)[np.array(FAN)])


def test_a_globally_flipped_patch_is_turned_outward():
    flipped = [t[::-1] for t in FAN]
    tris = triangles_from_layout(_layout(flipped), SQ_LABELS, SQUARE)
    assert (_normals(SQUARE, tris)[:, 2] > 0).all()
    # without positions the orientation is only checked for consistency
    np.testing.assert_array_equal(triangles_from_layout(_layout(flipped), SQ_LABELS), np.array(flipped))


def test_inconsistent_orientation_names_the_markers():
    mixed = [FAN[0], FAN[1][::-1], FAN[2], FAN[3]]
    with pytest.raises(TriangulationError, match="not consistently oriented.*(Mouth_Lend–Chin|Chin–Mouth_Lend|Mouth_Down–Chin|Chin–Mouth_Down)"):
        triangles_from_layout(_layout(mixed), SQ_LABELS, SQUARE)


def test_an_edge_in_three_triangles_names_the_markers():
    labels = SQ_LABELS + ("Nose", "Jaw")
    pos = np.vstack([SQUARE, [[5, -5, 0], [5, -5, 5]]])
    tris = FAN + [(1, 0, 5), (0, 1, 6)]  # Mouth_Up-Mouth_Lend now in three triangles
    with pytest.raises(TriangulationError, match="Mouth_Up–Mouth_Lend is shared by 3 triangles: .*Nose"):
        triangles_from_layout(_layout(tris, labels), labels, pos)


def test_separate_patches_and_bow_ties_name_the_markers():
    labels = SQ_LABELS + ("A", "B", "C", "D")
    pos = np.vstack([SQUARE, [[30, 0, 0], [40, 0, 0], [35, 8, 0], [15, -8, 0]]])
    with pytest.raises(TriangulationError, match=r"one connected patch.*\['A', 'B', 'C'\]"):
        triangles_from_layout(_layout(FAN + [(5, 6, 7)], labels), labels, pos)
    # two fans round marker c, joined edge-to-edge only far round through marker o: a bow-tie
    bow = ("c", "r0", "r1", "r2", "r3", "r4", "r5", "o")
    tris = np.array([(0, 1, 2), (0, 2, 3), (3, 2, 7), (3, 7, 4), (4, 7, 5), (0, 4, 5), (0, 5, 6)])
    with pytest.raises(TriangulationError, match=r"marker c joins 2 separate fans of triangles \(\(c, r0, r1\), \(c, r1, r2\); \(c, r3, r4\)"):
        validate_triangulation(tris, bow)


def test_unknown_labels_and_bad_triangles_are_refused():
    with pytest.raises(TriangulationError, match=r"\['Chin'\] that are not among"):
        triangles_from_layout(_layout(FAN), SQ_LABELS[:4])
    with pytest.raises(TriangulationError, match="repeats a marker"):
        validate_triangulation(np.array([[0, 1, 1]]), SQ_LABELS)
    with pytest.raises(TriangulationError, match="listed 2 times"):
        validate_triangulation(np.array([[0, 1, 4], [1, 4, 0]]), SQ_LABELS)
    with pytest.raises(TriangulationError, match="zero area"):
        validate_triangulation(np.array([[0, 1, 2]]), SQ_LABELS, np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0]], float))
    with pytest.raises(TriangulationError, match="gives no triangles"):
        triangles_from_layout(MarkerLayout(labels=SQ_LABELS), SQ_LABELS)


# --------------------------------------------------------------------------- real data


@pytest.fixture(scope="module")
def ict():
    v, f, lm = ict_mesh()
    labels, mv = ict_markers(v, lm)
    layout = MarkerLayout(labels=labels, groups=ICT_GROUPS)
    return v, f, labels, mv, layout


@pytest.mark.parametrize("projection", ["planar", "cylindrical"])
def test_ict_face_triangulation(ict, projection):
    v, f, labels, mv, layout = ict
    pos = v[mv]
    rep = explain_triangulation(pos, labels, layout, mesh=(v, f), projection=projection)
    tris = rep.triangles
    # outward: along the mesh's vertex normals at the triangles' nearest vertices
    vn = vertex_normals(v, f)
    _check_topology(pos, tris, vn[mv[tris]].sum(axis=1))
    lab = np.array(labels)
    for ga, gb in layout.separations:
        ia, ib = np.isin(lab, ICT_GROUPS[ga]), np.isin(lab, ICT_GROUPS[gb])
        assert not (ia[tris].any(axis=1) & ib[tris].any(axis=1)).any()
    assert rep.counts()["separation"] >= 4
    assert len(tris) >= 55  # most of the 47 markers' Delaunay triangles survive
    assert len(rep.unused) <= 2


def test_cylinder_mesh_hole_rules_keep_a_smooth_surface(rng):
    # on a smooth cylinder nothing is dropped for gaps or detours
    v, f = cylinder()
    th = np.radians(np.linspace(-60, 60, 7))
    T, Y = np.meshgrid(th, np.linspace(-50, 50, 6))
    pos = np.stack([80 * np.sin(T).ravel(), Y.ravel(), 80 * np.cos(T).ravel()], axis=1)
    rep = explain_triangulation(pos, _labels(len(pos)), mesh=(v, f), projection="cylindrical")
    assert rep.counts()["surface_gap"] == 0 and rep.counts()["detour"] == 0


# found by a mutation review: the suite missed a change here
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("deg", [35.0, -35.0, 20.0])
def test_facing_auto_is_turned_toward_plus_z(seed, deg):
    """facing='auto' is the markers' smallest principal axis turned toward +Z, whatever sign the
    SVD gives it (it gives -Z for some of these sets), so the triangles face the front."""
    pos = _jittered(np.random.default_rng(seed))
    a = np.radians(deg)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    tilted = pos @ R.T
    tris = triangulate_markers(tilted, _labels(len(pos)), facing="auto")
    _check_topology(tilted, tris, R @ np.array([0.0, 0.0, 1.0]))


# found by a mutation review: the suite missed a change here
def test_a_bow_tie_keeps_its_largest_fan():
    """Two separations cut two triangles out of the six round the centre marker of a grid, so its
    triangles form two fans, one of one triangle and one of three: the bow-tie is resolved by
    dropping the smaller fan ('dangling'), not the larger."""
    g = np.arange(7) * 20.0
    X, Y = np.meshgrid(g, g)
    p = np.stack([X.ravel(), Y.ravel()], 1) + np.random.default_rng(1).uniform(-2, 2, (49, 2))
    pos, labels, o = np.c_[p, np.zeros(49)], _labels(49), 24
    fan = Delaunay(p).simplices
    fan = fan[(fan == o).any(axis=1)]
    ring = np.unique(fan[fan != o])
    ring = ring[np.argsort(np.arctan2(*(p[ring] - p[o]).T[::-1]))]  # round the centre
    assert len(fan) == 6
    a, b, c, d = (labels[k] for k in ring[:4])  # cut (o, a, b) and (o, c, d): b-c's triangle is alone
    layout = MarkerLayout(labels=labels, groups={"a": (a,), "b": (b,), "c": (c,), "d": (d,)}, separations=(("a", "b"), ("c", "d")))
    rep = explain_triangulation(pos, labels, layout)
    dangling = [set(t) for t, why in rep.dropped if why == "dangling"]
    assert dangling == [{labels[o], b, c}]
    kept = {frozenset(t) for t in rep.triangles.tolist()}
    assert sum(o in t for t in kept) == 3
