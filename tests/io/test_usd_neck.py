"""A rig with a neck blend in USD (docs/usd.md, "Neck blend"): one root joint ``body`` above the
head, and USD's own skinning of the file equal to mimika's pose (Eq. 8, the head, the body)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from pxr import Usd, UsdSkel

from mimika.cli import main
from mimika.engine import add_neck, build_rig, deform, pose
from mimika.engine.solve import shape_points
from mimika.errors import ExportError
from mimika.io.usd import read_skel, skinned_points, usd_summary, validate_usd, write_skel
from mimika.io.usd_shapes import write_blendshapes
from mimika.io.usd_skel import joint_names

from shapes_scene import blendshape_case, ict_face, ict_markers
from usd_scene import assert_extents_bound_the_skinned_mesh, built_rig, handmade_head_rig, head_mesh, placed_take

TOL_MM = 1e-3  # USD (float32) vs mimika (float64), mm
TOP, BOTTOM = -60.0, -100.0  # below the hand-made rig's moving vertices on the scan
SL = slice(0, None, 20)


@pytest.fixture(scope="module")
def jaw():
    return placed_take("Jaw")


@pytest.fixture(scope="module")
def ict_neck_rig():
    """The ICT face's rig with a neck blend below its moving vertices (the blend-shape scene's mesh)."""
    mesh, _, _ = ict_face()
    markers, _, layout = ict_markers()
    return build_rig(mesh, markers, layout, neck=(-136.0, -160.0))


@pytest.fixture(scope="module")
def neck_rig():
    return add_neck(built_rig("Jaw"), -30.0, -75.0)


def reference(rig, positions, H):
    return pose(rig, deform(rig, positions), H)


def test_usdskel_skinning_is_the_pose_with_the_body(tmp_path, neck_rig, jaw):
    """The real rig on the scan, the Jaw take with its head motion: UsdSkel's skinning of the
    file is Eq. 8, the head and the body, every frame; the body differs from the head's motion."""
    pos, H = jaw.positions[SL], jaw.head_transforms[SL]
    rep = write_skel(tmp_path / "neck.usdc", neck_rig, pos, rate=3.0, labels=jaw.labels, head_transforms=H, mesh=head_mesh())
    _, P = skinned_points(rep.path)
    want = reference(neck_rig, pos, H)
    assert_allclose(P, want, rtol=0, atol=TOL_MM)
    body = neck_rig.body_weight == 1
    head_only = np.einsum("fij,nj->fni", H[:, :3, :3], neck_rig.vertices[body]) + H[:, None, :3, 3]
    assert np.abs(P[:, body] - head_only).max() > 10.0  # the body does not follow the head's turn
    assert validate_usd(rep.path) == []


def test_one_root_joint_body_then_head_then_the_markers(tmp_path, neck_rig, jaw):
    pos, H = jaw.positions[SL], jaw.head_transforms[SL]
    rep = write_skel(tmp_path / "j.usda", neck_rig, pos, rate=3.0, labels=jaw.labels, head_transforms=H)
    c = read_skel(rep.path)
    assert c.joints[:2] == ("body", "body/head")
    assert all(j.startswith("body/head/") for j in c.joints[2:]) and len(c.joints) == neck_rig.n_markers + 2
    assert rep.joints == c.joints and rep.n_joints == len(c.joints)
    roots = [j for j in c.joints if "/" not in j]
    assert roots == ["body"]  # one root, as Unreal asks
    # the body translates (no rotation), the head rotates about the pivot (no translation)
    assert_allclose(c.rotations[:, 0], np.broadcast_to([1, 0, 0, 0], c.rotations[:, 0].shape), atol=1e-7)  # (w, x, y, z)
    assert_allclose(c.translations[:, 1], 0.0, atol=0)
    cpiv = neck_rig.neck_pivot
    assert_allclose(c.translations[:, 0], H[:, :3, :3] @ cpiv + H[:, :3, 3], rtol=0, atol=1e-3)
    # static vertices in the band take the head and the body in two slots
    b = neck_rig.body_weight
    band = np.flatnonzero((b > 0) & (b < 1))
    assert_array_equal(c.joint_indices[band, :2], np.tile([1, 0], (band.size, 1)))
    assert_allclose(c.joint_weights[band, 1], b[band], atol=1e-7)
    assert_allclose(c.joint_weights.sum(axis=1), 1.0, atol=1e-6)


