"""``mimika solve``: takes solved onto the ICT face's 53 expression shapes, from files, end to end.

A take made from known weights is solved back from its CSV; the real AnimFace Jaw take,
retargeted onto the ICT face, is solved and its curves explain the markers far better than the
neutral does; the curves CSV reads back; bad input is one line and exit 2, and nothing is written.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from mimika.cli import main
from mimika.engine import ExampleShapes, Take, build_rig
from mimika.engine.solve import marker_basis, solve_shapes
from mimika.io import read_take, write_shapes, write_take
from mimika.io.curves import read_curves, write_curves
from mimika.errors import RecordError, ExportError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
from _rigdata import ict_face, ict_markers  # noqa: E402
from _recipes import prepare_recipe  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
JAW = ROOT / "samples" / "animface" / "Jaw.c3d"
LAYOUT = ROOT / "samples" / "animface" / "animface41.layout.toml"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The ICT face as a mesh file, its 53 shapes as a --shapes file, a rig, and a take whose
    weights are known (CSV at 4 decimals, 60 Hz, file frames from 11)."""
    d = tmp_path_factory.mktemp("solve")
    mesh, names, deltas = ict_face()
    markers, _, layout = ict_markers()
    rig = build_rig(mesh, markers, layout)
    rig_path = rig.save(d / "ict.rig.npz")
    shapes = ExampleShapes(mesh.vertices, deltas, names)
    write_shapes(d / "ict.shapes.npz", shapes)
    mesh.export(d / "ict_face.ply")
    A = marker_basis(rig, shapes)
    W = np.zeros((30, len(names)))
    t = np.linspace(0, 1, 30)
    W[:, names.index("jawOpen")] = 0.8 * np.sin(np.pi * t)
    W[:, names.index("mouthSmile_L")] = t
    W[:, names.index("browInnerUp_R")] = 0.5 * t ** 2
    P = rig.rest_markers + (W @ A.T).reshape(30, -1, 3)
    take = write_take(Take(rig.labels, P, 60.0, first_frame=11), d / "known.csv")
    return d, rig, rig_path, shapes, W, take


def test_help_lists_solve(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0 and "solve" in capsys.readouterr().out


def test_known_weights_come_back_from_the_files(files, capsys):
    d, _, rig_path, shapes, W, take = files
    out = d / "known.curves.csv"
    assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o", str(out),
                 "--ridge", "1e-9", "--smooth", "0"]) == 0
    said = capsys.readouterr().out
    assert "solved 30 of 30 frames onto 53 shapes" in said and f"wrote {out}" in said
    c = read_curves(out)
    assert c.names == shapes.names and c.rate == 60.0 and c.first_frame == 11
    assert_allclose(c.weights, W, atol=2e-3)  # the take's CSV keeps 1e-4 mm
    assert_allclose(c.residual, 0.0, atol=1e-3)
    assert_array_equal(c.visible, 40)


def test_the_csv_round_trip_keeps_nan_as_empty_cells(files, tmp_path):
    d, rig, _, shapes, W, take = files
    P = read_take(take).positions.copy()
    P[4] = np.nan
    curves = solve_shapes(rig, shapes, Take(rig.labels, P, 60.0, first_frame=11))
    out = write_curves(curves, tmp_path / "c.csv")
    row = out.read_text().splitlines()[5].split(",")  # header, then frames 11..14, then frame 15
    assert row[0] == "15" and set(row[2:-1]) == {""} and row[-1] == "0"
    back = read_curves(out)
    assert_allclose(back.weights, curves.weights, atol=5e-7)
    assert np.isnan(back.weights[4]).all() and np.isnan(back.residual[4]) and back.visible[4] == 0
    assert_allclose(back.residual, curves.residual, atol=5e-5)


