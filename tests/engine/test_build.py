"""build_rig on the real ICT neutral face (mm) and the scanned head: METHOD.md §8's properties,
stabilised rigid motion, the lips rule, static vertices, inputs, determinism, the file round trip."""

from __future__ import annotations

import json

import ezc3d
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from _rigdata import NARROW_FACE, ict_face, ict_markers
from mimika.engine import MarkerLayout, Rig, Take, apply_transforms, build_rig, deform, mesh_hash, stabilize
from mimika.engine.build import DEFAULT_FALLOFF_RATIO, DEFAULT_LAM_AFFINE, DEFAULT_LAM_FIT
from mimika.engine.marker_mesh import MarkerMesh
from mimika.engine.rigid import kabsch, umeyama
from mimika.engine.weights import bezier_points, fit_control_points, project_barycentric, weight_jumps
from mimika.errors import RigError
from mimika.io import read_layout, read_mesh


@pytest.fixture(scope="module")
def ict():
    mesh, names, deltas = ict_face()
    markers, ids, layout = ict_markers()
    return mesh, markers, ids, layout, build_rig(mesh, markers, layout), names, deltas


@pytest.fixture(scope="module")
def scan(samples):
    """The scanned head with the AnimFace markers of Jaw.c3d frame 1 placed on it by a
    similarity fitted on the fiducial markers (landmarks.json)."""
    mesh = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    c = ezc3d.c3d(str(samples / "animface" / "Jaw.c3d"))
    labels = [s.strip() for s in c["parameters"]["POINT"]["LABELS"]["value"]]
    pts = c["data"]["points"][:3, :, 0].T  # (m, 3) frame 1, mm
    lm = json.loads((samples / "lee-perry-smith-head" / "landmarks.json").read_text())["points"]
    fid = [(lab, f) for lab, f in layout.fiducials.items() if lab in labels and f in lm]
    S = umeyama(np.array([pts[labels.index(lab)] for lab, _ in fid]), np.array([lm[f] for _, f in fid]))
    placed = apply_transforms(pts, S)
    markers = {lab: placed[i] for i, lab in enumerate(labels) if lab in layout.labels}
    return mesh, markers, layout, build_rig(mesh, markers, layout)


def _rigs(ict, scan):
    return {"ict": ict[4], "scan": scan[3]}


@pytest.mark.parametrize("which", ["ict", "scan"])
def test_partition_of_unity_interpolation_and_static(ict, scan, which):
    rig = _rigs(ict, scan)[which]
    ex = rig.expressive
    assert ex.sum() > 1000 and rig.band.sum() > 100
    sums = rig.weights.astype(np.float64).sum(1)
    np.testing.assert_allclose(sums[ex], 1.0, atol=1e-6)
    assert not rig.weights[rig.static].any()
    # partition of unity with the head, on every vertex; band rows strictly between
    np.testing.assert_allclose(sums + rig.head_weight, 1.0, atol=1e-6)
    assert (sums[rig.band] > 0).all() and (sums[rig.band] < 1).all()
    np.testing.assert_array_equal(rig.head_weight[ex], 0.0)
    np.testing.assert_array_equal(rig.head_weight[rig.static], 1.0)
    # a mesh vertex at a marker position has weight 1 on that marker
    dist = np.linalg.norm(rig.vertices[None] - rig.rest_markers[:, None], axis=2)
    vid = np.argmin(dist, axis=1)
    at = (dist[np.arange(rig.n_markers), vid] < 1e-9) & np.isin(np.arange(rig.n_markers), rig.triangles)
    if which == "ict":
        assert at.sum() == rig.n_markers  # every ICT marker sits on a vertex
    np.testing.assert_array_equal(rig.influences[vid[at], 0], np.flatnonzero(at))
    np.testing.assert_allclose(rig.weights[vid[at], 0], 1.0, atol=1e-6)