@pytest.mark.parametrize("kind", ["skel", "shapes"])
def test_the_rest_pose_composes_to_the_bind_pose(tmp_path, neck_rig, ict_neck_rig, jaw, kind):
    """UsdSkel's rest pose (rest transforms composed down the hierarchy) is the bind pose, so a
    DCC that builds the armature from either puts the body, head and markers in one place."""
    if kind == "skel":
        path = write_skel(tmp_path / "r.usda", neck_rig, jaw.positions[:3], rate=60.0, labels=jaw.labels).path
    else:
        shapes, faces, curves, H = blendshape_case()
        rig = ict_neck_rig
        path = write_blendshapes(tmp_path / "r.usda", shapes, faces, curves, head_transforms=H, rig=rig).path
    stage = Usd.Stage.Open(str(path))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Face/Skeleton"))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    at_rest = np.array(query.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True))
    bind = np.array(skel.GetBindTransformsAttr().Get())
    assert at_rest.shape[0] >= 2
    assert_allclose(at_rest, bind, rtol=0, atol=1e-9)


def test_point_cache_and_extents_carry_the_body(tmp_path, neck_rig, jaw):
    pos, H = jaw.positions[SL], jaw.head_transforms[SL]
    rep = write_skel(tmp_path / "pc.usdc", neck_rig, pos, rate=3.0, labels=jaw.labels, head_transforms=H, point_cache=True)
    _, P = skinned_points(rep.path)
    assert_allclose(P, reference(neck_rig, pos, H), rtol=0, atol=TOL_MM)
    rep = write_skel(tmp_path / "e.usdc", neck_rig, pos, rate=3.0, labels=jaw.labels, head_transforms=H)
    _, P, _, _ = assert_extents_bound_the_skinned_mesh(rep.path, TOL_MM)
    assert_allclose(P, reference(neck_rig, pos, H), rtol=0, atol=TOL_MM)


@pytest.mark.parametrize("n", [2, 4])
def test_fewer_influences_keep_the_head_and_body_slots(tmp_path, jaw, n):
    rig = add_neck(handmade_head_rig("Jaw"), TOP, BOTTOM)
    pos, H = jaw.positions[SL], jaw.head_transforms[SL]
    rep = write_skel(tmp_path / f"k{n}.usdc", rig, pos, rate=3.0, labels=jaw.labels, head_transforms=H, max_influences=n)
    _, P = skinned_points(rep.path)
    static = rig.static
    assert_allclose(P[:, static], reference(rig, pos, H)[:, static], rtol=0, atol=TOL_MM)  # static rows are exact


def test_one_influence_is_refused_with_a_neck(tmp_path, jaw):
    rig = add_neck(handmade_head_rig("Jaw"), TOP, BOTTOM)
    with pytest.raises(ExportError, match="neck blend needs 2 or more influences per vertex .* got 1"):
        write_skel(tmp_path / "k1.usdc", rig, jaw.positions[:3], rate=60.0, labels=jaw.labels, max_influences=1)
    assert not (tmp_path / "k1.usdc").exists()


def test_without_head_motion_the_neck_rig_skins_as_eq8(tmp_path, jaw):
    rig = add_neck(handmade_head_rig("Jaw"), TOP, BOTTOM)
    rep = write_skel(tmp_path / "still.usdc", rig, jaw.positions[:5], rate=60.0, labels=jaw.labels)
    _, P = skinned_points(rep.path)
    assert_allclose(P, deform(rig, jaw.positions[:5]), rtol=0, atol=TOL_MM)
    assert validate_usd(rep.path) == []


