"""UsdSkel export (METHOD.md §11): checked by USD itself (UsdValidation, UsdSkel skinning)."""

from __future__ import annotations

import dataclasses
import zipfile

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal
from PIL import Image
from pxr import Sdf

from mimika.engine.deform import apply_transforms, deform
from mimika.engine.weights import NEG_TOL
from mimika.errors import ExportError
from mimika.io.usd import read_skel, skinned_points, validate_usd, write_skel
from mimika.io.usd_skel import joint_names, quats_from_matrices, skin_weights, truncate_influences

from usd_scene import assert_extents_bound_the_skinned_mesh, built_rig, handmade_head_rig, handmade_rig, head_mesh, placed_take

TOL_MM = 1e-3  # USD (float32) vs mimika Eq. 8 (float64), mm


@pytest.fixture(scope="module")
def jaw():
    return placed_take("Jaw")


@pytest.fixture(scope="module")
def rig():
    pytest.importorskip("mimika.engine.build")
    return built_rig("Jaw")


@pytest.fixture(scope="module")
def hand_rig():
    return handmade_head_rig("Jaw")


def reference(rig, positions, H=None, weights=None):
    """mimika's Eq. 8 then the head transform, float64: (F, n, 3) mm."""
    P = deform(rig, positions)
    return P if H is None else apply_transforms(P, H)


# ----------------------------------------------------------------------------- UsdSkel = Eq. 8
def test_usdskel_skinning_reproduces_eq8_with_head_motion_every_frame(tmp_path, rig, jaw):
    """The real rig (build_rig on the scan) and the whole 1,590-frame Jaw take."""
    rep = write_skel(tmp_path / "jaw.usdc", rig, jaw, head_transforms=jaw.head_transforms, mesh=head_mesh())
    assert rep.n_frames == jaw.positions.shape[0] == 1590
    times, P = skinned_points(rep.path)
    assert_array_equal(times, jaw.first_frame + np.arange(1590))
    assert_allclose(P, reference(rig, jaw.positions, jaw.head_transforms), rtol=0, atol=TOL_MM)
    assert validate_usd(rep.path) == []


def test_static_vertices_and_negative_weights_skin_exactly(tmp_path, hand_rig, jaw):
    assert hand_rig.static.any() and (hand_rig.weights < 0).any()
    sl = slice(0, None, 15)
    rep = write_skel(tmp_path / "hand.usda", hand_rig, jaw.positions[sl], rate=4.0, labels=jaw.labels,
                     head_transforms=jaw.head_transforms[sl])
    assert rep.negative_weights == int((hand_rig.weights < -NEG_TOL).sum()) > 0
    _, P = skinned_points(rep.path)
    ref = reference(hand_rig, jaw.positions[sl], jaw.head_transforms[sl])
    assert_allclose(P, ref, rtol=0, atol=TOL_MM)
    # static vertices move rigidly with the head
    assert_allclose(P[:, hand_rig.static], apply_transforms(hand_rig.vertices[hand_rig.static], jaw.head_transforms[sl]), atol=TOL_MM)


def test_band_vertices_carry_the_head_joint_in_the_last_slot(rig):
    """The falloff band: five marker weights (the rig's, unchanged) and the head joint with
    1 - s in slot 6; every authored row sums to 1 (UsdSkel does not normalise)."""
    assert rig.band.sum() > 100
    idx, w = skin_weights(rig)
    assert_allclose(w.astype(np.float64).sum(1), 1.0, atol=1e-6)
    assert_array_equal(idx[rig.band, 5], 0)
    assert_allclose(w[rig.band, 5], rig.head_weight[rig.band], atol=1e-6)
    b = np.flatnonzero(rig.band)
    dense = np.zeros((len(b), rig.n_markers))
    np.add.at(dense, (np.repeat(np.arange(len(b)), 5), idx[b, :5].reshape(-1) - 1), w[b, :5].reshape(-1).astype(np.float64))
    # the rig's marker weights, unchanged but for float rounding of a zero (|w| <= NEG_TOL), written as 0
    assert_allclose(dense, rig.weight_matrix[b].toarray(), atol=NEG_TOL)
    # with fewer slots the band keeps k - 1 markers renormalised to s, the head the rest
    idx4, w4 = skin_weights(rig, 4)
    assert_allclose(w4.astype(np.float64).sum(1), 1.0, atol=1e-6)
    assert_allclose(w4[rig.band, :3].astype(np.float64).sum(1), 1.0 - rig.head_weight[rig.band], atol=1e-6)
    assert_array_equal(idx4[rig.band, 3], 0)