@settings(max_examples=10)
@given(t=st.tuples(*[st.floats(-300, 300)] * 3), which=st.sampled_from(["ict", "scan"]))
def test_translation_is_reproduced_exactly(ict, scan, t, which):
    rig = _rigs(ict, scan)[which]
    out = deform(rig, rig.rest_markers + np.asarray(t))
    ex = rig.expressive
    np.testing.assert_allclose(out[ex], rig.vertices[ex] + np.asarray(t), atol=1e-4)
    # the falloff band moves by its marker share of the translation, static vertices stay
    share = 1.0 - rig.head_weight[rig.band].astype(np.float64)
    np.testing.assert_allclose(out[rig.band], rig.vertices[rig.band] + share[:, None] * np.asarray(t), atol=1e-4)
    np.testing.assert_array_equal(out[rig.static], rig.vertices[rig.static])


@settings(max_examples=10)
@given(rv=st.tuples(*[st.floats(-0.6, 0.6)] * 3), t=st.tuples(*[st.floats(-200, 200)] * 3), which=st.sampled_from(["ict", "scan"]))
def test_rigid_motion_moves_the_face_rigidly_through_stabilisation(ict, scan, rv, t, which):
    """A rigid motion of all markers, through the pipeline that stabilises: the head transform
    is estimated by Kabsch from the markers, Eq. 8 runs in head space, then apply_transforms
    puts the mesh back: every vertex (expressive and static) moves rigidly to 1e-4 mm."""
    rig = _rigs(ict, scan)[which]
    R = Rotation.from_rotvec(rv).as_matrix()
    moved = rig.rest_markers @ R.T + np.asarray(t)
    H = kabsch(rig.rest_markers, moved)
    head = (moved - H[:3, 3]) @ H[:3, :3]  # capture -> head space
    world = apply_transforms(deform(rig, head), H)
    np.testing.assert_allclose(world, rig.vertices @ R.T + np.asarray(t), atol=1e-4)


@settings(max_examples=10, deadline=None)
@given(rv=st.tuples(*[st.floats(-0.6, 0.6)] * 3), t=st.tuples(*[st.floats(-200, 200)] * 3))
def test_an_expression_under_head_motion_is_the_expression_moved_rigidly(scan, rv, t):
    """A take whose second frame is an expression (non-rigid markers moved) under a rigid head
    motion, through ``stabilize`` (Kabsch on the layout's rigid markers only), Eq. 8 in head
    space and the head transform: the expression's Eq. 8 result moved rigidly, and the
    expression really deforms the face (so this is not the rest pose moved). The scanned head
    with the AnimFace layout, whose ``rigid`` group is the forehead and the nose bridge."""
    _, _, layout, rig = scan
    R = Rotation.from_rotvec(rv).as_matrix()
    rigid = [rig.index(lab) for lab in layout.rigid if lab in rig.labels]
    expr = rig.rest_markers.copy()
    mouth = [rig.index(lab) for lab in layout.groups["mouth"] + layout.groups["jaw"] if lab in rig.labels]
    expr[mouth] += [0.0, -6.0, 2.0]  # mouth and jaw open
    assert not set(mouth) & set(rigid)
    frames = np.stack([rig.rest_markers, expr @ R.T + np.asarray(t)])
    head, T = stabilize(Take(rig.labels, frames, 60.0), layout)
    np.testing.assert_allclose(T[1, :3, :3], R, atol=1e-9)
    np.testing.assert_allclose(head.positions[1], expr, atol=1e-6)
    world = apply_transforms(deform(rig, head.positions[1]), T[1])
    want = deform(rig, expr) @ R.T + np.asarray(t)
    np.testing.assert_allclose(world, want, atol=1e-4)
    assert np.linalg.norm(deform(rig, expr) - rig.vertices, axis=1).max() > 3.0


