"""The neck blend (mimika.engine.neck, build_rig's ``neck``) on the retargeted scan and on
synthetic columns: the body keeps its orientation and follows the neck pivot, the head and the
face move as before, the blend is a smoothstep of height on static vertices only, the pose is
the linear blend of the head and body transforms, and the rig file carries it."""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from _rigdata import ict_face, ict_markers
from mimika.engine import (
    ExampleShapes,
    Rig,
    add_neck,
    apply_transforms,
    body_transforms,
    build_rig,
    deform,
    fill_gaps,
    neck_weights,
    pose,
    train_rig,
)
from mimika.engine.neck import AUTO_MARGIN_MM, AUTO_WIDTH_RATIO, auto_neck_band, check_neck_band, head_parts, neck_summary
from mimika.engine.retarget import retarget
from mimika.engine.rig import RIG_FORMAT, RIG_FORMAT_NECK
from mimika.errors import RecordError, RigError
from mimika.io import load_fiducial_template, read_layout, read_mesh, read_take

TOP, BOTTOM = -30.0, -75.0  # the scan's neck, mm (its lowest moving vertex is near -26 mm)
JAW_OPEN_ROW = 432


def rigid(rng, angle_deg=20.0, shift=30.0) -> np.ndarray:
    """A random rigid transform (rotation up to ``angle_deg`` about a random axis)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = np.radians(rng.uniform(-angle_deg, angle_deg))
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
    T[:3, 3] = rng.uniform(-shift, shift, 3)
    return T


@pytest.fixture(scope="module")
def scan(samples):
    """Jaw.c3d retargeted onto the scanned head: the default rig, the same rig with the neck
    blend, the head transforms and the head-space markers (rig order)."""
    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    take = read_take(samples / "animface" / "Jaw.c3d")
    mesh = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    res = retarget(fill_gaps(take, layout), layout, mesh, template=load_fiducial_template())
    rig = res.rig
    neck = add_neck(rig, TOP, BOTTOM)
    pos = res.take.positions[:, rig.order_of(res.take.labels)]
    return rig, neck, np.asarray(res.head_transforms), pos, mesh, layout


def test_the_body_keeps_its_orientation_while_the_head_turns(scan):
    """The real take: below the band every vertex moves by the body's translation alone (its
    rotation is the identity), above it exactly as without the blend; without the blend the
    bust's lowest vertices travel tens of mm with the head's turn."""
    rig, neck, H, pos, _, _ = scan
    rows = slice(0, None, 10)
    P = deform(neck, pos[rows])
    old = apply_transforms(P, H[rows])
    new = pose(neck, P, H[rows])
    y = rig.vertices[:, 1]
    below, above = y < BOTTOM, y > TOP
    B = body_transforms(neck, H[rows])
    assert_allclose(B[:, :3, :3], np.broadcast_to(np.eye(3), B[:, :3, :3].shape), rtol=0, atol=0)
    assert_allclose(new[:, below], rig.vertices[below] + B[:, None, :3, 3], rtol=0, atol=1e-9)
    assert_allclose(new[:, above], old[:, above], rtol=0, atol=1e-9)
    # the body no longer swings with the head: its spread about the pure translation is 0
    travel_old = np.linalg.norm(old[:, below] - (rig.vertices[below] + B[:, None, :3, 3]), axis=-1).max()
    assert travel_old > 10.0  # the limit the blend removes (docs/rig.md: up to 22.8 mm)


def test_face_weights_and_eq8_are_unchanged(scan):
    rig, neck, _, pos, _, _ = scan
    for k in ("influences", "weights", "static", "owner", "vertices", "rest_markers", "triangles"):
        assert_array_equal(getattr(neck, k), getattr(rig, k))
    assert_array_equal(deform(neck, pos[JAW_OPEN_ROW]), deform(rig, pos[JAW_OPEN_ROW]))


def test_head_marker_and_body_shares_sum_to_one(scan):
    _, neck, _, _, _, _ = scan
    s = neck.weights.astype(np.float64).sum(axis=1)
    total = np.where(neck.expressive, s, np.clip(s, 0, 1)) + neck.head_weight + neck.body_weight
    assert_allclose(total, 1.0, rtol=0, atol=1e-6)
    assert (neck.head_weight >= -1e-7).all() and (neck.body_weight >= 0).all()


def test_pose_is_the_linear_blend_of_the_head_and_the_body(scan):
    """Linear blend skinning with two joints: (1 - b) T p + b B p, B from body_transforms."""
    rig, neck, H, pos, _, _ = scan
    f = JAW_OPEN_ROW
    P = deform(neck, pos[f])
    b = neck.body_weight.astype(np.float64)[:, None]
    B = body_transforms(neck, H[f : f + 1])[0]
    want = (1 - b) * apply_transforms(P, H[f]) + b * apply_transforms(P, B)
    assert_allclose(pose(neck, P, H[f]), want, rtol=0, atol=1e-9)
    # many frames at once equal frame by frame
    many = pose(neck, deform(neck, pos[f : f + 3]), H[f : f + 3])
    assert_allclose(many[0], pose(neck, P, H[f]), rtol=0, atol=1e-12)
    # and a rig without the blend poses as the head transform does
    assert_array_equal(pose(rig, P, H[f]), apply_transforms(P, H[f]))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_a_turn_about_the_pivot_leaves_the_body_still_and_the_pivot_agrees(scan, seed):
    """Both joints take the pivot to the same point, for any rigid motion; a head that turns
    about the pivot leaves the body where it was."""
    _, neck, _, _, _, _ = scan
    rng = np.random.default_rng(seed)
    T = rigid(rng)
    c = neck.neck_pivot
    B = body_transforms(neck, T[None])[0]
    assert_allclose(B[:3, :3] @ c + B[:3, 3], T[:3, :3] @ c + T[:3, 3], rtol=0, atol=1e-9)
    turn = T.copy()
    turn[:3, 3] = c - T[:3, :3] @ c  # the same rotation about c
    out = pose(neck, neck.vertices, turn)
    body = neck.body_weight == 1
    assert_allclose(out[body], neck.vertices[body], rtol=0, atol=1e-9)


def test_band_is_a_monotone_smoothstep_of_height_on_static_vertices(scan):
    rig, neck, _, _, _, _ = scan
    y, b = rig.vertices[:, 1], neck.body_weight.astype(np.float64)
    st_ = rig.static
    assert_array_equal(b[~st_], 0.0)
    assert_array_equal(b[st_ & (y >= TOP)], 0.0)
    assert_array_equal(b[st_ & (y <= BOTTOM)], 1.0)
    inside = st_ & (y > BOTTOM) & (y < TOP)
    assert inside.sum() > 100
    order = np.argsort(y[inside])
    assert (np.diff(b[inside][order]) <= 1e-7).all()  # falls as the height rises
    t = (y[inside] - BOTTOM) / (TOP - BOTTOM)
    assert_allclose(b[inside], 1 - (3 * t**2 - 2 * t**3), rtol=0, atol=1e-6)
    # the pivot: centre of the band at its top
    assert neck.neck_pivot[1] == TOP
    assert_allclose(neck.neck_pivot[[0, 2]], rig.vertices[inside][:, [0, 2]].mean(axis=0), rtol=0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(top=st.floats(-40, 60), width=st.floats(1, 80), n=st.integers(20, 300), seed=st.integers(0, 2**31 - 1))
def test_neck_weights_on_random_columns(top, width, n, seed):
    """Any column of points: in [0, 1], 1 below, 0 above, zero where not static, and Lipschitz
    in height with the smoothstep's slope 1.5 / width."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(-100, 100, (n, 3))
    v[: n // 4, 1] = rng.uniform(top - width, top, n // 4)  # some inside the band
    static = v[:, 1] < top
    bottom = top - width
    if not (static & (v[:, 1] > bottom)).any():
        return
    b, c = neck_weights(v, static, top, bottom)
    b = b.astype(np.float64)
    assert ((b >= 0) & (b <= 1)).all()
    assert_array_equal(b[v[:, 1] <= bottom], 1.0)
    assert_array_equal(b[~static], 0.0)
    i, j = np.triu_indices(n, 1)
    dy = np.abs(v[i, 1] - v[j, 1])
    assert (np.abs(b[i] - b[j]) <= 1.5 / width * dy + 1e-6).all()
    assert c[1] == top and np.isfinite(c).all()


def test_build_rig_neck_equals_add_neck_and_records_it(scan):
    rig, neck, _, _, mesh, layout = scan
    markers = dict(zip(rig.labels, rig.rest_markers))
    built = build_rig(mesh, markers, layout, triangles=rig.triangles, neck=(TOP, BOTTOM))
    plain = build_rig(mesh, markers, layout, triangles=rig.triangles)
    again = add_neck(plain, TOP, BOTTOM)
    assert_array_equal(built.body_weight, again.body_weight)
    assert_array_equal(built.neck_pivot, again.neck_pivot)
    assert_array_equal(built.weights, plain.weights)
    assert built.provenance["parameters"]["neck"] == [TOP, BOTTOM]
    assert built.provenance["counts"]["neck_blend"] == int(((built.body_weight > 0) & (built.body_weight < 1)).sum())
    assert "neck" not in plain.provenance["parameters"] and not plain.has_neck
    assert neck_summary(plain) is None
    n_blend = built.provenance["counts"]["neck_blend"]
    assert neck_summary(built).startswith(f"neck blend: {n_blend} vertices from {TOP:g} to {BOTTOM:g} mm (+Y), ")


def test_a_band_that_reaches_the_face_is_refused_with_the_lowest_moving_vertex(scan):
    rig, _, _, _, _, _ = scan
    low = rig.vertices[~rig.static, 1].min()
    with pytest.raises(RigError, match=rf"must lie below the vertices the markers move.*give a top below {low:.1f}"):
        add_neck(rig, low + 5, BOTTOM)
    with pytest.raises(RigError, match="must hold vertices to blend, got none"):
        add_neck(rig, -1000, -1100)
    with pytest.raises(RigError, match="needs static vertices below the face .* got none"):
        neck_weights(rig.vertices, np.zeros(rig.n_vertices, bool), TOP, BOTTOM)


def test_body_transforms_of_one_frame_and_bad_shapes(scan):
    _, neck, H, _, _, _ = scan
    assert_array_equal(body_transforms(neck, H[5]), body_transforms(neck, H[4:6])[1])
    with pytest.raises(RigError, match=r"need \(4, 4\) or \(F, 4, 4\) head transforms, got \(3, 3\)"):
        body_transforms(neck, np.eye(3))


def test_the_summary_line_survives_a_provenance_without_the_band(scan):
    _, neck, _, _, _, _ = scan
    for bad in ("x", ["a", "b"], None, [1]):
        prov = json.loads(json.dumps(dict(neck.provenance)))
        prov["parameters"]["neck"] = bad
        line = neck_summary(dataclasses.replace(neck, provenance=prov))
        assert line.startswith("neck blend: ") and " from " not in line


@pytest.mark.parametrize("band, match", [
    ((-75, -30), "top above bottom"),
    ((-30, -30), "top above bottom"),
    ((-30,), "two finite heights"),
    (("a", -30), "two finite heights"),
    ((np.nan, -30), "two finite heights"),
    (-30, "two finite heights"),
    ((True, -30), "two finite heights"),
    ((-100, -1e61), r"within 10000 mm of the origin, got top -100 and bottom -1e\+61"),  # blended nothing
    ((2e4, -30), "within 10000 mm of the origin"),
])
def test_bad_bands_are_refused_before_any_work(band, match):
    with pytest.raises(RigError, match=match):
        check_neck_band(band)


def test_the_record_refuses_an_inconsistent_neck(scan):
    rig, neck, _, _, _, _ = scan
    with pytest.raises(RigError, match="needs both body_weight and neck_pivot, got body_weight alone"):
        dataclasses.replace(rig, body_weight=neck.body_weight)
    with pytest.raises(RigError, match="got neck_pivot alone"):
        dataclasses.replace(rig, neck_pivot=neck.neck_pivot)
    b = neck.body_weight.copy()
    b[np.flatnonzero(~rig.static)[0]] = 0.5
    with pytest.raises(RigError, match="must be 0 off the static vertices"):
        dataclasses.replace(neck, body_weight=b)
    with pytest.raises(RigError, match=r"must lie in \[0, 1\]"):
        dataclasses.replace(neck, body_weight=neck.body_weight * 2)
    with pytest.raises(RecordError, match="neck_pivot must be finite"):
        dataclasses.replace(neck, neck_pivot=[np.nan, 0, 0])
    assert not neck.body_weight.flags.writeable and not neck.neck_pivot.flags.writeable


def test_rig_file_round_trip_and_format(tmp_path, scan):
    rig, neck, _, _, _, _ = scan
    p = neck.save(tmp_path / "neck.npz")
    back = Rig.load(p)
    assert back.has_neck
    assert_array_equal(back.body_weight, neck.body_weight)
    assert_array_equal(back.neck_pivot, neck.neck_pivot)
    with np.load(p, allow_pickle=False) as z:
        assert json.loads(str(z["meta"][()]))["format"] == RIG_FORMAT_NECK
    q = rig.save(tmp_path / "plain.npz")  # a rig without the blend is the /2 file it was
    with np.load(q, allow_pickle=False) as z:
        assert json.loads(str(z["meta"][()]))["format"] == RIG_FORMAT
        assert "body_weight" not in z.files and "neck_pivot" not in z.files
    assert not Rig.load(q).has_neck


def _rewrite(src, dst, drop=(), meta=None):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            name = item.filename.removesuffix(".npy")
            if name in drop:
                continue
            data = zin.read(item.filename)
            if name == "meta" and meta is not None:
                buf = io.BytesIO()
                m = json.loads(str(np.load(io.BytesIO(data), allow_pickle=False)[()]))
                m.update(meta)
                np.save(buf, np.array(json.dumps(m)))
                data = buf.getvalue()
            zout.writestr(item, data)
    return dst


def test_a_damaged_neck_rig_file_is_refused(tmp_path, scan):
    rig, neck, _, _, _, _ = scan
    p = neck.save(tmp_path / "neck.npz")
    with pytest.raises(RigError, match=r"mimika-rig/3 rig must have both of the neck members .* got \['body_weight'\]"):
        Rig.load(_rewrite(p, tmp_path / "a.npz", drop=("neck_pivot",)))
    with pytest.raises(RigError, match=r"mimika-rig/2 rig must have none of the neck members"):
        Rig.load(_rewrite(p, tmp_path / "b.npz", meta={"format": "mimika-rig/2"}))


def test_training_keeps_the_neck():
    """train_rig refits the face's weights to the ICT expressions: the neck blend (static
    vertices only, below the ICT face's moving vertices) is kept as it was."""
    mesh, names, deltas = ict_face()
    markers, _, layout = ict_markers()
    rig = build_rig(mesh, markers, layout, neck=(-136.0, -160.0))
    trained = train_rig(rig, ExampleShapes(mesh.vertices, deltas, names))
    assert trained.has_neck and trained.provenance["parameters"]["neck"] == [-136.0, -160.0]
    assert_array_equal(trained.body_weight, rig.body_weight)
    assert_array_equal(trained.neck_pivot, rig.neck_pivot)
    assert not np.array_equal(trained.weights, rig.weights)


def test_auto_band_sits_just_below_the_moving_vertices(scan):
    """neck="auto": top AUTO_MARGIN_MM below the lowest vertex the markers move, AUTO_WIDTH_RATIO
    of the markers' height wide; recorded as chosen automatically; an explicit band clears that."""
    rig, _, _, _, mesh, layout = scan
    top, bottom = auto_neck_band(rig)
    low = rig.vertices[~rig.static, 1].min()
    assert_allclose(top, low - AUTO_MARGIN_MM, rtol=0, atol=1e-12)
    assert_allclose(top - bottom, AUTO_WIDTH_RATIO * np.ptp(rig.rest_markers[:, 1]), rtol=0, atol=1e-12)
    auto = add_neck(rig, "auto")
    assert auto.provenance["parameters"]["neck"] == [top, bottom] and auto.provenance["parameters"]["neck_auto"] is True
    assert_array_equal(auto.body_weight, add_neck(rig, top, bottom).body_weight)
    assert "(+Y, auto)" in neck_summary(auto)
    built = build_rig(mesh, dict(zip(rig.labels, rig.rest_markers)), layout, triangles=rig.triangles, neck="auto")
    assert_array_equal(built.body_weight, auto.body_weight)
    again = add_neck(auto, TOP, BOTTOM)
    assert "neck_auto" not in again.provenance["parameters"] and "auto" not in neck_summary(again)
    assert check_neck_band("auto") == "auto"
    with pytest.raises(RigError, match='or "auto", got \'Auto\''):
        check_neck_band("Auto")


def test_parts_that_end_in_the_band_stay_with_the_head(scan):
    """The scan with two parts modelled on their own inside its neck: a ball inside the band
    (teeth, a tongue or a beard: no marker moves it and it ends above the bottom) stays with the
    head, and a ball that reaches below the bottom (a bust modelled apart) takes the body blend
    like the skin. The scan's own weights and the pivot are those of the scan alone; without the
    faces (a cut in height alone) the inner ball would be blended too."""
    import trimesh

    rig, neck, H, _, mesh, layout = scan
    c = neck.neck_pivot
    inner = trimesh.creation.icosphere(subdivisions=2, radius=6.0)
    inner.apply_translation([c[0] + 15.0, -45.0, c[2]])  # y -51 .. -39: inside the band (-30 .. -75)
    lower = trimesh.creation.icosphere(subdivisions=2, radius=6.0)
    lower.apply_translation([c[0], -72.0, c[2]])  # y -78 .. -66: reaches below the bottom
    both = trimesh.util.concatenate([mesh, inner, lower])
    n = len(mesh.vertices)
    a, b = slice(n, n + len(inner.vertices)), slice(n + len(inner.vertices), None)
    built = build_rig(both, dict(zip(rig.labels, rig.rest_markers)), layout, triangles=rig.triangles, neck=(TOP, BOTTOM))
    assert built.static[n:].all()  # no marker moves the balls
    assert_array_equal(built.static[:n], neck.static)
    assert_array_equal(built.body_weight[:n], neck.body_weight)
    # the lower ball is centred on the pivot (it is in the band, and its mean is the pivot's x
    # and z); the inner one, 15 mm off, is not in the band: it would move the pivot by 0.3 mm
    assert_allclose(built.neck_pivot, neck.neck_pivot, rtol=0, atol=1e-9)
    assert (built.body_weight[a] == 0).all()
    height, moved = neck_weights(both.vertices, built.static, TOP, BOTTOM)  # no faces: a cut in height
    assert (height[a] > 0.1).all() and moved[0] > c[0] + 0.1
    assert_array_equal(built.body_weight[b], height[b])
    assert (built.body_weight[b] == 1).any() and (built.body_weight[b] < 1).any()
    assert built.provenance["counts"]["neck_head_parts"] == 1
    assert neck_summary(built).endswith("; 1 mesh part below the top stays with the head")
    assert neck_summary(neck).endswith(" mm")  # the scan alone: nothing said
    f = JAW_OPEN_ROW
    P = built.vertices.copy()  # static vertices: Eq. 8 leaves them at rest
    posed = pose(built, P, H[f])
    assert_allclose(posed[a], apply_transforms(P[a], H[f]), rtol=0, atol=1e-9)  # with the head
    assert_allclose(posed[:n], pose(neck, neck.vertices, H[f]), rtol=0, atol=1e-9)


def test_a_neck_modelled_apart_reaches_the_body_where_the_band_runs_off_the_mesh(scan):
    """A head cropped at the neck whose neck is a part of its own (no face crosses -40 mm), with
    a band that runs off the mesh's bottom (as the automatic band may): the neck part holds the
    mesh's lowest vertex, so it is blended as the height cut says, not left with the head."""
    rig, _, _, _, mesh, _ = scan
    v, f = rig.vertices, np.asarray(rig.faces)
    yf = v[f][:, :, 1]
    split = f[(yf > -40.0).all(axis=1) | (yf <= -40.0).all(axis=1)]
    band = (TOP, v[:, 1].min() - 30.0)
    height, _ = neck_weights(v, rig.static, *band)
    parts, _ = neck_weights(v, rig.static, *band, faces=split)
    neck = v[:, 1] < -40.0
    assert (height[neck] > 0.5).any()
    assert_array_equal(parts, height)
    assert head_parts(v, rig.static, split, *band)[1] == 0


def test_vertices_in_no_face_are_not_counted_as_parts(scan):
    """Stray vertices (in no face) inside the band are no mesh part to speak of: the count the
    summary line gives leaves them out."""
    rig, _, _, _, _, _ = scan
    extra = np.array([[0.0, -40.0 - i, 0.0] for i in range(5)])
    v = np.vstack([rig.vertices, extra])
    static = np.concatenate([rig.static, np.ones(len(extra), bool)])
    assert head_parts(v, static, rig.faces, TOP, BOTTOM)[1] == 0


def test_a_band_whose_vertices_all_stay_with_the_head_is_refused_saying_so():
    """Moving skin above the band, a tooth inside it and a bust below it: the band holds only
    the tooth's vertices, which stay with the head; the error says so (the mesh does span the band)."""
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0],  # skin, moved by markers
                  [0, -50, 0], [10, -50, 0], [0, -45, 5],  # a tooth, in the band
                  [0, -100, 0], [10, -100, 0], [0, -120, 5]], dtype=float)  # a bust, below it
    static = np.array([False] * 3 + [True] * 6)
    faces = np.arange(9).reshape(3, 3)
    with pytest.raises(RigError, match=r"got only those of 1 mesh part that stay with the head"):
        neck_weights(v, static, TOP, BOTTOM, faces=faces)
    neck_weights(v, static, TOP, BOTTOM)  # a cut in height alone blends the tooth
