"""Blender (bpy 5.0.1) imports mimika's USD and plays it back as Eq. 8 (METHOD.md §11).

Blender's importer keeps the mesh's vertex order (checked: its rest vertices equal the rig's
in order); where it did not, vertices are matched by nearest rest position. Points are compared
object-local (the importer's Y-up to Z-up rotation and metersPerUnit scale sit on the objects
above the mesh).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial import cKDTree

from mimika.engine.deform import apply_transforms, deform
from mimika.engine.jaw import fit_jaw
from mimika.engine.rigid import umeyama
from mimika.engine.neck import add_neck, pose
from mimika.engine.records import ExampleShapes
from mimika.engine.train import train_rig
from mimika.engine.rig import Rig
from mimika.io.blender import write_blender_script
from mimika.io.usd import write_skel

from usd_scene import built_rig, handmade_rig, head_mesh, placed_take

TOL_MM = 1e-3
FRAMES = slice(0, None, 4)  # 398 of the Jaw take's 1,590 frames


@pytest.fixture(scope="module")
def jaw():
    return placed_take("Jaw")


def match(rest_blender, rest_expected):
    """(n,) index into Blender's vertices for each expected vertex, and how it was found."""
    if rest_blender.shape == rest_expected.shape and np.abs(rest_blender - rest_expected).max() < TOL_MM:
        return np.arange(len(rest_expected)), "order"
    d, idx = cKDTree(rest_blender).query(rest_expected)
    assert d.max() < TOL_MM, f"Blender's vertices do not match the mesh (nearest rest distance up to {d.max():.3g} mm)"
    return idx, "nearest"


def expected(rig, jaw):
    return apply_transforms(deform(rig, jaw.positions[FRAMES]), jaw.head_transforms[FRAMES])


def export(tmp_path, name, rig, jaw, **kw):
    rate = jaw.rate / FRAMES.step
    rep = write_skel(tmp_path / name, rig, jaw.positions[FRAMES], rate=rate, labels=jaw.labels,
                     head_transforms=jaw.head_transforms[FRAMES], mesh=head_mesh(), **kw)
    return rep, rate


def test_blender_skinning_equals_eq8_without_negative_weights(tmp_path, blender, jaw):
    mesh = head_mesh()
    rig = handmade_rig(mesh.vertices, mesh.faces, jaw.neutral, jaw.labels, negative_every=0)
    assert rig.static.any() and not (rig.weights < 0).any()
    rep, rate = export(tmp_path, "skel.usdc", rig, jaw)
    frames, P, rest, info = blender(rep.path, rate)
    idx, how = match(rest, rig.vertices)
    assert how == "order"  # Blender keeps USD's vertex order for this mesh
    assert "ARMATURE" in info["modifiers"] and info["fps"] == pytest.approx(rate)
    assert_array_equal(frames, np.arange(rep.start_frame, rep.end_frame + 1))
    assert_allclose(P[:, idx], expected(rig, jaw), rtol=0, atol=TOL_MM)


def test_blender_clamps_negative_weights_on_the_real_rig(tmp_path, blender, jaw):
    """Blender's vertex groups hold weights in [0, 1]: a negative weight is clamped to 0 and the
    Armature modifier renormalises. So the real rig matches Eq. 8 where no weight is negative,
    and the clamped, renormalised Eq. 8 everywhere (docs/usd.md)."""
    pytest.importorskip("mimika.engine.build")
    rig = built_rig("Jaw")
    neg = (rig.weights < 0).any(axis=1)
    assert neg.any()
    rep, rate = export(tmp_path, "real.usdc", rig, jaw)
    _, P, rest, _ = blender(rep.path, rate)
    idx, _ = match(rest, rig.vertices)
    P = P[:, idx]
    ref = expected(rig, jaw)
    assert_allclose(P[:, ~neg], ref[:, ~neg], rtol=0, atol=TOL_MM)
    w = np.clip(rig.weights.astype(np.float64), 0, None)
    # the head joint's weight (falloff band: 1 - s) is one of the weights Blender renormalises
    s = w.sum(axis=1, keepdims=True) + np.where(rig.static, 0.0, rig.head_weight)[:, None]
    w = np.divide(w, s, out=np.zeros_like(w), where=s > 0)
    clamped = Rig(labels=rig.labels, rest_markers=rig.rest_markers, vertices=rig.vertices, faces=rig.faces,
                  triangles=rig.triangles, owner=rig.owner, influences=rig.influences,
                  weights=w.astype(np.float32), static=rig.static)
    assert_allclose(P, expected(clamped, jaw), rtol=0, atol=TOL_MM)
    assert np.abs(P[:, neg] - ref[:, neg]).max() > 10 * TOL_MM  # what the point cache is for