def test_lower_lip_markers_do_not_move_the_upper_lip(ict):
    mesh, markers, ids, layout, rig, _, _ = ict
    lo = [rig.index(lab) for lab in layout.groups["lower_lip"]]
    up = [rig.index(lab) for lab in layout.groups["upper_lip"]]
    pos = rig.rest_markers.copy()
    pos[lo] += [0.0, -8.0, 2.0]  # open the lower lip
    moved = np.linalg.norm(deform(rig, pos) - rig.vertices, axis=1) > 0
    v = rig.vertices
    d_up = np.linalg.norm(v[:, None] - rig.rest_markers[up][None], axis=2).min(1)
    d_lo = np.linalg.norm(v[:, None] - rig.rest_markers[lo][None], axis=2).min(1)
    upper_lip = (d_up < 8.0) & (d_up < d_lo)
    assert upper_lip.sum() > 50 and moved.sum() > 200
    assert not (moved & upper_lip).any()
    # and no weight at all on a lower-lip marker for a vertex of an upper-lip triangle
    tri_up = np.isin(rig.triangles, up).any(1)
    own = (rig.owner >= 0) & tri_up[np.maximum(rig.owner, 0)]
    W = rig.weight_matrix.toarray()
    assert own.sum() > 100
    np.testing.assert_array_equal(W[own][:, lo], 0.0)
    # symmetric: upper-lip markers do not move the lower lip
    pos = rig.rest_markers.copy()
    pos[up] += [0.0, 6.0, 1.0]
    moved = np.linalg.norm(deform(rig, pos) - rig.vertices, axis=1) > 0
    lower_lip = (d_lo < 8.0) & (d_lo < d_up)
    assert lower_lip.sum() > 50 and not (moved & lower_lip).any()


def test_seams_negative_weights_and_near_affine_precision_on_ict(ict):
    """METHOD §8's properties are those of the paper's weights: smoothing off (it trades the
    Bezier reproduction of property 5 for smoother weights; docs/rig.md)."""
    mesh, markers, ids, layout, _, _, _ = ict
    rig = build_rig(mesh, markers, layout, smooth_iterations=0)
    c = rig.provenance["counts"]
    mm = MarkerMesh(rig.rest_markers, rig.triangles)
    pr = project_barycentric(mm, rig.vertices, rig.owner)
    own_in = np.where(pr.clamped, -1, rig.owner)  # vertices inside their triangle
    six = weight_jumps(rig.weight_matrix, rig.faces, own_in)
    lin_rig = build_rig(mesh, markers, layout, weights="linear", smooth_iterations=0)
    lin = weight_jumps(lin_rig.weight_matrix, lin_rig.faces, own_in)
    # 4. seams: no worse than linear barycentric's on the same triangles and owners
    assert six["across_p99"] <= 1.15 * lin["across_p99"]
    assert six["across_max"] <= 1.15 * lin["across_max"]
    # 6. negative weights: counted in provenance, small
    ex = rig.expressive
    assert c["negative_weights"] == int((rig.weights[ex] < -1e-6).sum()) > 0
    np.testing.assert_allclose(c["min_weight"], rig.weights[ex].min())
    assert -0.6 < c["min_weight"] < 0
    # 5. near-affine precision: sum w m against the vertex's fitted Bezier point (the rig's own
    # lam_fit), closer than the flat triangle; at the defaults (strong regularisers, chosen by the
    # fidelity benchmark) the margin is small, with weaker ones (0.1, 0.1) it is large
    inside = ex & ~pr.clamped
    wl = (lin_rig.weights[..., None].astype(np.float64) * rig.rest_markers[lin_rig.influences]).sum(1)
    weak = build_rig(mesh, markers, layout, lam_fit=0.1, lam_affine=0.1, smooth_iterations=0)
    for r, margin in ((rig, 1.0), (weak, 0.8)):
        P = fit_control_points(mm, rig.vertices, own_in, pr.barycentric, lam_fit=r.provenance["parameters"]["lam_fit"])
        S = bezier_points(mm, rig.owner, pr.barycentric, P)
        wm = (r.weights[..., None].astype(np.float64) * rig.rest_markers[r.influences]).sum(1)
        gap = np.linalg.norm(wm - S, axis=1)[inside]
        gap_lin = np.linalg.norm(wl - S, axis=1)[inside]  # the flat triangle's distance to S
        assert np.median(gap) < margin * np.median(gap_lin) and gap.max() < gap_lin.max()
    # an affine motion (3 % scale, small shear) reaches the skin within 5 % of the move, better than linear
    G = np.array([[1.03, 0.02, 0.0], [0.0, 1.03, 0.01], [0.0, 0.0, 1.03]])
    out = deform(rig, rig.rest_markers @ G.T)
    want = rig.vertices @ G.T
    err = np.linalg.norm(out - want, axis=1)[inside]
    move = np.linalg.norm(want - rig.vertices, axis=1)[inside]
    err_lin = np.linalg.norm(deform(lin_rig, rig.rest_markers @ G.T) - want, axis=1)[inside]
    rms = lambda a: np.sqrt((a**2).mean())  # noqa: E731
    assert rms(err) < rms(err_lin) and rms(err) < 0.05 * rms(move)


