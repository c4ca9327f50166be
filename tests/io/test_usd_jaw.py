"""A jaw joint in the skeletal USD (docs/usd.md, "Jaw joint"): ``write_skel(jaw=fit_jaw(...))``
adds ``head/jaw`` after the markers, bound at the jaw's pivot. USD's own joint transforms of the
file move the jaw markers' rest positions as the head motion after the jaw's fit does; the skin is
the file without the joint, bit for bit; with a neck blend it hangs under ``body/head``."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from pxr import Usd, UsdSkel
from scipy.spatial.transform import Rotation

from mimika.engine import add_neck, build_rig
from mimika.engine.jaw import fit_jaw
from mimika.engine.solve import shape_points
from mimika.errors import ExportError
from mimika.io.usd import read_skel, skinned_points, usd_summary, validate_usd, write_skel
from mimika.io.usd_shapes import write_blendshapes
from mimika.io.usd_skel import joint_names

from shapes_scene import blendshape_case, ict_face, ict_markers
from usd_scene import built_rig, placed_take

JAW = ("Chin", "Chin_R1", "Chin_R2", "Chin_L1", "Chin_L2")
SL = slice(0, None, 10)  # 159 frames of the Jaw take, the mouth wide open among them


@pytest.fixture(scope="module")
def scene():
    mot = placed_take("Jaw")
    return built_rig("Jaw"), mot.positions[SL], mot.head_transforms[SL], mot.labels


def _jaw_joint_motion(path, jaw_labels, rig):
    """(F, k, 3): the jaw markers' rest positions moved by the jaw joint's skel-space transform
    (UsdSkel.Cache, relative to its bind) at each time code."""
    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Face")), Usd.PrimDefaultPredicate)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Face/Skeleton"))
    query = cache.GetSkelQuery(skel)
    bind = np.array(skel.GetBindTransformsAttr().Get())[-1]
    x = np.c_[rig.rest_markers[[rig.labels.index(lab) for lab in jaw_labels]], np.ones(len(jaw_labels))]
    out = []
    for t in skel.GetPrim().GetStage().GetPrimAtPath("/Face/Animation").GetAttribute("translations").GetTimeSamples():
        S = np.array(query.ComputeJointSkelTransforms(Usd.TimeCode(t)))[-1]
        out.append((x @ np.linalg.inv(bind) @ S)[:, :3])  # Gf matrices act on row vectors
    return np.array(out)


def _want(jaw, rig, H):
    idx = [rig.labels.index(lab) for lab in jaw.labels]
    fit = np.einsum("fij,kj->fki", jaw.transforms[:, :3, :3], rig.rest_markers[idx]) + jaw.transforms[:, None, :3, 3]
    return np.einsum("fij,fkj->fki", H[:, :3, :3], fit) + H[:, None, :3, 3]


@pytest.mark.parametrize("neck", [False, True])
def test_the_jaw_joint_carries_the_fit_and_binds_nothing(tmp_path, scene, neck):
    rig, pos, H, labels = scene
    if neck:
        rig = add_neck(rig, -30.0, -75.0)
    pos = pos[:, rig.order_of(labels)]
    jaw = fit_jaw(rig, pos, JAW)
    plain = write_skel(tmp_path / "plain.usdc", rig, pos, rate=6.0, head_transforms=H)
    rep = write_skel(tmp_path / "jaw.usda", rig, pos, rate=6.0, head_transforms=H, jaw=jaw)
    head = "body/head" if neck else "head"
    assert rep.joints == plain.joints + (f"{head}/jaw",) and rep.n_joints == plain.n_joints + 1
    assert validate_usd(rep.path) == []
    got = _jaw_joint_motion(rep.path, JAW, rig)
    assert_allclose(got, _want(jaw, rig, H), rtol=0, atol=1e-3)  # float32 in the file, mm
    # the jaw opens in this take: the joint moves the chin by centimetres, relative to the head
    assert np.abs(got - _want(fit_jaw(rig, pos[:1].repeat(len(pos), 0), JAW), rig, H)).max() > 10.0
    # the skin is the export without the joint, and no vertex is bound to it
    _, a = skinned_points(plain.path)
    _, b = skinned_points(rep.path)
    assert_array_equal(a, b)
    c = read_skel(rep.path)
    assert c.joint_indices.max() < rep.n_joints - 1
    assert c.jaw_markers == JAW and c.jaw_pivot == pytest.approx(tuple(jaw.pivot), abs=1e-9)
    assert read_skel(plain.path).jaw_markers == () and read_skel(plain.path).jaw_pivot is None
    info = usd_summary(rep.path)
    assert info["jaw_markers"] == list(JAW) and info["joints"] == rig.n_markers + (3 if neck else 2)


def test_a_jaw_joint_is_refused_where_it_cannot_be(tmp_path, scene):
    rig, pos, H, labels = scene
    pos = pos[:, rig.order_of(labels)]
    jaw = fit_jaw(rig, pos, JAW)
    with pytest.raises(ExportError, match="a point cache has none"):
        write_skel(tmp_path / "pc.usdc", rig, pos, rate=6.0, point_cache=True, jaw=jaw)
    with pytest.raises(ExportError, match=rf"jaw must be the fitted jaw motion of the {len(pos) - 1} exported frames"):
        write_skel(tmp_path / "short.usdc", rig, pos[1:], rate=6.0, jaw=jaw)
    holed = pos.copy()
    holed[3, [rig.labels.index(lab) for lab in JAW[:3]]] = np.nan
    with pytest.raises(ExportError, match="every frame with 3 or more jaw markers"):
        write_skel(tmp_path / "nan.usdc", rig, pos, rate=6.0, jaw=fit_jaw(rig, holed, JAW))
    assert not list(tmp_path.iterdir())


def test_a_marker_named_jaw_keeps_its_joint_name_with_and_without_a_jaw_joint():
    names, _ = joint_names(("Jaw", "Chin", "jaw_2"))
    assert names == ("Jaw_2", "Chin", "jaw_2_2")  # never the jaw joint's name, ignoring case


@pytest.mark.parametrize("neck", [False, True])
def test_the_blend_shape_usd_carries_the_jaw_joint_too(tmp_path, neck):
    """write_blendshapes(jaw=): the same joint after the head (and a neck blend's body), UsdSkel's
    joint transforms the head motion after the fit; the blended, skinned mesh as without it."""
    shapes, faces, curves, H = blendshape_case()
    mesh, _, _ = ict_face()
    markers, ids, layout = ict_markers()
    rig = build_rig(mesh, markers, layout, neck=(-136.0, -160.0) if neck else None)
    labels = ("JawR2", "JawR1", "Chin", "JawL1", "JawL2")
    P = shape_points(shapes, np.nan_to_num(curves.weights))[:, ids]
    j = [rig.labels.index(lab) for lab in labels]
    pivot = rig.rest_markers[rig.labels.index("Chin")] + [0.0, 60.0, -90.0]
    R = Rotation.from_euler("x", np.linspace(0.0, 20.0, len(P))[:, None], degrees=True).as_matrix()  # the jaw opens
    P[:, j] = np.einsum("fij,fkj->fki", R, P[:, j] - pivot) + pivot
    jaw = fit_jaw(rig, P, labels, pivot=pivot)
    kw = dict(head_transforms=H, rig=rig)
    plain = write_blendshapes(tmp_path / "plain.usdc", shapes, faces, curves, **kw)
    rep = write_blendshapes(tmp_path / "jaw.usda", shapes, faces, curves, jaw=jaw, **kw)
    assert validate_usd(rep.path) == []
    c = read_skel(rep.path)
    assert c.joints[-1] == ("body/head/jaw" if neck else "head/jaw") and c.jaw_markers == labels
    assert_array_equal(skinned_points(rep.path)[1], skinned_points(plain.path)[1])
    got = _jaw_joint_motion(rep.path, labels, rig)  # every frame: the joints are sampled on all of them
    assert_allclose(got, _want(jaw, rig, H), rtol=0, atol=1e-3)
    assert np.abs(jaw.angles[-1, 0] - 20.0) < 0.5  # it did open
    info = usd_summary(rep.path)
    assert info["jaw_markers"] == list(labels) and info["blend_shapes"] == shapes.n_shapes