def test_the_real_jaw_take_on_the_ict_face(files, tmp_path, capsys):
    """Retarget the AnimFace Jaw take onto the ICT face, then solve it onto ICT's shapes: the
    curves put the markers far closer to the take than the neutral face does, and the jawOpen
    curve follows the chin marker's drop, the take's expression."""
    d, *_ = files
    rt = tmp_path / "rt"
    assert main(["retarget", str(JAW), "--layout", str(LAYOUT), "--target", str(d / "ict_face.ply"), "--units", "mm",
                 "-o", str(rt), "--quiet"]) == 0
    out = tmp_path / "jaw.csv"
    assert main(["solve", str(rt / "Jaw.c3d"), "--rig", str(rt / "rig.npz"), "--head-transforms",
                 str(rt / "head_transforms.npy"), "--shapes", str(d / "ict.shapes.npz"), "-o", str(out)]) == 0
    capsys.readouterr()
    c = read_curves(out)
    assert c.n_frames == 1590 and np.isfinite(c.weights).all()
    assert (c.weights >= 0).all() and (c.weights <= 1).all()
    # against the neutral: how far the head-space markers are from rest in each frame
    from mimika.engine import Rig, apply_transforms, invert_transforms  # noqa: PLC0415

    take = read_take(rt / "Jaw.c3d")
    rig = Rig.load(rt / "rig.npz", labels=take.labels)
    head = apply_transforms(take.positions, invert_transforms(np.load(rt / "head_transforms.npy")))
    still = np.sqrt(np.mean(np.sum((head[:, rig.order_of(take.labels)] - rig.rest_markers) ** 2, axis=2), axis=1))
    moving = still > 2.0  # frames with expression
    assert moving.sum() > 200
    assert np.mean(c.residual[moving]) < 0.5 * np.mean(still[moving])
    drop = -(head[:, take.index("Chin"), 1] - rig.rest_markers[rig.labels.index("Chin"), 1])  # ICT is y-up
    assert drop.max() > 20.0
    assert np.corrcoef(c.weights[:, c.names.index("jawOpen")], drop)[0, 1] > 0.75


def _code(args) -> int:
    """The CLI's exit status, whether argparse exits or the command returns."""
    try:
        return main(args)
    except SystemExit as exc:
        return exc.code