def test_six_weights_beat_linear_on_ict_expressions(ict):
    """The defaults were chosen on this sweep (docs/rig.md): markers ride on their vertices
    through 8 expressions; RMS error over the expressive narrow-face vertices."""
    mesh, markers, ids, layout, rig, names, deltas = ict
    lin = build_rig(mesh, markers, layout, weights="linear")
    ex_names = ["jawOpen", "mouthSmile_L", "browInnerUp_L", "cheekPuff_L", "mouthPucker", "mouthFunnel", "mouthLeft", "browDown_R"]
    target = mesh.vertices[None] + deltas[[names.index(e) for e in ex_names]]
    sel = rig.expressive.copy()
    sel[NARROW_FACE:] = False
    err = {}
    for name, r in (("six", rig), ("linear", lin)):
        out = deform(r, target[:, ids])
        err[name] = np.sqrt((np.linalg.norm(out - target, axis=2)[:, sel] ** 2).mean())
    assert err["six"] < err["linear"]


def test_static_vertices_never_move(ict):
    rig = ict[4]
    assert rig.static.sum() > 100
    rng = np.random.default_rng(0)
    out = deform(rig, rig.rest_markers + rng.normal(size=(3, rig.n_markers, 3)) * 10.0)
    np.testing.assert_array_equal(out[:, rig.static], np.broadcast_to(rig.vertices[rig.static], out[:, rig.static].shape))


def test_inputs_not_mutated_deterministic_and_provenance(ict):
    mesh, markers, ids, layout, rig, _, _ = ict
    v0 = mesh.vertices.copy()
    m0 = {k: p.copy() for k, p in markers.items()}
    again = build_rig(mesh, markers, layout)
    np.testing.assert_array_equal(mesh.vertices, v0)
    for k in markers:
        np.testing.assert_array_equal(markers[k], m0[k])
    for name in ("influences", "weights", "owner", "triangles", "rest_markers"):
        np.testing.assert_array_equal(getattr(again, name), getattr(rig, name))
    p = rig.provenance
    assert p["layout"] == "ict-test" and p["parameters"]["lam_fit"] == DEFAULT_LAM_FIT and p["parameters"]["lam_affine"] == DEFAULT_LAM_AFFINE and p["parameters"]["weights"] == "six"
    c = p["counts"]
    assert c["expressive"] + c["band"] + c["static"] == rig.n_vertices == c["vertices"]
    assert c["band"] == int(rig.band.sum()) and p["parameters"]["smooth_iterations"] == 5 and p["parameters"]["falloff"] > 0
    assert c["triangles"] == len(rig.triangles) and c["markers"] == rig.n_markers


def test_rig_round_trip_and_refusal(ict, tmp_path):
    mesh, markers, ids, layout, rig, _, _ = ict
    path = rig.save(tmp_path / "ict.npz")
    back = Rig.load(path, vertices=mesh.vertices, faces=mesh.faces, labels=rig.labels)
    np.testing.assert_array_equal(back.weights, rig.weights)
    np.testing.assert_array_equal(deform(back, rig.rest_markers + 2.0), deform(rig, rig.rest_markers + 2.0))
    other = mesh.vertices.copy()
    other[5] += 0.01
    with pytest.raises(RigError, match="rig was built for mesh"):
        Rig.load(path, vertices=other, faces=mesh.faces)
    with pytest.raises(RigError, match="lack rig markers"):
        Rig.load(path, labels=rig.labels[1:])