def test_point_cache_is_eq8_with_head_motion(tmp_path, rig, jaw):
    sl = slice(0, None, 20)
    rep = write_skel(tmp_path / "pc.usdc", rig, jaw.positions[sl], rate=3.0, labels=jaw.labels,
                     head_transforms=jaw.head_transforms[sl], point_cache=True, mesh=head_mesh())
    assert rep.mode == "point_cache" and rep.n_joints == 0
    _, P = skinned_points(rep.path)
    assert_allclose(P, reference(rig, jaw.positions[sl], jaw.head_transforms[sl]), rtol=0, atol=TOL_MM)
    assert validate_usd(rep.path) == []


@pytest.mark.parametrize("n", [1, 4])
def test_max_influences_skins_truncated_weights_and_reports_added_error(tmp_path, rig, jaw, n):
    sl = slice(0, None, 10)
    pos, H = jaw.positions[sl], jaw.head_transforms[sl]
    rep = write_skel(tmp_path / f"k{n}.usdc", rig, pos, rate=6.0, labels=jaw.labels, head_transforms=H, max_influences=n)
    c = read_skel(rep.path)
    assert c.joint_indices.shape == (rig.n_vertices, n) and rep.max_influences == n
    assert_allclose(c.joint_weights.sum(axis=1), 1.0, atol=1e-6)
    _, P = skinned_points(rep.path)
    full = reference(rig, pos, H)
    err = np.linalg.norm(P.astype(np.float64) - full, axis=-1)  # (F, n) what the file adds, mm
    assert_allclose(rep.influence_error_max_mm, err.max(), atol=2 * TOL_MM)
    assert_allclose(rep.influence_error_rms_mm, np.sqrt((err**2).mean()), atol=2 * TOL_MM)
    assert rep.influence_error_max_mm > 10 * TOL_MM  # truncation does change this rig


def test_six_influences_add_no_error(tmp_path, hand_rig, jaw):
    rep = write_skel(tmp_path / "k6.usda", hand_rig, jaw.positions[:5], rate=60, labels=jaw.labels, max_influences=6)
    assert rep.influence_error_max_mm == 0.0 and rep.influence_error_rms_mm == 0.0


# ----------------------------------------------------------------------------- validation, files
@pytest.mark.parametrize(
    "name, kw",
    [
        ("plain.usda", {}),
        ("tex.usda", {"mesh": True, "markers_as_points": True}),
        ("tex.usdc", {"mesh": True, "camera": True, "max_influences": 4}),
        ("plain.usdc", {"point_cache": True}),
        ("default.usd", {"mesh": True}),  # .usd: USD's default (binary crate)
        ("tex.usdz", {"mesh": True}),
        ("pc.usdz", {"mesh": True, "point_cache": True, "markers_as_points": True}),
        ("nonormals.usdc", {"point_cache": True, "normals": False}),
        ("nonormals.usda", {"mesh": True, "normals": False}),
    ],
)
def test_usd_validation_reports_no_issues(tmp_path, hand_rig, jaw, name, kw):
    kw = dict(kw)
    if kw.pop("mesh", False):
        kw["mesh"] = head_mesh()
    if kw.pop("camera", False):
        cam = np.eye(4)
        cam[:3, 3] = [0.0, 50.0, 600.0]
        kw["camera"] = {"transform": cam, "focal_length": 85.0}
    sl = slice(0, 60, 6)
    rep = write_skel(tmp_path / name, hand_rig, jaw.positions[sl], rate=10.0, labels=jaw.labels,
                     head_transforms=jaw.head_transforms[sl], **kw)
    assert validate_usd(rep.path) == []
    if "max_influences" not in kw:  # truncation is checked on its own above
        _, P = skinned_points(rep.path)
        assert_allclose(P, reference(hand_rig, jaw.positions[sl], jaw.head_transforms[sl]), rtol=0, atol=TOL_MM)


def test_validation_catches_a_broken_file(tmp_path, hand_rig, jaw):
    """The validator is live: the same file without its defaultPrim is reported."""
    rep = write_skel(tmp_path / "a.usda", hand_rig, jaw.positions[:3], rate=60, labels=jaw.labels)
    layer = Sdf.Layer.FindOrOpen(str(rep.path))
    layer.ClearDefaultPrim()
    layer.Save()
    assert validate_usd(rep.path) != []