def test_blender_point_cache_is_exact(tmp_path, blender, jaw):
    pytest.importorskip("mimika.engine.build")
    rig = built_rig("Jaw")
    rep, rate = export(tmp_path, "pc.usdc", rig, jaw, point_cache=True)
    frames, P, rest, info = blender(rep.path, rate)
    ref = expected(rig, jaw)
    idx, how = match(rest, ref[0].astype(np.float32).astype(np.float64))
    assert "MESH_SEQUENCE_CACHE" in info["modifiers"]
    assert_array_equal(frames, np.arange(rep.start_frame, rep.end_frame + 1))
    assert_allclose(P[:, idx], ref, rtol=0, atol=TOL_MM)


def test_blender_plays_a_nonnegative_trained_rig_exactly(tmp_path, blender, jaw, example_deltas):
    """A rig trained on example shapes with nonnegative=True (docs/rig.md) has no weight Blender
    would clamp, so Blender's skinning equals Eq. 8 on every vertex."""
    pytest.importorskip("mimika.engine.build")
    base = built_rig("Jaw")
    shapes = ExampleShapes(base.vertices, example_deltas(base, 10, seed=7), tuple(f"s{i}" for i in range(10)))
    signed = train_rig(base, shapes)
    rig = train_rig(base, shapes, nonnegative=True)
    assert (signed.weights < -1e-3).any() and not (rig.weights < 0).any()
    assert np.abs(rig.weights - base.weights)[rig.expressive].max() > 1e-3
    rep, rate = export(tmp_path, "trained.usdc", rig, jaw)
    _, P, rest, _ = blender(rep.path, rate)
    idx, _ = match(rest, rig.vertices)
    assert_allclose(P[:, idx], expected(rig, jaw), rtol=0, atol=TOL_MM)


def test_blender_plays_the_neck_blends_body_joint(tmp_path, blender, jaw):
    """A rig with a neck blend: Blender's armature (root bone ``body``, then ``head`` and the
    markers) skins the bust as mimika poses it, the body upright while the head turns."""
    mesh = head_mesh()
    rig = add_neck(handmade_rig(mesh.vertices, mesh.faces, jaw.neutral, jaw.labels, negative_every=0), -60.0, -100.0)
    rep, rate = export(tmp_path, "neck.usdc", rig, jaw)
    assert rep.joints[:2] == ("body", "body/head")
    _, P, rest, _ = blender(rep.path, rate)
    idx, _ = match(rest, rig.vertices)
    want = pose(rig, deform(rig, jaw.positions[FRAMES]), jaw.head_transforms[FRAMES])
    assert_allclose(P[:, idx], want, rtol=0, atol=TOL_MM)
    body = rig.body_weight == 1
    assert np.abs(want[:, body] - expected(rig, jaw)[:, body]).max() > 5.0  # the body is not the head's


def test_blender_imports_the_jaw_joint_as_a_bone_that_binds_nothing(tmp_path, blender, jaw):
    """export-usd --jaw-markers: Blender's armature has a bone ``jaw`` with no vertex group; its
    head travels as the head motion takes the jaw joint's origin (the pivot after the jaw's fit),
    and the mesh plays as without the joint."""
    mesh = head_mesh()
    rig = handmade_rig(mesh.vertices, mesh.faces, jaw.neutral, jaw.labels, negative_every=0)
    pos = jaw.positions[FRAMES][:, rig.order_of(jaw.labels)]
    fit = fit_jaw(rig, pos, ("Chin", "Chin_R1", "Chin_R2", "Chin_L1", "Chin_L2"))
    rate = jaw.rate / FRAMES.step
    rep = write_skel(tmp_path / "jaw.usdc", rig, pos, rate=rate, head_transforms=jaw.head_transforms[FRAMES],
                     mesh=head_mesh(), jaw=fit)
    assert rep.joints[-1] == "head/jaw"
    _, P, rest, info = blender(rep.path, rate)
    idx, _ = match(rest, rig.vertices)
    assert_allclose(P[:, idx], expected(rig, jaw), rtol=0, atol=TOL_MM)
    assert "jaw" in info["bones"] and "jaw" not in info["vertex_group_names"]
    H = jaw.head_transforms[FRAMES]
    origin = fit.pivot + fit.translation  # the joint's origin in head space
    want = np.einsum("fij,fj->fi", H[:, :3, :3], origin) + H[:, :3, 3]
    got = info["bone_heads"][:, info["bones"].index("jaw")]
    head = info["bone_heads"][:, info["bones"].index("head")]
    # armature space may carry the importer's axis and unit change: one similarity for every frame
    S = umeyama(want, got)
    assert_allclose(apply_transforms(want, S), got, rtol=0, atol=1e-6 * np.abs(got).max())
    s = np.cbrt(np.linalg.det(S[:3, :3]))
    assert_allclose(np.linalg.norm(head - apply_transforms(H[:, :3, 3], S), axis=1), 0.0, atol=1e-6 * np.abs(got).max())
    rel = np.linalg.norm(got - head, axis=1) / s  # mm: the jaw joint's origin from the head's
    assert np.ptp(rel) > 1.0  # the jaw travels relative to the head


