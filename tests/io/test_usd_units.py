"""USD exports in cm or m (``stage_units=``, docs/usd.md "Stage units"): every length of the file
in that unit, ``metersPerUnit`` saying so, so that USD's own skinning of the file, scaled back by
``metersPerUnit``, is the mm file's; and a DCC that ignores ``metersPerUnit`` gets its own unit."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from pxr import Gf, Usd, UsdGeom

from mimika.engine import add_neck
from mimika.engine.deform import apply_transforms, deform
from mimika.engine.jaw import fit_jaw
from mimika.engine.neck import pose
from mimika.engine.solve import shape_points
from mimika.errors import ExportError
from mimika.io.usd import STAGE_UNITS, read_skel, skinned_points, usd_summary, validate_usd, write_skel
from mimika.io.usd_shapes import write_blendshapes

from shapes_scene import blendshape_case
from usd_scene import assert_extents_bound_the_skinned_mesh, built_rig, head_mesh, placed_take

TOL_MM = 1e-3  # USD (float32) vs mimika (float64), mm
JAW = ("Chin", "Chin_R1", "Chin_R2", "Chin_L1", "Chin_L2")
SL = slice(0, None, 40)
MM_PER = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


@pytest.fixture(scope="module")
def scene():
    mot = placed_take("Jaw")
    rig = add_neck(built_rig("Jaw"), -30.0, -75.0)  # a body joint and its pivot: lengths in the bind too
    pos, H = mot.positions[SL], mot.head_transforms[SL]
    jaw = fit_jaw(rig, pos, JAW)
    return rig, pos, H, mot.labels, jaw


def test_the_stage_units_and_their_meters_per_unit():
    assert STAGE_UNITS == {"mm": 0.001, "cm": 0.01, "m": 1.0}


@pytest.mark.parametrize("units", ["cm", "m"])
def test_a_skeletal_export_in_other_units_skins_as_the_mm_one(tmp_path, scene, units):
    rig, pos, H, labels, jaw = scene
    cam = np.eye(4)
    cam[:3, 3] = [10.0, 20.0, 600.0]
    camera = {"transform": cam, "focal_length": 85.0, "horizontal_aperture": 36.0, "clipping_range": (10.0, 5000.0)}
    kw = dict(rate=60.0, labels=labels, head_transforms=H, jaw=jaw, markers_as_points=True, camera=camera,
              mesh=head_mesh())
    mm = write_skel(tmp_path / "mm.usdc", rig, pos, **kw)
    other = write_skel(tmp_path / f"{units}.usdc", rig, pos, stage_units=units, **kw)
    assert (mm.stage_units, other.stage_units) == ("mm", units)
    k = MM_PER[units]

    # USD's own skinning, in the file's units, is Eq. 8 + the neck blend's pose, divided by k
    want = pose(rig, deform(rig, pos), H)
    times, P = skinned_points(other.path)
    assert_allclose(P * k, want, rtol=0, atol=TOL_MM)
    times_mm, P_mm = skinned_points(other.path, mm=True)
    assert_array_equal(times_mm, times)
    assert_allclose(P_mm, skinned_points(mm.path, mm=True)[1], rtol=0, atol=TOL_MM)
    assert_extents_bound_the_skinned_mesh(other.path, tol_mm=TOL_MM / k)
    assert validate_usd(other.path) == []

    stage = Usd.Stage.Open(str(other.path))
    assert UsdGeom.GetStageMetersPerUnit(stage) == STAGE_UNITS[units]
    a, b = read_skel(mm.path), read_skel(other.path)
    assert (a.meters_per_unit, b.meters_per_unit) == (0.001, STAGE_UNITS[units])
    assert_allclose(b.rest_points * k, a.rest_points, rtol=1e-6, atol=1e-4)
    assert_allclose(b.translations * k, a.translations, rtol=1e-6, atol=1e-4)
    assert_array_equal(b.rotations, a.rotations)
    assert_allclose(np.array(b.jaw_pivot) * k, jaw.pivot, rtol=1e-12)
    summary = usd_summary(other.path, validate=False)
    assert summary["meters_per_unit"] == STAGE_UNITS[units]
    assert summary["head_travel_mm"] == pytest.approx(usd_summary(mm.path, validate=False)["head_travel_mm"], rel=1e-5)

    # the marker points (capture space) and their width
    mk = UsdGeom.Points(stage.GetPrimAtPath("/Face/Markers"))
    t = Usd.TimeCode(times[3])
    assert_allclose(np.array(mk.GetPointsAttr().Get(t)) * k, apply_transforms(pos[3], H[3]), rtol=0, atol=TOL_MM)
    assert mk.GetWidthsAttr().Get()[0] * k == pytest.approx(4.0)

    # the camera: its position and clipping in the unit, its lens in tenths of it (UsdGeomCamera)
    gc = UsdGeom.Camera(stage.GetPrimAtPath("/Face/Camera")).GetCamera(Usd.TimeCode.Default())
    assert_allclose(np.array(gc.transform)[3, :3] * k, cam[:3, 3], rtol=1e-12)
    assert (gc.clippingRange.min * k, gc.clippingRange.max * k) == pytest.approx((10.0, 5000.0))
    tenth_mm = 0.1 * STAGE_UNITS[units] * 1000.0  # mm per tenth of the stage unit
    assert gc.focalLength * tenth_mm == pytest.approx(85.0)
    assert gc.horizontalAperture * tenth_mm == pytest.approx(36.0)
    stage_mm = Usd.Stage.Open(str(mm.path))
    gc_mm = UsdGeom.Camera(stage_mm.GetPrimAtPath("/Face/Camera")).GetCamera(Usd.TimeCode.Default())
    assert gc_mm.focalLength * 0.1 == pytest.approx(85.0)  # a mm stage: tenths of a mm
    assert gc.GetFieldOfView(Gf.Camera.FOVHorizontal) == pytest.approx(gc_mm.GetFieldOfView(Gf.Camera.FOVHorizontal))


def test_a_point_cache_in_metres(tmp_path, scene):
    rig, pos, H, labels, _ = scene
    rep = write_skel(tmp_path / "pc.usdc", rig, pos, rate=60.0, labels=labels, head_transforms=H, point_cache=True,
                     stage_units="m")
    times, P = skinned_points(rep.path)
    assert_allclose(P * 1000.0, pose(rig, deform(rig, pos), H), rtol=0, atol=TOL_MM)
    stage = Usd.Stage.Open(str(rep.path))
    ext = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Head")).GetExtentAttr()
    E = np.stack([np.asarray(ext.Get(Usd.TimeCode(t))) for t in times])  # the mesh's own, per frame
    assert_allclose(E, np.stack([P.min(axis=1), P.max(axis=1)], axis=1), rtol=0, atol=1e-9)
    assert validate_usd(rep.path) == []


def test_mm_is_the_default_byte_for_byte(tmp_path, scene):
    rig, pos, H, labels, jaw = scene
    a = write_skel(tmp_path / "a.usda", rig, pos, rate=60.0, labels=labels, head_transforms=H, jaw=jaw)
    b = write_skel(tmp_path / "b.usda", rig, pos, rate=60.0, labels=labels, head_transforms=H, jaw=jaw, stage_units="mm")
    assert a.path.read_bytes() == b.path.read_bytes()


@pytest.mark.parametrize("units", ["cm", "m"])
def test_a_blend_shape_export_in_other_units_plays_as_the_mm_one(tmp_path, units):
    shapes, faces, curves, H = blendshape_case()
    mm = write_blendshapes(tmp_path / "mm.usdc", shapes, faces, curves, head_transforms=H)
    other = write_blendshapes(tmp_path / f"{units}.usdc", shapes, faces, curves, head_transforms=H, stage_units=units)
    assert other.stage_units == units
    times, P = skinned_points(other.path)
    ok = ~np.isnan(curves.weights[:, 0])  # skinned_points gives the solved frames
    want = apply_transforms(shape_points(shapes, curves.weights[ok]), H[ok])
    assert_allclose(P * MM_PER[units], want, rtol=0, atol=TOL_MM)
    assert_allclose(skinned_points(other.path, mm=True)[1], skinned_points(mm.path, mm=True)[1], rtol=0, atol=TOL_MM)
    assert_extents_bound_the_skinned_mesh(other.path, tol_mm=TOL_MM / MM_PER[units])
    assert validate_usd(other.path) == []
    assert read_skel(other.path).meters_per_unit == STAGE_UNITS[units]


@pytest.mark.parametrize("units", ["inch", "MM", None, 0.01])
def test_other_units_are_refused_before_anything_is_written(tmp_path, scene, units):
    rig, pos, H, labels, _ = scene
    out = tmp_path / "x.usdc"
    with pytest.raises(ExportError, match=r"^stage_units must be one of \['mm', 'cm', 'm'\], got "):
        write_skel(out, rig, pos, rate=60.0, labels=labels, stage_units=units)
    shapes, faces, curves, _ = blendshape_case()
    with pytest.raises(ExportError, match=r"^stage_units must be one of"):
        write_blendshapes(out, shapes, faces, curves, stage_units=units)
    assert list(tmp_path.iterdir()) == []