def test_usdz_packages_the_texture(tmp_path, hand_rig, jaw):
    rep = write_skel(tmp_path / "face.usdz", hand_rig, jaw.positions[:3], rate=60, labels=jaw.labels, mesh=head_mesh())
    with zipfile.ZipFile(rep.path) as z:
        names = z.namelist()
        assert names[0].endswith(".usdc") and "face_basecolor.png" in names
        with z.open("face_basecolor.png") as fh:
            img = Image.open(fh)
            assert_array_equal(np.asarray(img.convert("RGB")), np.asarray(head_mesh().metadata["mimika_texture"].convert("RGB")))
    assert rep.texture is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.usdz"]  # nothing left beside it


def test_texture_written_beside_and_uvs_face_varying(tmp_path, hand_rig, jaw):
    mesh = head_mesh()
    rep = write_skel(tmp_path / "face.usdc", hand_rig, jaw.positions[:3], rate=60, labels=jaw.labels, mesh=mesh)
    assert rep.texture == tmp_path / "face_basecolor.png" and rep.texture.is_file()
    from pxr import Usd, UsdGeom, UsdShade

    stage = Usd.Stage.Open(str(rep.path))
    prim = stage.GetPrimAtPath("/Face/Head")
    st_pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
    assert st_pv.GetInterpolation() == UsdGeom.Tokens.faceVarying
    uv = mesh.metadata["mimika_uv"]
    assert_array_equal(np.asarray(st_pv.ComputeFlattened()), uv["uv"][uv["uv_faces"].reshape(-1)])
    mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    tex = stage.GetPrimAtPath(f"{mat.GetPath()}/BaseColorTexture")
    assert tex.GetAttribute("inputs:file").Get().resolvedPath == str(rep.texture)
    assert stage.GetPrimAtPath("/Face/Looks").GetTypeName() == "Scope"  # not an untyped def (Maya makes those transforms)


def test_skel_root_extent_bounds_the_skinned_mesh_every_frame(tmp_path, rig, jaw):
    """The SkelRoot's time-sampled extent is the skinned mesh's bounds (UsdSkel's own skinning),
    so a DCC that culls or frames by it sees the moving face; the Mesh keeps its rest extent."""
    from pxr import Usd, UsdGeom

    sl = slice(380, 470, 5)  # the jaw opens: the face leaves its rest bounds
    # with one influence per vertex the file's skinning differs from Eq. 8 by centimetres: the
    # extent must bound what the file skins, not the full six-weight rig
    one = write_skel(tmp_path / "k1.usdc", rig, jaw.positions[sl], rate=12.0, labels=jaw.labels,
                     head_transforms=jaw.head_transforms[sl], max_influences=1)
    assert one.influence_error_max_mm > 5.0
    assert_extents_bound_the_skinned_mesh(one.path, TOL_MM)
    rep = write_skel(tmp_path / "e.usdc", rig, jaw.positions[sl], rate=12.0, labels=jaw.labels, head_transforms=jaw.head_transforms[sl])
    times, P, stage, ext = assert_extents_bound_the_skinned_mesh(rep.path, TOL_MM)
    assert ext.GetNumTimeSamples() == len(times)
    rest = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Head")).GetExtentAttr().Get())
    assert (P.max(axis=1) > rest[1] + 1.0).any(axis=1).any()  # the rest extent alone would miss the face
    cache = UsdGeom.BBoxCache(Usd.TimeCode(times[-1]), [UsdGeom.Tokens.default_])
    box = cache.ComputeWorldBound(stage.GetPrimAtPath("/Face")).ComputeAlignedRange()
    assert (np.asarray(box.GetMin()) <= P[-1].min(axis=0) + TOL_MM).all() and (np.asarray(box.GetMax()) >= P[-1].max(axis=0) - TOL_MM).all()