@pytest.mark.parametrize("extra,msg", [
    (["--bounds", "1:0"], "expected LO:HI with LO < HI"),
    (["--bounds=1e300:inf"], "the weight bounds must allow a weight within 1e+06 of 0"),
    (["--shape-bounds", "jawOpen=1e30:inf"], "shape bounds 'jawOpen' must allow a weight within 1e+06 of 0"),
    (["--bounds", "0:x"], "expected LO:HI with LO < HI"),
    (["--ridge", "0"], "ridge must be"),
    (["--ridge", "1e-320"], "ridge must be from 1e-12 to 1e+12, got 1e-320"),  # an OverflowError traceback before
    (["--smooth", "1e20"], "smooth must be at most 1e+12, got 1e+20"),  # LinAlgError before
    (["--sparsity", "1.7e308"], "sparsity must be at most 1e+12"),  # NaN curves before
    (["--marker-weight", "*=1e-320"], "marker weight '*' must be 0 or from 1e-12 to 1e+12, got 1e-320"),  # ran for ever
    (["--shape-ridge", "jawOpen=1e-320"], "shape ridge 'jawOpen' must be from 1e-12 to 1e+12"),
    (["--sparsity", "0.1", "--bounds=-1:1"], "needs lower >= 0"),
    (["--layout", str(LAYOUT)], "add --stabilize"),
    (["--exclude", "eyelook*"], "exclude pattern 'eyelook*' matches none of the 53 shapes"),
    (["--marker-weight", "Chin"], "expected LABEL=WEIGHT"),
    (["--marker-weight", "Chin=-1"], "expected LABEL=WEIGHT"),
    (["--marker-weight", "Nope*=1"], "marker weight pattern 'Nope*' matches none of the rig's 40 markers"),
    (["--shape-bounds", "jawOpen"], "expected SHAPE=LO:HI with LO < HI"),
    (["--shape-bounds", "jawOpen=1:0"], "expected SHAPE=LO:HI with LO < HI"),
    (["--shape-bounds", "jaw_*=0:1"], "shape bounds pattern 'jaw_*' matches none of the 53 shapes"),
    (["--shape-ridge", "jawOpen=0"], "expected SHAPE=RIDGE with a ridge > 0"),
    (["--shape-ridge", "jaw_*=0.1"], "shape ridge pattern 'jaw_*' matches none of the 53 shapes"),
    (["--sparsity", "0.1", "--shape-bounds", "jawLeft=-1:1"], "needs every lower bound >= 0, got 'jawLeft' bounded -1:1"),
    (["--exclusive", "jawLeft"], "expected two or more shape names or patterns joined by commas"),
    (["--exclusive", "jawLeft,"], "expected two or more shape names or patterns joined by commas"),
    (["--exclusive", "jawLeft,jawRigth"], "exclusive pattern 'jawRigth' matches none of the 53 shapes"),
    (["--exclusive", "jawOpen,jawLeft", "--shape-bounds", "jawOpen=0.2:1"],
     "exclusive shapes must be allowed weight 0 (the losers of a frame are held there), got 'jawOpen' bounded 0.2:1"),
])
def test_bad_options_are_one_line(files, tmp_path, capsys, extra, msg):
    d, _, rig_path, _, _, take = files
    out = tmp_path / "c.csv"
    assert _code(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_bad_files_are_one_line_and_write_nothing(files, tmp_path, capsys):
    d, _, rig_path, _, _, take = files
    shapes = str(d / "ict.shapes.npz")
    other = tmp_path / "other.shapes.npz"
    np.savez(other, neutral=np.zeros((10, 3)), deltas=np.ones((1, 10, 3)))
    cases = [
        (["-o", str(tmp_path / "c.txt")], "must end in .csv"),
        (["-o", str(tmp_path / "c.csv"), "--usd", str(tmp_path / "c.abc")], "--usd must end in"),
        (["-o", str(tmp_path / "c.csv"), "--mesh", str(tmp_path / "m.ply")], "add --usd"),
        (["-o", str(tmp_path / "c.csv"), "--stage-units", "cm"], "--stage-units sets the length unit of the --usd file; add --usd"),
        (["-o", str(take)], "overwrite"),
        (["-o", str(tmp_path / "c.csv"), "--shapes", str(other)], "the example shapes must have the rig mesh's"),
        (["-o", str(tmp_path / "c.csv"), "--head-transforms", str(tmp_path / "none.npy")], "none.npy"),
    ]
    for extra, msg in cases:
        args = ["solve", str(take), "--rig", str(rig_path), "--shapes", shapes, *extra]
        assert main(args) == 2, extra
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1, (extra, err)
    assert not (tmp_path / "c.csv").exists() and not (tmp_path / "c.txt").exists()


def test_read_curves_refuses_other_files(tmp_path):
    cases = {
        "empty.csv": ("", "empty file"),
        "take.csv": ("Frame,Time_s,A_X,A_Y,A_Z\n1,0,1,2,3\n", "expected a header"),
        "ragged.csv": ("Frame,Time_s,a,Residual_mm,Markers\n1,0,0.5,0.1\n", "cells in every row"),
        "text.csv": ("Frame,Time_s,a,Residual_mm,Markers\n1,0,x,0.1,3\n", "numbers in every cell"),
        "skip.csv": ("Frame,Time_s,a,Residual_mm,Markers\n1,0,0.5,0.1,3\n3,0.1,0.5,0.1,3\n", "count up by one"),
        "dup.csv": ("Frame,Time_s,a,a,Residual_mm,Markers\n1,0,0.5,0.5,0.1,3\n", "dup.csv: shape names"),
    }
    for name, (text, msg) in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(RecordError, match=msg):
            read_curves(tmp_path / name)
    with pytest.raises(ExportError, match="CSV shape names"):
        write_curves(solve_shapes(*_tiny()), tmp_path / "bad.csv")
    rig, shapes, rest = _tiny()
    padded = ExampleShapes(shapes.neutral, shapes.deltas, ("jawOpen ", "b"))  # a CSV reader would strip it
    with pytest.raises(ExportError, match="leading and trailing spaces"):
        write_curves(solve_shapes(rig, padded, rest), tmp_path / "bad.csv")


def test_stabilize_gaps_fail_the_usd_before_the_work_and_are_counted(files, tmp_path, capsys):
    """--stabilize with the rigid markers missing on some frames: those frames have no head pose.
    The curves leave them unsolved and say why; --usd (whose head joint needs a pose on every
    frame) is refused in one line that names the frames, before any solve."""
    d, rig, rig_path, _, _, take = files
    t = read_take(take)
    P = t.positions.copy()
    rigid = [0, 1, 2, 3]  # any four markers serve as the layout's rigid group here
    P[5:8, :4] = np.nan
    gap = write_take(t.replace(positions=P), tmp_path / "gap.csv")
    args = ["solve", str(gap), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "--stabilize",
            "--layout", str(tmp_path / "l.toml")]
    from mimika.io import format_layout  # noqa: PLC0415

    (tmp_path / "l.toml").write_text(format_layout(_layout_with_rigid(t.labels, rigid)))
    assert main([*args, "-o", str(tmp_path / "c.csv"), "--usd", str(tmp_path / "c.usdc")]) == 2
    err = capsys.readouterr().err.strip()
    assert "head stabilisation failed on 3 frames (first: file frame 16)" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "c.csv").exists() and not (tmp_path / "c.usdc").exists()
    assert main([*args, "-o", str(tmp_path / "c.csv")]) == 0
    assert "3 frames had no visible marker (3 of them where --stabilize found no head pose)" in capsys.readouterr().out
    assert np.isnan(read_curves(tmp_path / "c.csv").weights[5:8]).all()