def test_a_marker_named_body_gets_the_same_joint_name_with_and_without_a_neck():
    plain, _ = joint_names(["Body", "Chin"])
    names, paths = joint_names(["Body", "Chin"], neck=True)
    assert names == plain and names[0].lower() != "body" and paths[0] == "body"
    assert [p.lower() for p in paths].count("body") == 1


def test_blend_shapes_with_a_neck_rig_skin_as_the_pose(tmp_path, ict_neck_rig):
    """The blend-shape export binds the mesh to the head and the body as the skel export does."""
    shapes, faces, curves, H = blendshape_case()
    rig = ict_neck_rig
    rep = write_blendshapes(tmp_path / "s.usdc", shapes, faces, curves, head_transforms=H, rig=rig)
    ok = ~np.isnan(curves.weights[:, 0])
    _, P = skinned_points(rep.path)
    ref = pose(rig, shape_points(shapes, curves.weights[ok]), H[ok])
    assert_allclose(P, ref, rtol=0, atol=TOL_MM)
    stage = Usd.Stage.Open(str(rep.path))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Face/Skeleton"))
    assert list(skel.GetJointsAttr().Get()) == ["body", "body/head"]
    assert validate_usd(rep.path) == []
    with pytest.raises(ExportError, match="rig must be the Rig of the shapes' mesh"):
        write_blendshapes(tmp_path / "t.usdc", shapes, faces, curves, rig=add_neck(handmade_head_rig("Jaw"), TOP, BOTTOM))
    # a rig without a neck blend is not used, so it is not checked either
    plain = write_blendshapes(tmp_path / "p.usdc", shapes, faces, curves, head_transforms=H, rig=handmade_head_rig("Jaw"))
    alone = write_blendshapes(tmp_path / "q.usdc", shapes, faces, curves, head_transforms=H)
    assert_array_equal(skinned_points(plain.path)[1], skinned_points(alone.path)[1])
    moved = dataclasses.replace(rig, vertices=rig.vertices + [0.0, 50.0, 0.0], provenance={})  # same count, other place
    with pytest.raises(ExportError, match=r"rig must be the Rig of the shapes' mesh .* up to 50 mm"):
        write_blendshapes(tmp_path / "u.usdc", shapes, faces, curves, rig=moved)
    assert not (tmp_path / "t.usdc").exists() and not (tmp_path / "u.usdc").exists()


def test_usd_summary_reads_the_head_turn_off_the_head_joint(tmp_path, neck_rig, jaw):
    pos, H = jaw.positions[SL], jaw.head_transforms[SL]
    a = write_skel(tmp_path / "a.usdc", neck_rig, pos, rate=3.0, labels=jaw.labels, head_transforms=H)
    b = write_skel(tmp_path / "b.usdc", built_rig("Jaw"), pos, rate=3.0, labels=jaw.labels, head_transforms=H)
    sa, sb = usd_summary(a.path), usd_summary(b.path)
    assert sa["head_turn_deg"] > 1.0 and sb["head_travel_mm"] > 1.0
    assert_allclose(sa["head_turn_deg"], sb["head_turn_deg"], rtol=0, atol=1e-3)
    assert_allclose(sa["head_travel_mm"], sb["head_travel_mm"], rtol=0, atol=1e-3)  # the head's t_f, not the pivot's


def test_mimika_info_names_the_body_joint(tmp_path, neck_rig, ict_neck_rig, jaw, capsys):
    rep = write_skel(tmp_path / "i.usdc", neck_rig, jaw.positions[:3], rate=60.0, labels=jaw.labels)
    assert main(["info", str(rep.path)]) == 0
    assert f"{neck_rig.n_markers + 2} (body + head + {neck_rig.n_markers} markers)" in capsys.readouterr().out
    shapes, faces, curves, H = blendshape_case()
    rig = ict_neck_rig
    rep = write_blendshapes(tmp_path / "s.usdc", shapes, faces, curves, head_transforms=H, rig=rig)
    assert main(["info", str(rep.path)]) == 0
    assert "on joint 'head' and the neck blend's 'body'" in capsys.readouterr().out