def test_blender_places_a_cm_or_m_export_where_it_places_the_mm_one(tmp_path, blender, jaw):
    """--stage-units: Blender's importer scales by metersPerUnit, so the exports in mm, cm and m
    put the same face at the same place in its world (metres), as mimika's Eq. 8 in mm / 1000;
    and a camera's lens is 85 mm in each (UsdGeomCamera's tenths of a stage unit)."""
    mesh = head_mesh()
    rig = handmade_rig(mesh.vertices, mesh.faces, jaw.neutral, jaw.labels, negative_every=0)
    want = expected(rig, jaw) / 1000.0  # m
    world = {}
    cam = np.eye(4)
    cam[:3, 3] = [0.0, 40.0, 600.0]
    camera = {"transform": cam, "focal_length": 85.0, "horizontal_aperture": 36.0, "clipping_range": (10.0, 5000.0)}
    for units in ("mm", "cm", "m"):
        rep, rate = export(tmp_path, f"in_{units}.usdc", rig, jaw, stage_units=units, camera=camera)
        _, P, rest, info = blender(rep.path, rate)
        # the lens in tenths of the stage unit, as UsdGeomCamera has it: Blender reads 85 mm from each
        (c,) = info["cameras"]
        assert_allclose([c["lens_mm"], c["sensor_width_mm"]], [85.0, 36.0], rtol=1e-5)
        assert_allclose([c["clip_start"], c["clip_end"]], [0.01, 5.0], rtol=1e-5)  # Blender's metres
        idx, _ = match(rest * {"mm": 1.0, "cm": 10.0, "m": 1000.0}[units], rig.vertices)
        M = info["world"]  # (F, 4, 4)
        world[units] = np.einsum("fij,fnj->fni", M[:, :3, :3], P[:, idx]) + M[:, None, :3, 3]
    for units in ("cm", "m"):
        assert_allclose(world[units], world["mm"], rtol=0, atol=TOL_MM / 1000.0)
    # Blender's world is mimika's capture space in metres, turned from Y-up to Z-up: one rotation
    S = umeyama(want.reshape(-1, 3), world["mm"].reshape(-1, 3))
    assert_allclose(np.cbrt(np.linalg.det(S[:3, :3])), 1.0, atol=1e-6)
    assert_allclose(apply_transforms(want.reshape(-1, 3), S), world["mm"].reshape(-1, 3), rtol=0, atol=TOL_MM / 1000.0)


@pytest.mark.parametrize("rate, how", [(60.0, "file"), (59.94, "file"), (60.0, "text")])
def test_the_blender_script_imports_the_export_at_its_rate(tmp_path, jaw, rate, how, run_import_script):
    """export-usd --blender-script: Blender runs the script (moved with its USD to another folder,
    so the relative path is the one used; from a file, or as the Text Editor runs it, under its
    text block's name), the scene plays at the take's rate, not 24 fps, over the export's frames,
    and the skinned mesh is Eq. 8 there."""
    mesh = head_mesh()
    rig = handmade_rig(mesh.vertices, mesh.faces, jaw.neutral, jaw.labels, negative_every=0)
    made = tmp_path / "made"
    rep = write_skel(made / "jaw.usdc", rig, jaw.positions[:40], rate=rate, labels=jaw.labels,
                     head_transforms=jaw.head_transforms[:40], start_frame=101)
    write_blender_script(made / "jaw_blender.py", rep.path, rate=rate, start=rep.start_frame, end=rep.end_frame)
    moved = tmp_path / "shot"
    shutil.copytree(made, moved)
    shutil.rmtree(made)  # the absolute path is gone: the relative one must be used
    P, rest, info = run_import_script(moved / "jaw_blender.py", tmp_path / "dump.npz", 130, how)
    assert info["fps"] / info["fps_base"] == pytest.approx(rate) and info["range"] == [101, 140]
    idx, _ = match(rest, rig.vertices)
    want = apply_transforms(deform(rig, jaw.positions[29]), jaw.head_transforms[29])  # frame 130 = row 29
    assert_allclose(P[idx], want, rtol=0, atol=TOL_MM)