def _layout_with_rigid(labels, rigid):
    from mimika.engine import MarkerLayout  # noqa: PLC0415

    return MarkerLayout(labels=tuple(labels), groups={"rigid": tuple(labels[i] for i in rigid)}, name="gap")


def _tiny():
    mesh, names, deltas = ict_face()
    markers, _, layout = ict_markers()
    rig = build_rig(mesh, markers, layout)
    shapes = ExampleShapes(mesh.vertices, deltas[:2], ("a,b", "Frame"))
    return rig, shapes, rig.rest_markers


def test_exclude_holds_shapes_at_zero(files, tmp_path, capsys):
    d, _, rig_path, shapes, W, take = files
    out = tmp_path / "c.csv"
    assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o", str(out),
                 "--exclude", "eyeLook*", "--exclude", "browInnerUp_R", "--ridge", "1e-9", "--smooth", "0"]) == 0
    assert "9 excluded at 0" in capsys.readouterr().out
    c = read_curves(out)
    off = [i for i, n in enumerate(c.names) if n.startswith("eyeLook") or n == "browInnerUp_R"]
    assert_array_equal(c.weights[:, off], 0.0)
    keep = [i for i in range(len(c.names)) if i not in off]
    # the take moved browInnerUp_R: without it the others cannot explain the markers exactly
    assert c.residual.max() > 1e-2
    assert_allclose(c.weights[:, [c.names.index("jawOpen"), c.names.index("mouthSmile_L")]],
                    W[:, [shapes.names.index("jawOpen"), shapes.names.index("mouthSmile_L")]], atol=0.1)
    assert len(keep) == 44


def test_marker_weights_from_the_command(files, tmp_path, capsys):
    """--marker-weight L=0 on three markers is those markers missing (with a negligible ridge)."""
    d, rig, rig_path, shapes, _, take = files
    args = ["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "--ridge", "1e-9", "--smooth", "0"]
    drop = rig.labels[:3]
    assert main([*args, "-o", str(tmp_path / "w.csv"), *(f"--marker-weight={lab}=0" for lab in drop)]) == 0
    assert "3 markers reweighted" in capsys.readouterr().out
    t = read_take(take)
    P = t.positions.copy()
    P[:, [t.index(lab) for lab in drop]] = np.nan
    gone = write_take(t.replace(positions=P), tmp_path / "gone.csv")
    assert main([*args[:1], str(gone), *args[2:], "-o", str(tmp_path / "g.csv"), "--quiet"]) == 0
    a, b = read_curves(tmp_path / "w.csv"), read_curves(tmp_path / "g.csv")
    assert_allclose(a.weights, b.weights, atol=1e-5)
    assert_array_equal(a.visible, 37)


def test_shape_bounds_from_the_command(files, tmp_path, capsys):
    """--shape-bounds gives some shapes their own range; the rest keep --bounds; later ones win."""
    d, rig, rig_path, shapes, _, take = files
    out = tmp_path / "b.csv"
    assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o", str(out),
                 "--shape-bounds", "jaw*=0:0.2", "--shape-bounds", "jawLeft=-1:1", "--bounds", "0:0.9"]) == 0
    assert "bounds 0:0.9, 4 with own bounds)" in capsys.readouterr().out  # jawOpen, jawForward, jawLeft, jawRight
    c = read_curves(out)
    want = solve_shapes(rig, shapes, read_take(take), upper=0.9, shape_bounds={"jaw*": (0, 0.2), "jawLeft": (-1, 1)})
    assert_allclose(c.weights, want.weights, atol=1e-6)  # the CSV's 6 decimals
    jaw = [i for i, n in enumerate(c.names) if n.startswith("jaw") and n != "jawLeft"]
    assert c.weights[:, jaw].max() <= 0.2 and c.weights.max() <= 0.9