def test_rig_load_takes_its_mesh_re_read_from_a_file_with_printed_decimals(ict, tmp_path):
    """A rig built on a mesh, loaded against the same mesh re-read from an OBJ that printed its
    coordinates with 4 decimals (round-off up to 5e-5 mm), is given its own mesh: Rig.load judges
    it as Renderer(mesh=) and the USD exports do (Rig.mesh_mismatch, APPEARANCE_TOLERANCE_MM,
    0.01 mm). Before, it compared the exact hash and refused it. Other units, a vertex moved
    0.02 mm and other faces are still refused."""
    mesh, _, _, _, rig, _, _ = ict
    path = rig.save(tmp_path / "ict.npz")
    obj = tmp_path / "face.obj"
    obj.write_text("".join(f"v {x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in mesh.vertices)
                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in mesh.faces))
    again = read_mesh(obj, units="mm")
    np.testing.assert_array_equal(again.faces, rig.faces)
    off = np.linalg.norm(again.vertices - rig.vertices, axis=1).max()
    assert 0 < off < 1e-4 and mesh_hash(again.vertices, again.faces) != rig.mesh_hash  # not the same bytes
    back = Rig.load(path, vertices=again.vertices, faces=again.faces, labels=rig.labels)
    np.testing.assert_array_equal(back.vertices, rig.vertices)  # Eq. 8 runs on the rig's own vertices
    moved = again.vertices.copy()
    moved[7] += [0.02, 0.0, 0.0]
    for v, f, what in ((again.vertices * 10.0, again.faces, "up to"), (moved, again.faces, r"up to 0.02 mm from the rig's \(vertex 7\)"),
                       (again.vertices, again.faces[::-1], "other faces")):
        with pytest.raises(RigError, match=rf"rig was built for mesh {rig.mesh_hash[:12]} .*got mesh [0-9a-f]{{12}} .*{what}"):
            Rig.load(path, vertices=v, faces=f)


def test_linear_and_strong_regularisers_agree(ict):
    mesh, markers, ids, layout, _, _, _ = ict
    lin = build_rig(mesh, markers, layout, weights="linear")
    strong = build_rig(mesh, markers, layout, lam_fit=np.inf, lam_affine=np.inf)
    np.testing.assert_allclose(strong.weight_matrix.toarray(), lin.weight_matrix.toarray(), atol=1e-6)


def test_bad_input_is_refused(ict):
    mesh, markers, ids, layout, _, _, _ = ict
    with pytest.raises(RigError, match="at least 3 layout markers"):
        build_rig(mesh, {k: markers[k] for k in list(markers)[:2]}, layout)
    with pytest.raises(RigError, match="method must be one of"):
        build_rig(mesh, markers, layout, method="magic")
    with pytest.raises(RigError, match="weights must be one of"):
        build_rig(mesh, markers, layout, weights="nine")
    bad = dict(markers)
    bad["Chin"] = np.array([np.nan, 0.0, 0.0])
    with pytest.raises(RigError, match="marker 'Chin' must be a finite"):
        build_rig(mesh, bad, layout)
    with pytest.raises(RigError, match="must be a MarkerLayout"):
        build_rig(mesh, markers, {"labels": 1})
    with pytest.raises(RigError, match=r"lam_affine must be a number > 0 and at most 1e\+12, or inf"):
        build_rig(mesh, markers, layout, lam_affine=0.0)
    lay = MarkerLayout(labels=tuple(markers))
    with pytest.raises(RigError, match="given triangles name markers without positions"):
        build_rig(mesh, markers, lay, triangles=[("Chin", "LoLip", "Nowhere")])


def test_markers_in_another_space_are_refused(ict):
    """A take in capture space (or another unit) is not on the face: refused with the distance,
    while markers a few mm off the skin (marker balls) are snapped as before."""
    mesh, markers, ids, layout, rig, _, _ = ict
    far = {k: p + np.array([0.0, 0.0, 300.0]) for k, p in markers.items()}
    with pytest.raises(RigError, match=r"median distance of 2\d\d mm .* check the mesh.s units"):
        build_rig(mesh, far, layout)
    n = mesh.vertex_normals[ids]
    lifted = {k: p + 6.0 * n[i] for i, (k, p) in enumerate(markers.items())}  # 6 mm above the skin
    near = build_rig(mesh, lifted, layout)
    assert near.n_markers == rig.n_markers
    assert 5.0 < near.provenance["counts"]["snap_max_mm"] <= 6.0 + 1e-9