def test_a_texture_that_cannot_be_written_leaves_no_layer(tmp_path, hand_rig, jaw):
    (tmp_path / "face_basecolor.png").mkdir()  # the texture's path is taken by a folder
    with pytest.raises(Exception) as exc:
        write_skel(tmp_path / "face.usdc", hand_rig, jaw.positions[:3], rate=60, labels=jaw.labels, mesh=head_mesh())
    assert "face_basecolor.png" in str(exc.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face_basecolor.png"]  # no layer pointing at a missing texture


def test_float_rounding_of_a_zero_weight_is_written_as_zero(hand_rig):
    w = hand_rig.weights.copy()
    expressive = np.flatnonzero(~hand_rig.static)
    rows = expressive[:5]
    zero_slot = np.argmin(np.abs(w[rows]), axis=1)
    w[rows, 0] += w[rows, zero_slot] + np.float32(4e-7)  # rows still sum to 1
    w[rows, zero_slot] = -4e-7  # what float rounding makes of a zero
    real = expressive[5]
    w[real, 0] += w[real, 5] + np.float32(0.01)  # a real negative weight stays
    w[real, 5] = -0.01
    idx, sw = skin_weights(dataclasses.replace(hand_rig, weights=w))
    assert not (sw[rows] < 0).any()  # rounding: written as 0
    assert (sw[real] < -NEG_TOL).sum() == (w[real] < -NEG_TOL).sum() > 0  # a real one: written as it is
    assert_allclose(sw.astype(np.float64).sum(axis=1), 1.0, atol=1e-6)


def test_round_trip_joint_names_weights_and_time_samples(tmp_path, rig, jaw):
    sl = slice(100, 400, 3)
    pos, H = jaw.positions[sl], jaw.head_transforms[sl]
    rep = write_skel(tmp_path / "rt.usdc", rig, pos, rate=20.0, labels=jaw.labels, head_transforms=H, start_frame=101)
    c = read_skel(rep.path)
    names, paths = joint_names(rig.labels)
    assert c.joints == paths == rep.joints and c.marker_labels == rig.labels
    idx, w = skin_weights(rig)
    assert_array_equal(c.joint_indices, idx)
    assert_array_equal(c.joint_weights, w)
    assert_array_equal(c.time_codes, 101 + np.arange(len(pos)))
    assert_array_equal(c.translations[:, 1:], pos.astype(np.float32))
    assert_array_equal(c.translations[:, 0], H[:, :3, 3].astype(np.float32))
    assert_allclose(np.abs((c.rotations[:, 0] * quats_from_matrices(H[:, :3, :3])).sum(-1)), 1.0, atol=1e-6)
    assert_array_equal(c.rotations[:, 1:], np.broadcast_to([1, 0, 0, 0], c.rotations[:, 1:].shape))
    assert_array_equal(c.scales, np.ones((rig.n_markers + 1, 3)))
    assert (c.rate, c.meters_per_unit, c.up_axis, c.default_prim) == (20.0, 0.001, "Y", "Face")
    assert_array_equal(c.rest_points, rig.vertices.astype(np.float32))


def test_identity_head_when_no_transforms(tmp_path, hand_rig, jaw):
    rep = write_skel(tmp_path / "id.usda", hand_rig, jaw.positions[:4], rate=60, labels=jaw.labels)
    _, P = skinned_points(rep.path)
    assert_allclose(P, deform(hand_rig, jaw.positions[:4]), rtol=0, atol=TOL_MM)


def test_same_inputs_give_identical_bytes(tmp_path, hand_rig, jaw):
    import time
    mesh = head_mesh()
    for sfx in (".usd", ".usda", ".usdc", ".usdz"):
        out = []
        for run in ("1", "2"):
            out.append(write_skel(tmp_path / run / f"face{sfx}", hand_rig, jaw.positions[:8], rate=60, labels=jaw.labels,
                                  head_transforms=jaw.head_transforms[:8], mesh=mesh))
            if sfx == ".usdz" and run == "1":
                time.sleep(2.1)  # zip entry times have 2 s resolution: the package must not carry the clock
        a, b = out
        assert a.path.read_bytes() == b.path.read_bytes()
        if a.texture is not None:
            assert a.texture.read_bytes() == b.texture.read_bytes()


def test_column_order_by_labels(tmp_path, hand_rig, jaw, rng):
    perm = rng.permutation(len(jaw.labels))
    a = write_skel(tmp_path / "a.usda", hand_rig, jaw.positions[:4], rate=60, labels=jaw.labels)
    b = write_skel(tmp_path / "b.usda", hand_rig, jaw.positions[:4, perm], rate=60, labels=[jaw.labels[i] for i in perm])
    assert_array_equal(skinned_points(a.path)[1], skinned_points(b.path)[1])


def test_inputs_not_mutated(tmp_path, hand_rig, jaw):
    pos = np.array(jaw.positions[:5])
    H = np.array(jaw.head_transforms[:5])
    pos0, H0 = pos.copy(), H.copy()
    write_skel(tmp_path / "a.usdc", hand_rig, pos, rate=60, labels=jaw.labels, head_transforms=H)
    assert_array_equal(pos, pos0)
    assert_array_equal(H, H0)


# ----------------------------------------------------------------------------- bad input
def _bad(tmp_path, hand_rig, jaw, match, name="x.usdc", **kw):
    pos = kw.pop("positions", jaw.positions[:4])
    kw.setdefault("labels", jaw.labels)
    kw.setdefault("rate", 60.0)
    with pytest.raises(ExportError, match=match):
        write_skel(tmp_path / name, hand_rig, pos, **kw)


def test_errors_say_expected_and_got(tmp_path, hand_rig, jaw):
    nan = np.array(jaw.positions[:4])
    nan[2, 5] = np.nan
    shear = np.array(jaw.head_transforms[:4])
    shear[1, 0, 1] += 0.1
    _bad(tmp_path, hand_rig, jaw, r"must end in one of.*got 'x\.fbx'", name="x.fbx")
    _bad(tmp_path, hand_rig, jaw, r"complete.*1 missing.*frame index 2", positions=nan)
    _bad(tmp_path, hand_rig, jaw, r"rigid.*frame index 1", head_transforms=shear)
    _bad(tmp_path, hand_rig, jaw, r"head_transforms must be \(4, 4, 4\), got \(3, 4, 4\)", head_transforms=shear[:3])
    _bad(tmp_path, hand_rig, jaw, r"max_influences must be 1\.\.6, got 7", max_influences=7)
    _bad(tmp_path, hand_rig, jaw, r"point cache has no influences", max_influences=3, point_cache=True)
    _bad(tmp_path, hand_rig, jaw, rf"lack rig markers \['{jaw.labels[0]}'\]", positions=jaw.positions[:4, 1:], labels=jaw.labels[1:])
    _bad(tmp_path, hand_rig, jaw, r"labels must name the 40 position columns, got 41", positions=jaw.positions[:4, 1:])
    _bad(tmp_path, hand_rig, jaw, r"positive number of Hz", rate=0.0)
    assert list(tmp_path.iterdir()) == []  # nothing half written


@pytest.mark.parametrize(
    "camera, match",
    [
        ("front", r"finite \(4, 4\) camera-to-world matrix .*got 'front'"),
        ({"transform": [[1, 2], [3, 4]]}, r"got shape \(2, 2\)"),
        ({"transform": [[1, "a", 0, 0]] * 4}, r"camera-to-world matrix"),
        (np.diag([1.0, 1.0, 1.0, 2.0]), r"last row \(0, 0, 0, 1\).*got last row \[0.0, 0.0, 0.0, 2.0\]"),
        (np.full((4, 4), np.nan), r"non-finite"),
        ({"transform": np.eye(4), "focal_length": 0}, r"focal_length must be a positive finite number \(mm\), got 0"),
        ({"transform": np.eye(4), "horizontal_aperture": "36"}, r"horizontal_aperture must be a positive finite number"),
        ({"transform": np.eye(4), "vertical_aperture": np.inf}, r"vertical_aperture must be a positive finite number"),
        ({"transform": np.eye(4), "clipping_range": 10}, r"clipping_range must be \(near, far\)"),
        ({"transform": np.eye(4), "clipping_range": (100, 10)}, r"0 < near < far.*got \(100, 10\)"),
        ({"transform": np.eye(4), "clipping_range": (0, 10)}, r"0 < near < far"),
        ({"transform": np.eye(4), "clipping_range": (1, "far")}, r"0 < near < far"),
        ({"transform": np.eye(4), "fov": 40}, r"camera keys must be .*got \['fov'\]"),
    ],
)
def test_camera_fields_are_checked_before_anything_is_written(tmp_path, hand_rig, jaw, camera, match):
    _bad(tmp_path, hand_rig, jaw, match, camera=camera)
    assert list(tmp_path.iterdir()) == []


def test_missing_marker_error_names_the_marker(tmp_path, hand_rig, jaw):
    nan = np.array(jaw.positions[:4])
    k = jaw.labels.index("Chin")
    nan[3, k] = np.nan
    _bad(tmp_path, hand_rig, jaw, r"marker 'Chin'", positions=nan)


def test_mesh_that_is_not_the_rigs_is_refused(tmp_path, jaw):
    mesh = head_mesh()
    small = handmade_rig(mesh.vertices[:-1], mesh.faces[:10], jaw.neutral, jaw.labels)
    with pytest.raises(ExportError, match=r"must be the rig's mesh \(8843 vertices, 10 faces\), got 8844 vertices"):
        write_skel(tmp_path / "x.usda", small, jaw.positions[:2], rate=60, labels=jaw.labels, mesh=mesh)


def test_a_mesh_with_the_rigs_faces_but_other_vertices_is_refused(tmp_path, hand_rig, jaw):
    """Same faces, vertices in other units (x 10) or moved: not the rig's mesh, although the
    counts and faces agree (only they were compared); round-off of a re-export passes."""
    import trimesh

    from mimika.render import Renderer
    from mimika.errors import RenderError

    mesh = head_mesh()
    for moved, what in ((mesh.vertices * 10.0, "up to"), (mesh.vertices + [100.0, 0, 0], "up to 100 mm")):
        other = trimesh.Trimesh(moved, mesh.faces, process=False)
        other.metadata.update(mesh.metadata)
        with pytest.raises(ExportError, match=rf"must be the rig's mesh .*got 8844 vertices, {what}"):
            write_skel(tmp_path / "x.usda", hand_rig, jaw.positions[:2], rate=60, labels=jaw.labels, mesh=other)
        with pytest.raises(RenderError, match=rf"mesh must be the rig's .*{what}"):
            Renderer(hand_rig, width=8, height=8, mesh=other)
    assert list(tmp_path.iterdir()) == []
    close = trimesh.Trimesh(mesh.vertices + 1e-4, mesh.faces, process=False)
    close.metadata.update(mesh.metadata)
    write_skel(tmp_path / "ok.usda", hand_rig, jaw.positions[:2], rate=60, labels=jaw.labels, mesh=close)


def test_failed_export_leaves_the_old_file(tmp_path, hand_rig, jaw):
    out = tmp_path / "keep.usda"
    out.write_text("old")
    bad = np.array(jaw.positions[:3])
    bad[0, 0] = np.nan
    with pytest.raises(ExportError):
        write_skel(out, hand_rig, bad, rate=60, labels=jaw.labels)
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["keep.usda"]


# ----------------------------------------------------------------------------- properties
def _rotation(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@given(st.lists(st.integers(-1000, 1000), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 100))
def test_quaternion_round_trip(v):
    q = np.asarray(v, dtype=np.float64) / np.linalg.norm(v)
    q = q if q[0] >= 0 else -q
    R = _rotation(q)
    got = quats_from_matrices(R[None])[0]
    assert_allclose(_rotation(got), R, atol=1e-12)
    assert_allclose(np.abs(got @ q), 1.0, atol=1e-9)


@given(st.lists(st.one_of(st.text(min_size=0, max_size=6), st.sampled_from(["head", "HEAD", "Chin_L2", "chin_l2", "Chin_L2_2"])),
                min_size=1, max_size=12))
def test_joint_names_are_valid_and_unique(labels):
    names, paths = joint_names(labels)
    # unique ignoring case, and none is the root joint's name: Blender keys bones by name, Unreal without case
    folded = [n.casefold() for n in ("head",) + names]
    assert len(set(folded)) == len(folded) == len(labels) + 1
    assert all(Sdf.Path.IsValidIdentifier(n) for n in names)
    assert all(Sdf.Path(p).IsPrimPath() for p in paths) and paths[0] == "head"
    plain = all(lab.isascii() and Sdf.Path.IsValidIdentifier(lab) for lab in labels)
    if plain and len({lab.casefold() for lab in labels + ["head"]}) == len(labels) + 1:
        assert names == tuple(labels)  # nothing to fix: the labels are the names


def test_joint_names_avoid_head_and_case_clashes():
    names, paths = joint_names(["head", "Chin_L2", "chin_l2", "Head"])
    assert names == ("head_2", "Chin_L2", "chin_l2_2", "Head_3")
    assert paths == ("head", "head/head_2", "head/Chin_L2", "head/chin_l2_2", "head/Head_3")


@given(st.integers(1, 6), st.integers(0, 2**31 - 1))
def test_truncation_keeps_largest_and_sums_to_one(n, seed):
    r = np.random.default_rng(seed)
    w = r.normal(size=(50, 6)) * 0.3 + 1 / 6
    w /= w.sum(axis=1, keepdims=True) if (np.abs(w.sum(axis=1)) > 0.2).all() else 1
    w[np.abs(w.sum(axis=1) - 1) > 1e-9] = 1 / 6
    infl = np.tile(np.arange(6), (50, 1))
    static = r.random(50) < 0.2
    w[static] = 0
    ii, wi = truncate_influences(infl, w, static, n)
    assert_allclose(wi[~static].sum(axis=1), 1.0, atol=1e-12)
    assert_array_equal(wi[static], 0.0)
    kept = np.take_along_axis(w, ii, axis=1)
    assert (kept[~static].min(axis=1) >= np.sort(w[~static], axis=1)[:, ::-1][:, n - 1] - 1e-15).all()


@given(st.integers(0, 2**31 - 1), st.integers(1, 5), st.booleans())
def test_usdskel_equals_eq8_on_random_rigs(tmp_path_factory, seed, F, head):
    r = np.random.default_rng(seed)
    M = r.normal(size=(7, 3)) * 40
    V = r.normal(size=(60, 3)) * 40
    rig = handmade_rig(V, np.array([[0, 1, 2]]), M, [f"m{i}" for i in range(7)], static_mm=30.0, negative_every=3)
    pos = M + r.normal(size=(F, 7, 3)) * 5
    H = None
    if head:
        H = np.tile(np.eye(4), (F, 1, 1))
        for f in range(F):
            H[f, :3, :3] = _rotation(r.normal(size=4))
        H[:, :3, 3] = r.normal(size=(F, 3)) * 500
    path = tmp_path_factory.mktemp("prop") / "r.usdc"
    write_skel(path, rig, pos, rate=24, head_transforms=H)
    _, P = skinned_points(path)
    assert_allclose(P, reference(rig, pos, H), rtol=0, atol=TOL_MM)


@pytest.mark.parametrize("point_cache", [False, True])
def test_normals_option(tmp_path, hand_rig, jaw, point_cache):
    from pxr import Usd, UsdGeom


    for normals in (None, True, False):
        rep = write_skel(tmp_path / f"n{normals}.usdc", hand_rig, jaw.positions[:4], rate=60, labels=jaw.labels,
                         head_transforms=jaw.head_transforms[:4], point_cache=point_cache, normals=normals)
        stage = Usd.Stage.Open(str(rep.path))
        attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Head")).GetNormalsAttr()
        # default: per-frame normals in a point cache; none in skeleton mode (rest normals only when asked)
        assert attr.HasAuthoredValue() == (normals is True or (point_cache and normals is None))
        if normals and not point_cache:  # the rest normals, not time-sampled
            assert attr.GetNumTimeSamples() == 0
            rest = np.asarray(attr.Get())
            assert_allclose(np.linalg.norm(rest, axis=1), 1.0, atol=1e-5)
            p0 = hand_rig.vertices
            f = hand_rig.faces
            fn = np.cross(p0[f[:, 1]] - p0[f[:, 0]], p0[f[:, 2]] - p0[f[:, 0]])
            assert (np.einsum("ij,ij->i", rest[f[:, 0]], fn) > 0).mean() > 0.95  # outward, as the faces wind
        if normals is not False and point_cache:
            _, P = skinned_points(rep.path)
            assert attr.GetNumTimeSamples() == 4
            # independent of the writer's helper: area-weighted vertex normals, summed here
            f = hand_rig.faces
            fn = np.cross(P[2][f[:, 1]] - P[2][f[:, 0]], P[2][f[:, 2]] - P[2][f[:, 0]])  # |fn| = 2 area
            want = np.zeros_like(P[2])
            for j in range(3):
                np.add.at(want, f[:, j], fn)
            want /= np.linalg.norm(want, axis=1, keepdims=True)
            assert_allclose(np.asarray(attr.Get(Usd.TimeCode(3))), want, atol=1e-5)


def test_explicit_time_codes_keep_a_stepped_selection_in_time(tmp_path, rig, jaw):
    rows = np.arange(0, 30, 10)
    pos = jaw.positions[rows]
    rep = write_skel(tmp_path / "st.usda", rig, pos, rate=jaw.rate, labels=jaw.labels, time_codes=rows + 1.0)
    c = read_skel(rep.path)
    assert_array_equal(c.time_codes, [1, 11, 21]) and c.rate == jaw.rate
    _, P = skinned_points(rep.path)
    assert_allclose(P, deform(rig, pos[:, rig.order_of(jaw.labels)]), rtol=0, atol=1e-3)
    with pytest.raises(ExportError, match="increasing"):
        write_skel(tmp_path / "bad.usda", rig, pos, rate=jaw.rate, labels=jaw.labels, time_codes=[1, 1, 2])
    assert not (tmp_path / "bad.usda").exists()


def test_a_retarget_result_exports_as_the_cli_does(tmp_path, samples):
    """write_skel(path, r.rig, r): the Retarget's head-space take and head transforms, as
    `mimika export-usd --head-transforms` of the written run; UsdSkel skins it to Eq. 8 + T."""
    from mimika.engine import fill_gaps
    from mimika.engine.retarget import retarget
    from mimika.io import load_fiducial_template, read_layout, read_mesh, read_take

    layout = read_layout(samples / "animface" / "animface41.layout.toml")
    take = read_take(samples / "animface" / "Nose.c3d")
    head = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    r = retarget(fill_gaps(take, layout, max_gap=0.25), layout, head, template=load_fiducial_template())
    rep = write_skel(tmp_path / "r.usdc", r.rig, r)
    assert rep.n_frames == take.n_frames and rep.start_frame == take.first_frame
    times, P = skinned_points(rep.path, time_codes=[1.0, 301.0])
    want = apply_transforms(deform(r.rig, r.take.positions[[0, 300]][:, r.rig.order_of(r.take.labels)]), r.head_transforms[[0, 300]])
    assert_allclose(P, want, atol=TOL_MM)


# found by a mutation review: the suite missed a change here
def test_reflection_head_transform_is_refused():
    from mimika.errors import ExportError
    from mimika.io.usd_skel import check_head_transforms
    with pytest.raises(ExportError, match="rigid"):
        check_head_transforms(np.diag([1.0, 1.0, -1.0, 1.0])[None], 1)


def test_the_texture_written_beside_a_layer_never_overwrites_the_meshs_own(tmp_path):
    """An OBJ whose texture is named <stem>_basecolor.png, exported to <stem>.usda beside it,
    used to have its texture re-encoded over."""
    from mimika.engine import MarkerLayout, Take, build_rig
    from mimika.errors import OutputError
    from mimika.io import read_mesh

    (tmp_path / "g.obj").write_text("mtllib g.mtl\nv 0 0 0\nv 100 0 0\nv 0 100 0\nv 100 100 0\n"
                                    "vt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\nusemtl skin\nf 1/1 2/2 3/3\nf 2/2 4/4 3/3\n")
    (tmp_path / "g.mtl").write_text("newmtl skin\nmap_Kd g_basecolor.png\n")
    Image.new("P", (8, 8), 3).save(tmp_path / "g_basecolor.png")
    before = (tmp_path / "g_basecolor.png").read_bytes()
    mesh = read_mesh(tmp_path / "g.obj", units="mm")
    assert str(tmp_path / "g_basecolor.png") in mesh.metadata["mimika_inputs"]
    labels = ("a", "b", "c", "d")
    rig = build_rig(mesh, dict(zip(labels, mesh.vertices)), MarkerLayout(labels))
    take = Take(rig.labels, rig.rest_markers[None].repeat(2, 0), 30.0)
    with pytest.raises(OutputError, match="would overwrite the input"):
        write_skel(tmp_path / "g.usda", rig, take, mesh=mesh)
    assert (tmp_path / "g_basecolor.png").read_bytes() == before
    assert not (tmp_path / "g.usda").exists()
    write_skel(tmp_path / "out" / "g.usda", rig, take, mesh=mesh)  # elsewhere it is written
    assert (tmp_path / "out" / "g_basecolor.png").is_file()


@pytest.mark.parametrize("name, data", [("e.usda", b""), ("t.usda", b"hello world\n"), ("p.usdc", b"\x89PNG\r\n\x1a\n" + b"0" * 100)])
def test_a_damaged_or_foreign_usd_is_one_export_error_line(tmp_path, name, data):
    """USD raises a Tf.ErrorException holding a multi-line C++ trace; the message it carries is kept."""
    p = tmp_path / name
    p.write_bytes(data)
    for read in (read_skel, skinned_points, validate_usd):
        with pytest.raises(ExportError, match="not a USD file USD can open \\(") as info:
            read(p)
        assert "\n" not in str(info.value) and "pxrInternal" not in str(info.value)


def test_whole_number_arguments_of_write_skel_are_checked(tmp_path, rig, jaw):
    for kw, match in (({"max_influences": 2.5}, "max_influences must be a whole number"),
                      ({"max_influences": "3"}, "max_influences must be a whole number"),
                      ({"start_frame": 1.5}, "start_frame must be a whole frame number")):
        with pytest.raises(ExportError, match=match):
            write_skel(tmp_path / "x.usda", rig, jaw, **kw)
        assert not (tmp_path / "x.usda").exists()


def test_read_skel_contents_are_read_only(tmp_path, hand_rig, jaw):
    """UsdSkelContents is a frozen record; its arrays were writeable, so a check that edited
    them in place (``c.translations -= c.translations[0]``) changed the record it was given."""
    rep = write_skel(tmp_path / "ro.usda", hand_rig, jaw.positions[:3], rate=60, labels=jaw.labels,
                     head_transforms=jaw.head_transforms[:3])
    c = read_skel(rep.path)
    for f in ("joint_indices", "joint_weights", "time_codes", "translations", "rotations", "scales", "rest_points"):
        a = getattr(c, f)
        assert a.size and not a.flags.writeable, f
    before = c.translations.copy()
    with pytest.raises(ValueError, match="read-only"):
        c.translations[...] -= c.translations[0]
    assert_array_equal(c.translations, before)