def test_shape_ridge_from_the_command(files, tmp_path, capsys):
    """--shape-ridge gives some shapes their own ridge: the weights of solve_shapes(shape_ridge=...),
    later ones win, and the summary counts them."""
    d, rig, rig_path, shapes, _, take = files
    out = tmp_path / "r.csv"
    assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o", str(out),
                 "--shape-ridge", "mouth*=0.05", "--shape-ridge", "mouthSmile_L=0.5"]) == 0
    n = sum(name.startswith("mouth") for name in shapes.names)
    assert f"bounds 0:1, {n} with own ridge)" in capsys.readouterr().out
    want = solve_shapes(rig, shapes, read_take(take), shape_ridge={"mouth*": 0.05, "mouthSmile_L": 0.5})
    assert_allclose(read_curves(out).weights, want.weights, atol=1e-6)  # the CSV's 6 decimals
    assert want.parameters["shape_ridge"]["mouthSmile_L"] == 0.5
    plain = solve_shapes(rig, shapes, read_take(take))
    assert np.abs(plain.weights - want.weights).max() > 1e-3


def test_exclusive_groups_from_the_command(files, tmp_path, capsys):
    """--exclusive A,B: the weights of solve_shapes(exclusive=...), and the summary says how many
    weights the groups held at 0."""
    d, rig, rig_path, shapes, W, take = files
    noisy = read_take(take)
    noisy = noisy.replace(positions=noisy.positions + np.random.default_rng(3).normal(0, 0.6, noisy.positions.shape))
    src = write_take(noisy, tmp_path / "noisy.csv")
    out = tmp_path / "x.csv"
    groups = [("jawLeft", "jawRight"), ("mouthSmile_L", "mouthFrown_L", "mouthDimple_L")]
    assert main(["solve", str(src), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o", str(out),
                 "--exclusive", "jawLeft,jawRight", "--exclusive", "mouthSmile_L, mouthFrown_L,mouthDimple_L"]) == 0
    text = capsys.readouterr().out
    want = solve_shapes(rig, shapes, read_take(src), exclusive=groups)
    assert want.solver["exclusive_held"] > 0
    assert "bounds 0:1, 2 exclusive groups)" in text
    assert (f"exclusive groups: {want.solver['exclusive_held']} frame-shape weights held at 0 where a group mixed its "
            f"shapes ({want.solver['exclusive_rounds']} round") in text
    c = read_curves(out)
    assert_allclose(c.weights, want.weights, atol=1e-6)  # the CSV's 6 decimals
    for g in groups:
        assert ((c.weights[:, [c.names.index(n) for n in g]] != 0).sum(axis=1) <= 1).all()


