"""UsdSkel blend-shape export of solved shape curves (mimika.io.usd_shapes), checked by USD itself.

The case is real (tests/io/shapes_scene.py): six of the ICT face's expressions (9,409 vertices)
as the blendshape rig, a synthetic take of their markers (random weights, frames with no marker
visible) solved by :func:`mimika.engine.solve.solve_shapes`, and random rigid head motion. UsdSkel's own blend
shapes and skinning of the file must give ``shape_points`` then the head transform.
"""

from __future__ import annotations

import dataclasses
import zipfile

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose, assert_array_equal
from PIL import Image
from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdSkel

from mimika.engine.deform import apply_transforms
from mimika.engine.solve import shape_points
from mimika.errors import ExportError
from mimika.io.usd import SHAPE_NAMES_ATTR, read_skel, skinned_points, usd_summary, validate_usd
from mimika.io.usd_shapes import shape_identifiers, usd_weights, write_blendshapes

from shapes_scene import BLIND, EMPTY, F, NAMES, PICK, blendshape_case

TOL_MM = 1e-3  # USD (float32) vs shape_points (float64), mm


@pytest.fixture(scope="module")
def case():
    """(shapes, faces, curves, head transforms): a real solve on the ICT face (shapes_scene)."""
    return blendshape_case()


def solved(curves):
    return ~np.isnan(curves.weights[:, 0])


# ----------------------------------------------------------------------------- UsdSkel = shape_points
@pytest.mark.parametrize("name", ["face.usdc", "face.usda", "face.usdz"])
def test_usdskel_blend_shapes_and_head_equal_shape_points(tmp_path, case, name):
    shapes, faces, curves, H = case
    rep = write_blendshapes(tmp_path / name, shapes, faces, curves, head_transforms=H)
    ok = solved(curves)
    times, P = skinned_points(rep.path)
    assert_array_equal(times, curves.frames[ok])  # the solved frames, by frame number
    ref = apply_transforms(shape_points(shapes, curves.weights[ok]), H[ok])
    assert_allclose(P, ref, rtol=0, atol=TOL_MM)
    assert np.abs(P - ref).max() > 0  # float32 in the file: a real comparison, not the same array
    assert validate_usd(rep.path) == []
    assert (rep.n_frames, rep.n_samples, rep.n_skipped) == (F, F - len(BLIND), len(BLIND))
    assert (rep.start_frame, rep.end_frame, rep.rate, rep.head_motion) == (101, 124, 60.0, True)


def test_without_head_motion_the_points_are_shape_points(tmp_path, case):
    shapes, faces, curves, _ = case
    rep = write_blendshapes(tmp_path / "still.usdc", shapes, faces, curves)
    ok = solved(curves)
    times, P = skinned_points(rep.path, mm=True)
    assert_allclose(P, shape_points(shapes, curves.weights[ok]), rtol=0, atol=TOL_MM)
    assert not rep.head_motion
    info = usd_summary(rep.path)
    assert (info["head_travel_mm"], info["head_turn_deg"]) == (0.0, 0.0)


def test_unsolved_frames_have_no_sample_and_usd_interpolates_them(tmp_path, case):
    shapes, faces, curves, H = case
    rep = write_blendshapes(tmp_path / "gaps.usda", shapes, faces, curves, head_transforms=H)
    stage = Usd.Stage.Open(str(rep.path))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Face/Animation"))
    ok = solved(curves)
    samples = anim.GetBlendShapeWeightsAttr().GetTimeSamples()
    assert_array_equal(samples, curves.frames[ok])  # nothing at 101, 108, 109: neither NaN nor 0
    W = np.array([np.asarray(anim.GetBlendShapeWeightsAttr().Get(t)) for t in samples])
    assert_allclose(W, curves.weights[ok], rtol=0, atol=1e-7)
    # the head motion is known on every frame and is written on every frame
    assert_array_equal(anim.GetTranslationsAttr().GetTimeSamples(), curves.frames)
    # at an unsolved frame USD interpolates the weights (held before the first solved frame)
    blind = curves.frames[list(BLIND)].astype(float)
    _, P = skinned_points(rep.path, blind)
    Wu = usd_weights(curves.weights, curves.frames.astype(float))[list(BLIND)]
    assert_allclose(Wu[0], curves.weights[1])  # frame 101 holds 102's weights
    assert_allclose(Wu[1], (2 * curves.weights[6] + curves.weights[9]) / 3)  # 108: a third of the way 107 -> 110
    assert_allclose(P, apply_transforms(shape_points(shapes, Wu), H[list(BLIND)]), rtol=0, atol=TOL_MM)
    # the SkelRoot's extent at every frame bounds the face as USD plays it
    ext = UsdGeom.Boundable(stage.GetPrimAtPath("/Face")).GetExtentAttr()
    assert_array_equal(ext.GetTimeSamples(), curves.frames)
    _, Pall = skinned_points(rep.path, curves.frames.astype(float))
    E = np.array([np.asarray(ext.Get(float(t))) for t in curves.frames])
    assert_allclose(E[:, 0], Pall.min(axis=1), rtol=0, atol=TOL_MM)
    assert_allclose(E[:, 1], Pall.max(axis=1), rtol=0, atol=TOL_MM)


