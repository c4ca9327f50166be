"""``mimika export-usd``: a real C3D take and the scanned head, checked by UsdSkel."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.transform import Rotation

from mimika.cli import main
from mimika.engine.deform import apply_transforms, deform
from mimika.engine.jaw import fit_jaw, jaw_text
from mimika.engine.stabilize import stabilize
from mimika.io.c3d import read_c3d
from mimika.io.usd import read_skel, skinned_points, validate_usd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))
from usd_scene import HEAD, LAYOUT, layout, take_files  # noqa: E402

TOL_MM = 1e-3


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A rig file and two C3D takes on the scan: one in head space, one with head motion."""
    d = tmp_path_factory.mktemp("export")
    rig, rig_path, still, moving = take_files(d, slice(0, 300))
    return d, rig, rig_path, still, moving


def test_help():
    with pytest.raises(SystemExit) as exc:
        main(["export-usd", "--help"])
    assert exc.value.code == 0


def test_export_frames_with_texture(files, capsys):
    d, rig, rig_path, still, _ = files
    out = d / "still.usdc"
    assert main(["export-usd", str(still), "--rig", str(rig_path), "-o", str(out), "--mesh", str(HEAD),
                 "--frames", "10:100x3"]) == 0
    assert "wrote" in capsys.readouterr().out
    take = read_c3d(still)
    rows = np.arange(10, 101, 3) - take.first_frame
    c = read_skel(out)
    # a stepped export keeps its timing: the file frame numbers at the capture rate
    assert c.rate == pytest.approx(take.rate)
    assert_array_equal(c.time_codes, np.arange(10, 101, 3))
    _, P = skinned_points(out)
    pos = take.positions[rows][:, rig.order_of(take.labels)]
    assert_allclose(P, deform(rig, pos), rtol=0, atol=TOL_MM)
    assert (d / "still_basecolor.png").is_file() and validate_usd(out) == []


def test_stabilize_puts_head_motion_on_the_root(files):
    d, rig, rig_path, _, moving = files
    out = d / "moving.usda"
    assert main(["export-usd", str(moving), "--rig", str(rig_path), "-o", str(out), "--layout", str(LAYOUT),
                 "--stabilize", "--quiet", "--frames", "x5", "--markers"]) == 0
    head, T = stabilize(read_c3d(moving), layout())
    rows = np.arange(0, head.n_frames, 5)
    pos = head.positions[rows][:, rig.order_of(head.labels)]
    _, P = skinned_points(out)
    assert_allclose(P, apply_transforms(deform(rig, pos), T[rows]), rtol=0, atol=TOL_MM)
    assert np.abs(read_skel(out).translations[:, 0]).max() > 1.0  # the head does move


def test_point_cache_and_max_influences(files, capsys):
    d, rig, rig_path, still, _ = files
    assert main(["export-usd", str(still), "--rig", str(rig_path), "-o", str(d / "pc.usdz"), "--point-cache", "--frames", "1:20"]) == 0
    assert validate_usd(d / "pc.usdz") == []
    assert main(["export-usd", str(still), "--rig", str(rig_path), "-o", str(d / "k3.usdc"), "--max-influences", "3", "--frames", "1:20"]) == 0
    assert "3 influences add max" in capsys.readouterr().out
    assert read_skel(d / "k3.usdc").joint_indices.shape[1] == 3