def test_usd_blend_shapes_from_the_command(files, tmp_path, capsys):
    """--usd writes UsdSkel blend shapes whose points, as UsdSkel computes them, are the shapes
    blended by the written curves; mimika info names them and mimika diff compares them."""
    from mimika.engine.solve import shape_points  # noqa: PLC0415
    from mimika.io.usd import skinned_points, validate_usd  # noqa: PLC0415

    d, _, rig_path, shapes, _, take = files
    out, usd = tmp_path / "c.csv", tmp_path / "shapes.usdc"
    assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o", str(out),
                 "--usd", str(usd), "--smooth", "0.5"]) == 0
    assert f"wrote {usd}" in capsys.readouterr().out
    c = read_curves(out)
    times, P = skinned_points(usd, mm=True)
    assert_array_equal(times, c.frames)
    assert_allclose(P, shape_points(shapes, c.weights), atol=1e-3)  # the CSV's 6 decimals against USD's floats
    assert validate_usd(usd) == []
    assert main(["info", str(usd)]) == 0
    assert "blend shapes" in capsys.readouterr().out
    again = tmp_path / "again.usdc"
    assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o",
                 str(tmp_path / "again.csv"), "--usd", str(again), "--smooth", "0.5", "--quiet"]) == 0
    assert main(["diff", "--geometry", str(usd), str(again)]) == 0
    in_m = tmp_path / "in_m.usdc"  # --stage-units: the same face, its lengths in metres
    assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o",
                 str(tmp_path / "m.csv"), "--usd", str(in_m), "--smooth", "0.5", "--stage-units", "m"]) == 0
    assert f"wrote {in_m} (lengths in m)" in capsys.readouterr().out
    assert_allclose(skinned_points(in_m)[1] * 1000.0, P, rtol=0, atol=1e-3)
    assert main(["diff", "--geometry", str(usd), str(in_m), "--tolerance", "0.001"]) == 0
    py = tmp_path / "shapes_blender.py"
    assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o",
                 str(tmp_path / "b.csv"), "--usd", str(tmp_path / "b.usdc"), "--blender-script", str(py)]) == 0
    assert f"wrote {py} (blender --python {py}: imports b.usdc at " in capsys.readouterr().out
    text = py.read_text()
    assert "USD = 'b.usdc'" in text and f"FRAME_START, FRAME_END = {int(c.frames[0])}, {int(c.frames[-1])}" in text
    for extra, needle in ((["--blender-script", str(tmp_path / "x.py")], "--blender-script imports the --usd file into Blender; add --usd"),
                          (["--usd", str(tmp_path / "x.usdc"), "--blender-script", str(tmp_path / "x.txt")],
                           "--blender-script must name a .py file")):
        assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o",
                     str(tmp_path / "x.csv"), *extra]) == 2
        assert needle in capsys.readouterr().err
        assert not (tmp_path / "x.csv").exists()