def test_usd_weights_is_the_public_way_to_see_what_usd_plays():
    """usd_weights (public: docs/usd.md) gives a new array, interpolates and holds as USD does,
    and refuses what it cannot read in one line."""
    W = np.array([[np.nan, np.nan], [0.2, 1.0], [np.nan, np.nan], [0.8, 0.0], [np.nan, np.nan]])
    frames = np.array([10, 11, 12, 14, 15])
    got = usd_weights(W, frames)
    assert_allclose(got, [[0.2, 1.0], [0.2, 1.0], [0.4, 2 / 3], [0.8, 0.0], [0.8, 0.0]])
    solved = W[[1, 3]]
    out = usd_weights(solved, frames[[1, 3]])
    assert_array_equal(out, solved)
    out[0, 0] = 5.0  # the caller's own array
    assert solved[0, 0] == 0.2
    for w, f, message in ((W[:, 0], frames, "must be .F, S. numbers"), (W, frames[:3], "must be .F, S. numbers"),
                          (W, frames[::-1], "increasing"), (W[[0, 2]], frames[:2], "at least one solved"),
                          ([["a", "b"]], [1], "numbers")):
        with pytest.raises(ExportError, match=message):
            usd_weights(w, f)


def test_sparse_blend_shapes_hold_only_the_moved_vertices(tmp_path, case):
    shapes, faces, curves, _ = case
    rep = write_blendshapes(tmp_path / "sparse.usdc", shapes, faces, curves)
    stage = Usd.Stage.Open(str(rep.path))
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Face/Head"))
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert [str(t) for t in targets] == [f"/Face/Head/{n}" for n in rep.shape_names]
    total = 0
    for s, target in enumerate(targets):
        bs = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
        idx = np.asarray(bs.GetPointIndicesAttr().Get())
        off = np.asarray(bs.GetOffsetsAttr().Get()).reshape(-1, 3)
        moved = np.flatnonzero((shapes.deltas[s] != 0).any(axis=1))
        if s == EMPTY:  # moves nothing: one zero offset at vertex 0, so that Blender keeps the shape
            moved = np.array([0])
        assert_array_equal(idx, moved)
        assert_allclose(off, shapes.deltas[s][moved], rtol=1e-6, atol=0)
        assert idx.size < shapes.neutral.shape[0]  # ICT's expressions leave thousands of vertices still
        total += idx.size
    assert_array_equal(np.asarray(UsdSkel.BlendShape(stage.GetPrimAtPath(targets[EMPTY])).GetOffsetsAttr().Get()), 0.0)
    assert (rep.empty_shapes, rep.sparse_points) == (1, total)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Head"))
    assert_allclose(np.asarray(mesh.GetPointsAttr().Get()), shapes.neutral, rtol=0, atol=1e-4)
    assert_array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), faces)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Face/Skeleton"))
    assert list(skel.GetJointsAttr().Get()) == ["head"]
    assert_array_equal(np.asarray(binding.GetJointWeightsPrimvar().Get()), 1.0)
    assert_array_equal(np.asarray(binding.GetJointIndicesPrimvar().Get()), 0)
    assert (UsdGeom.GetStageUpAxis(stage), UsdGeom.GetStageMetersPerUnit(stage)) == ("Y", 0.001)
    assert (stage.GetTimeCodesPerSecond(), stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (60.0, 101.0, 124.0)
    assert stage.GetDefaultPrim().GetPath() == "/Face"


def test_names_become_valid_unique_identifiers_and_the_originals_are_kept(tmp_path, case):
    shapes, faces, curves, _ = case
    rep = write_blendshapes(tmp_path / "names.usda", shapes, faces, curves)
    assert rep.shape_names == ("brow_Down_L", "_innerUp", "eyeBlink_L", "EyeBlink_L_2", "mouth_dimple", "mouthSmile_L")
    assert rep.original_names == NAMES and rep.renamed == 4
    stage = Usd.Stage.Open(str(rep.path))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Face/Animation"))
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Face/Head"))
    assert tuple(anim.GetBlendShapesAttr().Get()) == tuple(binding.GetBlendShapesAttr().Get()) == rep.shape_names
    assert tuple(stage.GetPrimAtPath("/Face/Head").GetAttribute(SHAPE_NAMES_ATTR).Get()) == NAMES
    c = read_skel(rep.path)
    assert (c.blend_shapes, c.shape_names) == (rep.shape_names, NAMES)
    # unique ignoring case, never empty, always valid
    odd = ["", "", "a", "A", "a_2", "1", "é"]
    ids = shape_identifiers(odd)
    assert len({i.casefold() for i in ids}) == len(odd)
    assert all(Sdf.Path.IsValidIdentifier(i) for i in ids)
    assert ids == ("_", "__2", "a", "A_2", "a_2_2", "__3", "__")


def test_summary_counts_the_blend_shapes_and_the_solved_frames(tmp_path, case):
    shapes, faces, curves, H = case
    rep = write_blendshapes(tmp_path / "info.usdc", shapes, faces, curves, head_transforms=H)
    info = usd_summary(rep.path)
    ok = solved(curves)
    assert info["blend_shapes"] == len(PICK)
    assert (info["frames"], info["first_time"], info["last_time"]) == (int(ok.sum()), 102.0, 124.0)
    assert (info["content"], info["written_by_mimika"], info["joints"], info["influences"]) == ("UsdSkel", True, 1, 1)
    assert (info["points"], info["faces"], info["validation"]) == (shapes.neutral.shape[0], faces.shape[0], [])
    T = H[ok, :3, 3]
    assert info["head_travel_mm"] == pytest.approx(np.linalg.norm(T - T[0], axis=1).max(), abs=1e-3)


def test_texture_and_uvs_as_write_skel_writes_them(tmp_path, case):
    shapes, faces, curves, _ = case
    v = shapes.neutral
    uv = ((v[:, :2] - v[:, :2].min(0)) / np.ptp(v[:, :2], axis=0)).astype(np.float32)
    mesh = trimesh.Trimesh(v, faces, process=False)
    mesh.metadata["mimika_uv"] = {"uv": uv, "uv_faces": faces.astype(np.int32)}
    mesh.metadata["mimika_texture"] = Image.new("RGB", (8, 8), (200, 150, 120))
    rep = write_blendshapes(tmp_path / "tex.usda", shapes, faces, curves, mesh=mesh)
    assert rep.texture == tmp_path / "tex_basecolor.png" and rep.texture.is_file()
    assert validate_usd(rep.path) == [] and usd_summary(rep.path)["texture"] == {"asset": "./tex_basecolor.png", "found": True}
    stage = Usd.Stage.Open(str(rep.path))
    prim = stage.GetPrimAtPath("/Face/Head")
    st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    assert_array_equal(np.asarray(st.GetIndices()), faces.reshape(-1))
    assert UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0].GetPath() == "/Face/Looks/Material"
    z = write_blendshapes(tmp_path / "tex.usdz", shapes, faces, curves, mesh=mesh)
    with zipfile.ZipFile(z.path) as zf:
        assert sorted(zf.namelist()) == ["tex.usdc", "tex_basecolor.png"]
    assert validate_usd(z.path) == []
    # a mesh that is not the shapes' is refused
    other = trimesh.Trimesh(v + 1.0, faces, process=False)
    with pytest.raises(ExportError, match="mesh must be the rig's mesh"):
        write_blendshapes(tmp_path / "bad.usda", shapes, faces, curves, mesh=other)