@pytest.mark.parametrize("method, projection", [("geometric", "planar"), ("graph", "planar"), ("combined", "cylindrical")])
def test_other_associations_and_projections_keep_the_method_properties(ict, method, projection):
    """build_rig end to end with the other association methods (METHOD §6) and the cylindrical
    projection of the automatic triangulation (§5): METHOD §8 properties 1-3 and static
    vertices hold, and the choice really changes the rig."""
    mesh, markers, ids, layout, default, _, _ = ict
    rig = build_rig(mesh, markers, layout, method=method, projection=projection)
    p = rig.provenance["parameters"]
    assert (p["method"], p["projection"]) == (method, projection)
    ex = rig.expressive
    assert ex.sum() > 1000
    np.testing.assert_allclose(rig.weights[ex].astype(np.float64).sum(1), 1.0, atol=1e-6)
    t = np.array([4.0, -2.5, 7.0])
    out = deform(rig, rig.rest_markers + t)
    np.testing.assert_allclose(out[ex], rig.vertices[ex] + t, atol=1e-4)
    np.testing.assert_array_equal(out[rig.static], rig.vertices[rig.static])
    W = rig.weight_matrix.toarray()
    for lab, vid in zip(rig.labels, ids):
        if ex[vid]:
            assert W[vid, rig.index(lab)] == pytest.approx(1.0, abs=1e-6)
    assert (rig.owner != default.owner).sum() > 50  # measured: about 1,500 for cylindrical (55 triangles, not 54)


def test_a_marker_vertex_owned_by_a_triangle_without_that_marker_is_given_back(ict, monkeypatch):
    """Weight 1 at a marker (METHOD §8 property 3) needs the marker's vertex owned by a triangle
    with that marker as a corner. Real association does that; where it does not (a tie on an
    edge), build_rig moves the vertex to an incident triangle and counts it."""
    import dataclasses

    import mimika.engine.build as B

    mesh, markers, _, layout, rig, _, _ = ict
    k = rig.index("UpLip")
    vk = int(np.argmin(np.linalg.norm(rig.vertices - rig.rest_markers[k], axis=1)))  # the marker sits on it
    real = B.associate

    def tie_on_an_edge(vertices, faces, mm, marker_vertices, **kw):
        a = real(vertices, faces, mm, marker_vertices, **kw)
        owner = np.array(a.owner)
        assert int(marker_vertices[k]) == vk
        owner[vk] = int(np.flatnonzero(~(mm.triangles == k).any(axis=1))[0])  # a triangle without marker k
        return dataclasses.replace(a, owner=owner)

    monkeypatch.setattr(B, "associate", tie_on_an_edge)
    moved = build_rig(mesh, markers, layout)
    assert rig.provenance["counts"]["marker_owners_moved"] == 0
    assert moved.provenance["counts"]["marker_owners_moved"] == 1
    assert k in moved.triangles[moved.owner[vk]]
    assert moved.influences[vk, 0] == k and moved.weights[vk, 0] == pytest.approx(1.0, abs=1e-6)


# found by a mutation review: the suite missed a change here
def test_the_default_falloff_is_the_median_marker_edge(ict):
    """falloff=None: DEFAULT_FALLOFF_RATIO x the median marker edge length (build_rig's docstring)."""
    rig = ict[4]
    t = rig.triangles.astype(np.int64)
    e = np.unique(np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1), axis=0)
    length = np.linalg.norm(rig.rest_markers[e[:, 0]] - rig.rest_markers[e[:, 1]], axis=1)
    assert abs(np.mean(length) - np.median(length)) > 0.01 * np.median(length)  # they differ here
    np.testing.assert_allclose(rig.provenance["parameters"]["falloff"], DEFAULT_FALLOFF_RATIO * np.median(length), rtol=1e-12)