def test_jaw_markers_add_a_jaw_joint_to_the_blend_shape_usd(files, tmp_path, capsys):
    """solve --usd --jaw-markers: the blend-shape USD gets the jaw joint of fit_jaw on the take (the
    known take opens the jaw by jawOpen), the mesh as without it; without --usd it is refused."""
    from mimika.engine.jaw import fit_jaw, jaw_text  # noqa: PLC0415
    from mimika.io.usd import read_skel, skinned_points  # noqa: PLC0415

    d, rig, rig_path, _, _, take = files
    jaw_labels = ("JawR2", "JawR1", "Chin", "JawL1", "JawL2")
    args = ["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz")]
    assert main([*args, "-o", str(tmp_path / "a.csv"), "--usd", str(tmp_path / "a.usdc"), "--quiet"]) == 0
    assert main([*args, "-o", str(tmp_path / "j.csv"), "--usd", str(tmp_path / "j.usdc"),
                 "--jaw-markers", ",".join(jaw_labels)]) == 0
    t = read_take(take)
    jaw = fit_jaw(rig, t.positions[:, rig.order_of(t.labels)], jaw_labels)
    assert jaw_text(jaw) in capsys.readouterr().out and jaw.summary["open_max_deg"] > 3.0
    c = read_skel(tmp_path / "j.usdc")
    assert c.joints == ("head", "head/jaw") and c.jaw_markers == jaw_labels
    assert_allclose(c.translations[:, 1], jaw.pivot + jaw.translation, rtol=0, atol=1e-3)
    assert_array_equal(skinned_points(tmp_path / "j.usdc")[1], skinned_points(tmp_path / "a.usdc")[1])
    for extra, needle in ((["--jaw-markers", "Chin,JawL1,JawR1"], "--jaw-markers adds a jaw joint to the --usd file; add --usd"),
                          (["--usd", str(tmp_path / "x.usdc"), "--jaw-pivot", "0,0,0"], "--jaw-pivot places the jaw joint"),
                          (["--usd", str(tmp_path / "x.usdc"), "--jaw-markers", "Chin,JawL1,Nope"],
                           "--jaw-markers: jaw markers must be rig markers, got 'Nope'")):
        assert _code([*args, "-o", str(tmp_path / "x.csv"), *extra]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1
        assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.usdc").exists()


def test_the_blend_shape_usd_records_what_solved_it(files, tmp_path, capsys):
    """The blend-shape USD keeps the curves' parameters (mimika:solveParameters, JSON): usd_summary
    gives them back as solve_shapes made them, and mimika info prints them as solve does."""
    import json  # noqa: PLC0415

    from mimika.io.usd import usd_summary  # noqa: PLC0415

    d, rig, rig_path, shapes, _, take = files
    usd = tmp_path / "s.usda"
    assert main(["solve", str(take), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "-o", str(tmp_path / "s.csv"),
                 "--usd", str(usd), "--smooth", "0.5", "--exclude", "eyeLook*", "--calibrate-frame", "11:12", "--quiet"]) == 0
    want = solve_shapes(rig, shapes, read_take(take), smooth=0.5, exclude=["eyeLook*"], neutral=(11, 12)).parameters
    got = usd_summary(usd, validate=False)["solve_parameters"]
    assert got == json.loads(json.dumps(dict(want)))
    assert main(["info", str(usd)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("solved with"))
    assert "ridge 0.001, smooth 0.5, sparsity 0, bounds 0:1, 8 excluded at 0; calibrated on frames 11:12: its markers sit" in line
    # a file without them (an older export, or edited by hand) just has no such line
    text = usd.read_text().replace("mimika:solveParameters", "mimika:somethingElse")
    (tmp_path / "old.usda").write_text(text)
    assert usd_summary(tmp_path / "old.usda", validate=False)["solve_parameters"] is None


def test_the_ict_solve_recipe_in_solve_md_runs_as_written(tmp_path, monkeypatch, capsys):
    """docs/solve.md's 'Try it on the bundled ICT face': the Python block and both commands, as
    they are in the doc, from the repository root's paths."""
    for argv in prepare_recipe("solve.md", "ict-solve-recipe", tmp_path, monkeypatch):
        assert main(argv[1:]) == 0, argv
    out = capsys.readouterr().out
    assert "solved 1590 of 1590 frames onto 53 shapes" in out
    c = read_curves(tmp_path / "out" / "ict" / "jaw.curves.csv")
    assert c.n_frames == 1590
    # the USD carries the run's head motion: UsdSkel's points are the blended shapes, then T
    from mimika.engine import apply_transforms  # noqa: PLC0415
    from mimika.engine.solve import shape_points  # noqa: PLC0415
    from mimika.io import read_shapes  # noqa: PLC0415
    from mimika.io.usd import skinned_points  # noqa: PLC0415

    T = np.load(tmp_path / "out" / "ict" / "head_transforms.npy")
    rows = np.array([0, 441, 1210])
    _, P = skinned_points(tmp_path / "out" / "ict" / "jaw.shapes.usdc", time_codes=(rows + 1).astype(float), mm=True)
    want = apply_transforms(shape_points(read_shapes(tmp_path / "ict_face.shapes.npz"), c.weights[rows]), T[rows])
    assert_allclose(P, want, atol=1e-3)
    assert np.abs(T[rows, :3, 3]).max() > 1.0  # there is head motion to carry


def test_info_reads_a_curves_csv(files, tmp_path, capsys):
    import json  # noqa: PLC0415

    d, rig, _, shapes, W, take = files
    P = read_take(take).positions.copy()
    P[2] = np.nan
    curves = solve_shapes(rig, shapes, Take(rig.labels, P, 60.0, first_frame=11))
    out = write_curves(curves, tmp_path / "c.csv")
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "shape weight curves" in text and "30 (11..40), 29 solved" in text and "60 Hz" in text
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "curves" and info["shapes"] == 53 and info["solved_frames"] == 29
    ok = np.isfinite(curves.residual)
    assert_allclose(info["residual_rms_mm"], np.sqrt(np.mean(curves.residual[ok] ** 2)), atol=1e-4)
    assert_allclose(info["peak_weights"]["mouthSmile_L"], np.nanmax(curves.weights[:, shapes.names.index("mouthSmile_L")]), atol=1e-6)
    # a take CSV is still a take
    assert main(["info", str(take)]) == 0 and "markers" in capsys.readouterr().out


def test_calibrate_frame_takes_the_actors_neutral_as_the_shapes_zero(files, tmp_path, capsys):
    """The known take with every marker 1-3 mm off the rig's rest (markers put on again): solved
    from the rig's rest the offset turns into shapes; --calibrate-frame on its neutral frame (file
    frame 11, weight 0) gives the known weights back, and the summary says how far off it sat."""
    d, rig, rig_path, shapes, W, take = files
    t = read_take(take)
    offset = np.random.default_rng(7).normal(0.0, 1.5, rig.rest_markers.shape)
    moved = write_take(t.replace(positions=t.positions + offset[[rig.labels.index(lab) for lab in t.labels]]),
                       tmp_path / "moved.csv")
    args = ["solve", str(moved), "--rig", str(rig_path), "--shapes", str(d / "ict.shapes.npz"), "--ridge", "1e-9", "--smooth", "0"]
    assert main([*args, "-o", str(tmp_path / "plain.csv"), "--quiet"]) == 0
    assert np.abs(read_curves(tmp_path / "plain.csv").weights - W).max() > 0.05
    assert main([*args, "-o", str(tmp_path / "cal.csv"), "--calibrate-frame", "11"]) == 0
    said = capsys.readouterr().out
    dist = np.linalg.norm(offset, axis=1)
    assert (f"calibrated on frame 11: its markers sit {np.sqrt(np.mean(dist ** 2)):.2f} mm RMS from the rig's rest "
            f"(largest {dist.max():.2f} mm, {rig.labels[int(np.argmax(dist))]})") in said
    c = read_curves(tmp_path / "cal.csv")
    assert_allclose(c.weights, W, atol=2e-3)  # the take's CSV keeps 1e-4 mm
    want = solve_shapes(rig, shapes, read_take(moved), ridge=1e-9, smooth=0.0, neutral=11)
    assert_allclose(c.weights, want.weights, atol=1e-6)  # the CSV's 6 decimals
    # a hold of frames: their mean (the take's own noise-free frames here: the same weights)
    assert main([*args, "-o", str(tmp_path / "hold.csv"), "--calibrate-frame", "11:12"]) == 0
    assert "calibrated on frames 11:12: " in capsys.readouterr().out
    want = solve_shapes(rig, shapes, read_take(moved), ridge=1e-9, smooth=0.0, neutral=(11, 12))
    assert_allclose(read_curves(tmp_path / "hold.csv").weights, want.weights, atol=1e-6)
    for frame in ("10", "41", "30:41", "9:12"):
        assert _code([*args, "-o", str(tmp_path / "bad.csv"), "--calibrate-frame", frame]) == 2
        err = capsys.readouterr().err.strip()
        assert f"--calibrate-frame: expected file frame numbers of moved.csv in 11:40, got {frame}" in err
        assert len(err.splitlines()) == 1 and not (tmp_path / "bad.csv").exists()
    for text in ("12:11", "a", "1:2:3", "1.5", ""):
        assert _code([*args, "-o", str(tmp_path / "bad.csv"), "--calibrate-frame", text]) == 2
        err = capsys.readouterr().err.strip()
        assert f"expected a file frame number or FIRST:LAST (inclusive, FIRST <= LAST; e.g. 12 or 1:20), got {text!r}" in err
    gap = t.positions.copy()
    gap[0, t.index(rig.labels[5])] = np.nan
    holed = write_take(t.replace(positions=gap), tmp_path / "holed.csv")
    assert _code(["solve", str(holed), *args[2:], "-o", str(tmp_path / "bad.csv"), "--calibrate-frame", "11"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"seen in the neutral frame 11, got 1 missing: {rig.labels[5]}" in err and len(err.splitlines()) == 1