def test_same_input_same_bytes(tmp_path, case):
    shapes, faces, curves, H = case
    a = write_blendshapes(tmp_path / "a.usda", shapes, faces, curves, head_transforms=H)
    b = write_blendshapes(tmp_path / "b.usda", shapes, faces, curves, head_transforms=H)
    assert a.path.read_bytes() == b.path.read_bytes()


# ----------------------------------------------------------------------------- refused, atomically
def _bad(case, what):
    shapes, faces, curves, H = case
    kw = {"shapes": shapes, "faces": faces, "curves": curves, "head_transforms": H}
    W = curves.weights.copy()
    if what == "faces out of range":
        kw["faces"] = faces + 1
    elif what == "faces not triangles":
        kw["faces"] = faces[:, :2]
    elif what == "faces float":
        kw["faces"] = faces.astype(float)
    elif what == "other shapes":
        kw["shapes"] = shapes.subset([0, 1, 2])
    elif what == "renamed curve":
        kw["curves"] = dataclasses.replace(curves, names=("x",) + curves.names[1:])
    elif what == "reordered curves":
        kw["curves"] = dataclasses.replace(curves, names=curves.names[::-1], weights=W[:, ::-1])
    elif what == "partly NaN":
        W[3, 2] = np.nan
        kw["curves"] = dataclasses.replace(curves, weights=W)
    elif what == "inf":
        W[4, 0] = np.inf
        kw["curves"] = dataclasses.replace(curves, weights=W)
    elif what == "all NaN":
        kw["curves"] = dataclasses.replace(curves, weights=np.full_like(W, np.nan))
    elif what == "no rate":
        kw["curves"] = dataclasses.replace(curves, rate=None)
    elif what == "short head transforms":
        kw["head_transforms"] = H[:-1]
    elif what == "NaN head transform":
        H = H.copy()
        H[5, 0, 3] = np.nan
        kw["head_transforms"] = H
    elif what == "scaled head transform":
        H = H.copy()
        H[2, :3, :3] *= 1.1
        kw["head_transforms"] = H
    elif what == "not shapes":
        kw["shapes"] = shapes.deltas
    elif what == "not curves":
        kw["curves"] = W
    return kw