def test_jaw_markers_add_a_jaw_joint(files, capsys):
    """--jaw-markers: the file's jaw joint carries fit_jaw of the exported frames (relative to the
    head, bound at the pivot); --jaw-pivot turns it about a given point; the summary says so."""
    d, rig, rig_path, _, moving = files
    jaw_labels = ("Chin", "Chin_R1", "Chin_R2", "Chin_L1", "Chin_L2")
    out = d / "jaw.usda"
    args = ["export-usd", str(moving), "--rig", str(rig_path), "--layout", str(LAYOUT), "--stabilize", "--frames", "x3",
            "--jaw-markers", ",".join(jaw_labels)]
    assert main([*args, "-o", str(out)]) == 0
    said = capsys.readouterr().out
    head, T = stabilize(read_c3d(moving), layout())
    rows = np.arange(0, head.n_frames, 3)
    jaw = fit_jaw(rig, head.positions[rows][:, rig.order_of(head.labels)], jaw_labels)
    assert jaw_text(jaw) in said and "jaw joint from 5 markers: pivot (" in said
    c = read_skel(out)
    assert c.joints[-1] == "head/jaw" and c.jaw_markers == jaw_labels and validate_usd(out) == []
    R, t = jaw.local()
    assert_allclose(c.translations[:, -1], t, rtol=0, atol=1e-3)
    q = c.rotations[:, -1].astype(np.float64)  # (w, x, y, z)
    want = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    assert_allclose(np.abs(np.einsum("fi,fi->f", q, want)), 1.0, atol=1e-6)  # the same turn (q or -q)
    assert_allclose(c.translations[:, 0], T[rows, :3, 3], rtol=0, atol=1e-3)  # the head joint as before
    assert main([*args, "-o", str(d / "jaw_at.usdc"), "--jaw-pivot=-5,60,10", "--quiet"]) == 0
    assert read_skel(d / "jaw_at.usdc").jaw_pivot == (-5.0, 60.0, 10.0)
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize("units, mpu", [("cm", 0.01), ("m", 1.0)])
def test_stage_units_write_the_file_in_cm_or_m(files, capsys, units, mpu):
    """--stage-units: the same skinned face in the file's unit (metersPerUnit says which);
    mimika diff --geometry (which reads any metersPerUnit as mm) finds it the mm file's; info
    names the unit."""
    d, rig, rig_path, _, moving = files
    args = ["export-usd", str(moving), "--rig", str(rig_path), "--layout", str(LAYOUT), "--stabilize", "--frames", "x7"]
    assert main([*args, "-o", str(d / "in_mm.usdc"), "--quiet"]) == 0
    out = d / f"in_{units}.usdc"
    assert main([*args, "-o", str(out), "--stage-units", units]) == 0
    assert ", lengths in " + units in capsys.readouterr().out
    c, ref = read_skel(out), read_skel(d / "in_mm.usdc")
    assert (c.meters_per_unit, ref.meters_per_unit) == (mpu, 0.001)
    _, P = skinned_points(out)
    _, P_mm = skinned_points(d / "in_mm.usdc")
    assert_allclose(P * (mpu * 1000.0), P_mm, rtol=0, atol=TOL_MM)
    assert np.abs(P - P_mm).max() > 10.0  # the numbers in the file did change
    assert validate_usd(out) == []
    assert main(["diff", "--geometry", str(d / "in_mm.usdc"), str(out), "--tolerance", "0.001"]) == 0
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    assert f"{mpu:g} m per unit ({units})" in capsys.readouterr().out


def test_stage_units_stay_in_the_summary_with_max_influences(files, capsys):
    """The summary names the unit beside the influence error (the influence error's text had
    replaced it, so a cm file with --max-influences was reported as if in mm)."""
    d, _, rig_path, still, _ = files
    out = d / "k2_cm.usdc"
    assert main(["export-usd", str(still), "--rig", str(rig_path), "-o", str(out), "--max-influences", "2",
                 "--frames", "1:20", "--stage-units", "cm"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert ", lengths in cm, 2 influences add max " in line, line


@pytest.mark.parametrize(
    "extra, message",
    [
        (["-o", "{d}/x.fbx"], "must end in one of"),
        (["-o", "{d}/x.usdc", "--stage-units", "inch"], "argument --stage-units: invalid choice: 'inch' (choose from"),
        (["-o", "{d}/x.usdc", "--jaw-markers", "Chin,Chin_R1"], "expected three or more marker labels joined by commas"),
        (["-o", "{d}/x.usdc", "--jaw-markers", "Chin,Chin_R1,Nope"], "--jaw-markers: jaw markers must be rig markers, got 'Nope'"),
        (["-o", "{d}/x.usdc", "--jaw-pivot", "1,2,3"], "--jaw-pivot places the jaw joint of --jaw-markers; add --jaw-markers"),
        (["-o", "{d}/x.usdc", "--jaw-markers", "Chin,Chin_R1,Chin_L1", "--jaw-pivot", "1,2"], "expected three finite numbers X,Y,Z"),
        (["-o", "{d}/x.usdc", "--jaw-markers", "Chin,Chin_R1,Chin_L1", "--jaw-pivot", "1,2,nan"], "expected three finite numbers X,Y,Z"),
        (["-o", "{d}/x.usdc", "--jaw-markers", "Chin,Chin_R1,Chin_L1", "--jaw-pivot=1e300,0,0"],
         "argument --jaw-pivot: expected three finite numbers X,Y,Z (mm) within 1e+06 mm of the origin"),
        (["-o", "{d}/x.usdc", "--jaw-markers", "Chin,Chin_R1,Chin_L1", "--point-cache"], "a point cache has none"),
        (["-o", "{d}/x.usdc", "--stabilize"], "--stabilize needs --layout"),
        (["-o", "{still}"], "must end in one of"),
        (["-o", "{d}/x.usdc", "--frames", "1:5000"], "must lie within the take's frames 1:300"),
        (["-o", "{d}/head.rig.usda", "--rig", "{d}/missing.npz"], "No such file"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(files, capsys, extra, message):
    d, _, rig_path, still, _ = files
    args = ["export-usd", str(still), "--rig", str(rig_path)] + [a.format(d=d, still=still) for a in extra]
    try:
        code = main(args)
    except SystemExit as exc:  # argparse's own errors (a bad option value) exit from inside main
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and err.startswith("mimika export-usd: error:")


def test_refuses_to_overwrite_an_input(files, capsys):
    d, _, rig_path, still, _ = files
    usd_in = d / "in.usda"
    usd_in.write_text("#usda 1.0\n")
    assert main(["export-usd", str(still), "--rig", str(rig_path), "-o", str(usd_in), "--mesh", str(usd_in)]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert usd_in.read_text() == "#usda 1.0\n"