@pytest.mark.parametrize("what, message", [
    ("faces out of range", r"faces must index the shapes' 9409 vertices, got indices 1\.\.9409"),
    ("faces not triangles", r"faces must be \(f, 3\) vertex indices"),
    ("faces float", r"faces must be \(f, 3\) vertex indices \(integers"),
    ("other shapes", r"curves must be of the 3 shapes, got 6 curves"),
    ("renamed curve", r"curves names must equal the shapes' names in order, got 'x' where the shapes have 'brow Down L' \(shape 0\)"),
    ("reordered curves", r"curves names must equal the shapes' names in order"),
    ("partly NaN", r"NaN across a whole frame .* got 1 frames .* frame index 3"),
    ("inf", r"must be finite, or NaN across a whole frame .* frame index 4"),
    ("all NaN", r"curves hold no solved frame \(all 24 are NaN"),
    ("no rate", r"curves must have a rate"),
    ("short head transforms", r"head_transforms must be \(24, 4, 4\), got \(23, 4, 4\)"),
    ("NaN head transform", r"head_transforms must be finite, got NaN/inf at frame index 5"),
    ("scaled head transform", r"head_transforms must be rigid .* at frame index 2"),
    ("not shapes", r"shapes must be ExampleShapes, got ndarray"),
    ("not curves", r"curves must be ShapeCurves"),
])
def test_bad_input_is_one_line_and_leaves_the_file(tmp_path, case, what, message):
    out = tmp_path / "face.usdc"
    out.write_bytes(b"the previous export")
    kw = _bad(case, what)
    with pytest.raises(ExportError, match=message) as exc:
        write_blendshapes(out, kw.pop("shapes"), kw.pop("faces"), kw.pop("curves"), **kw)
    assert "\n" not in str(exc.value)
    assert out.read_bytes() == b"the previous export"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.usdc"]


def test_bad_suffix_is_refused(tmp_path, case):
    shapes, faces, curves, _ = case
    with pytest.raises(ExportError, match=r"USD output must end in one of .*got 'face\.abc'"):
        write_blendshapes(tmp_path / "face.abc", shapes, faces, curves)


def test_a_failure_while_writing_leaves_the_old_file(tmp_path, case):
    """The layer is written to a temporary; the texture beside it then fails to write (not an
    image): the old layer, and no texture and no temporary, are left."""
    shapes, faces, curves, _ = case
    mesh = trimesh.Trimesh(shapes.neutral, faces, process=False)
    mesh.metadata["mimika_uv"] = {"uv": np.zeros((1, 2), np.float32), "uv_faces": np.zeros_like(faces, dtype=np.int32)}
    mesh.metadata["mimika_texture"] = "not an image"
    out = tmp_path / "face.usdc"
    good = write_blendshapes(out, shapes, faces, curves)
    before = out.read_bytes()
    with pytest.raises(ExportError, match="could not write the texture") as exc:
        write_blendshapes(out, shapes, faces, curves, mesh=mesh)
    assert "\n" not in str(exc.value)
    assert out.read_bytes() == before and good.bytes == len(before)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.usdc"]
