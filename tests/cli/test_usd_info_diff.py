"""``mimika info`` and ``mimika diff --geometry`` on USD exports: what a pipeline checks in CI
after ``export-usd`` (the file's content, and its skinned mesh against a reference)."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

from mimika.cli import main
from mimika.engine.deform import deform
from mimika.engine.weights import NEG_TOL
from mimika.io.c3d import read_c3d
from mimika.io.usd import read_skel, skinned_points
from mimika.io.usd_skel import skin_weights

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))
from usd_scene import HEAD, LAYOUT, take_files  # noqa: E402


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """A rig, a still and a moving take on the scan, and four exports of them."""
    d = tmp_path_factory.mktemp("usdinfo")
    rig, rig_path, still, moving = take_files(d, slice(0, 40))
    base = ["--rig", str(rig_path), "--quiet"]
    runs = {
        "skel": [str(still), *base, "-o", str(d / "skel.usdc"), "--mesh", str(HEAD), "--frames", "5:35"],
        "k3": [str(still), *base, "-o", str(d / "k3.usda"), "--max-influences", "3", "--frames", "5:35"],
        "pc": [str(still), *base, "-o", str(d / "pc.usdc"), "--point-cache", "--frames", "5:35"],
        "moving": [str(moving), *base, "-o", str(d / "moving.usda"), "--layout", str(LAYOUT), "--stabilize", "--markers",
                   "--frames", "1:40x3"],
        "short": [str(still), *base, "-o", str(d / "short.usdc"), "--frames", "5:30"],
    }
    for args in runs.values():
        assert main(["export-usd", *args]) == 0
    return d, rig, still


def _info(capsys, path) -> dict:
    capsys.readouterr()
    assert main(["info", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_info_of_a_skeleton_export_says_what_was_written(exports, capsys):
    d, rig, _ = exports
    info = _info(capsys, d / "skel.usdc")
    _, w = skin_weights(rig)
    assert info["content"] == "UsdSkel" and info["written_by_mimika"]
    assert (info["up_axis"], info["meters_per_unit"], info["rate"]) == ("Y", 0.001, pytest.approx(read_c3d(d / "still.c3d").rate))
    assert (info["frames"], info["first_time"], info["last_time"], info["time_step"]) == (31, 5.0, 35.0, 1.0)
    assert (info["points"], info["faces"]) == (rig.n_vertices, len(rig.faces))
    assert (info["joints"], info["markers"], info["influences"]) == (rig.n_markers + 1, rig.n_markers, 6)
    assert info["negative_weights"] == int((w < -NEG_TOL).sum()) > 0
    assert info["head_travel_mm"] == 0.0 and info["head_turn_deg"] == 0.0
    assert info["texture"] == {"asset": "./skel_basecolor.png", "found": True}
    assert not info["camera"] and not info["marker_points"] and info["validation"] == []
    assert main(["info", str(d / "skel.usdc")]) == 0
    table = capsys.readouterr().out
    assert "31 (5..35)" in table and "USD validators     no issues" in table and "(found)" in table


def test_info_reports_head_motion_markers_point_caches_and_a_lost_texture(exports, capsys, tmp_path):
    d, rig, _ = exports
    mov = _info(capsys, d / "moving.usda")
    T = read_skel(d / "moving.usda").translations[:, 0].astype(np.float64)
    assert mov["time_step"] == 3.0 and mov["frames"] == 14 and mov["marker_points"]
    assert_allclose(mov["head_travel_mm"], np.linalg.norm(T - T[0], axis=1).max(), rtol=1e-9)
    assert mov["head_travel_mm"] > 1.0 and mov["head_turn_deg"] > 0.1
    assert _info(capsys, d / "k3.usda")["influences"] == 3
    pc = _info(capsys, d / "pc.usdc")
    assert pc["content"] == "point cache" and pc["joints"] == 0 and pc["frames"] == 31
    shutil.copy(d / "skel.usdc", tmp_path / "moved.usdc")  # without its texture beside it
    assert _info(capsys, tmp_path / "moved.usdc")["texture"]["found"] is False
    assert main(["info", str(tmp_path / "moved.usdc")]) == 0
    assert "NOT FOUND beside the file" in capsys.readouterr().out


def test_info_of_a_usd_file_mimika_did_not_write_is_one_line(tmp_path, capsys):
    other = tmp_path / "other.usda"
    other.write_text('#usda 1.0\ndef Xform "A" {}\n')
    bad = tmp_path / "bad.usdc"
    bad.write_bytes(b"garbage")
    for path, said in ((other, "expected a Mesh at /Face/Head"), (bad, "not a USD file USD can open")):
        assert main(["info", str(path)]) == 2
        err = capsys.readouterr().err
        assert said in err and str(path.name) in err and err.count("\n") == 1


def test_diff_geometry_skins_usd_files_and_compares_them_with_caches(exports, capsys, tmp_path):
    d, rig, still = exports
    assert main(["diff", "--geometry", str(d / "skel.usdc"), str(d / "skel.usdc")]) == 0
    # the same motion written as skinning and as a point cache: equal to float32 rounding
    assert main(["diff", "--geometry", str(d / "skel.usdc"), str(d / "pc.usdc")]) == 0
    # three influences move the skin: a difference, reported on the file's frame numbers
    report = tmp_path / "k3.json"
    capsys.readouterr()
    assert main(["diff", "--geometry", str(d / "skel.usdc"), str(d / "k3.usda"), "--report", str(report)]) == 1
    out = capsys.readouterr().out
    rep = json.loads(report.read_text())
    assert out.startswith("FAIL: 31 frames") and [f["frame"] for f in rep["frames"]] == list(range(5, 36))
    _, P6 = skinned_points(d / "skel.usdc")
    _, P3 = skinned_points(d / "k3.usda")
    dist = np.linalg.norm(P6.astype(np.float64) - P3, axis=2)
    assert_allclose([f["max_distance"] for f in rep["frames"]], dist.max(axis=1), rtol=1e-6)
    assert_array_equal([f["worst_point"] for f in rep["frames"]], dist.argmax(axis=1))
    big = f"{dist.max() * 1.01:.6g}"
    assert main(["diff", "--geometry", "--tolerance", big, str(d / "skel.usdc"), str(d / "k3.usda")]) == 0
    # a USD file against Eq. 8 as a .npy point cache
    take = read_c3d(still)
    pos = take.positions[4:35][:, rig.order_of(take.labels)]
    np.save(tmp_path / "eq8.npy", deform(rig, pos))
    assert main(["diff", "--geometry", str(tmp_path / "eq8.npy"), str(d / "skel.usdc")]) == 0
    np.save(tmp_path / "off.npy", deform(rig, pos) + [0.0, 0.01, 0.0])
    assert main(["diff", "--geometry", str(tmp_path / "off.npy"), str(d / "skel.usdc")]) == 1


def test_diff_geometry_reads_usd_units(exports, tmp_path):
    """The point cache re-saved in cm (metersPerUnit 0.01, points / 10), as a DCC may: the same face."""
    d, _, _ = exports
    cm = tmp_path / "pc_cm.usda"
    stage = Usd.Stage.Open(str(d / "pc.usdc"))
    attr = UsdGeom.Mesh(stage.GetPrimAtPath("/Face/Head")).GetPointsAttr()
    for t in attr.GetTimeSamples():
        attr.Set(Vt.Vec3fArray.FromNumpy(np.asarray(attr.Get(t), dtype=np.float32) / 10), t)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.Export(str(cm))
    assert main(["diff", "--geometry", "--tolerance", "1e-4", str(d / "pc.usdc"), str(cm)]) == 0
    _, mm = skinned_points(cm, mm=True)
    _, raw = skinned_points(cm)
    assert_allclose(mm, raw.astype(np.float64) * 10, rtol=1e-12)


def test_diff_geometry_of_usd_files_with_other_frames_is_bad_input(exports, capsys, tmp_path):
    d, _, _ = exports
    assert main(["diff", "--geometry", str(d / "skel.usdc"), str(d / "short.usdc")]) == 2
    err = capsys.readouterr().err
    assert "hold other frames" in err and "31 time codes 5..35" in err and "26 time codes 5..30" in err
    assert err.count("\n") == 1
    np.save(tmp_path / "few.npy", np.zeros((3, 10, 3)))
    assert main(["diff", "--geometry", str(d / "skel.usdc"), str(tmp_path / "few.npy")]) == 2
    assert "31 frames" in capsys.readouterr().err


def _resaved(src: Path, dst: Path, edit) -> Path:
    """``src`` as another tool might re-save it: ``edit(stage)``, then exported to ``dst``."""
    layer = Sdf.Layer.OpenAsAnonymous(str(src))  # not the registry's layer of src: the edit stays off it
    stage = Usd.Stage.Open(layer)
    edit(stage)
    stage.Export(str(dst))
    return dst


def _pose_only(stage):
    """The animation as default values (a pose, no time samples), as a DCC may bake one frame."""
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Face/Animation"))
    for a in (anim.GetTranslationsAttr(), anim.GetRotationsAttr()):
        if a.GetTimeSamples():
            v = a.Get(a.GetTimeSamples()[0])
            a.Clear()
            a.Set(v)


def test_a_usd_file_another_tool_re_saved_without_parts_is_one_line_not_a_traceback(exports, capsys, tmp_path):
    """A DCC that dropped the animation binding or the joint indices, or the default prim, or baked
    the animation to a pose: info and diff say what is missing in one line (exit 2), or report it."""
    d, _, _ = exports
    src = d / "skel.usdc"
    no_anim = _resaved(src, tmp_path / "no_anim.usda", lambda s: UsdSkel.BindingAPI(
        s.GetPrimAtPath("/Face/Skeleton")).GetAnimationSourceRel().ClearTargets(True))
    no_ji = _resaved(src, tmp_path / "no_ji.usda",
                     lambda s: s.GetPrimAtPath("/Face/Head").GetAttribute("primvars:skel:jointIndices").Clear())
    for path, said in ((no_anim, "expected a SkelAnimation bound to /Face/Skeleton"), (no_ji, "got no skel:jointIndices")):
        capsys.readouterr()
        assert main(["info", str(path)]) == 2
        err = capsys.readouterr().err
        assert said in err and path.name in err and err.count("\n") == 1, err
        assert main(["diff", "--geometry", str(path), str(src)]) == 2
        err = capsys.readouterr().err
        assert path.name in err and err.count("\n") == 1, err
    pose = _resaved(src, tmp_path / "pose.usda", _pose_only)
    info = _info(capsys, pose)
    assert info["frames"] == 0 and info["first_time"] is None and info["head_travel_mm"] == 0.0
    assert main(["diff", "--geometry", str(pose), str(src)]) == 2
    assert "expected an animated face" in capsys.readouterr().err
    no_dp = _resaved(d / "pc.usdc", tmp_path / "no_dp.usda", lambda s: s.ClearDefaultPrim())
    info = _info(capsys, no_dp)
    assert info["default_prim"] == "" and any("DefaultPrim" in line for line in info["validation"])


def test_verbose_is_refused_with_geometry_which_has_no_frame_lines(exports, capsys):
    """--verbose only adds image frames' lines; with --geometry it would be ignored, so it is refused."""
    d, _, _ = exports
    assert main(["diff", "--geometry", "--verbose", str(d / "skel.usdc"), str(d / "skel.usdc")]) == 2
    err = capsys.readouterr().err
    assert "--verbose prints a line per image frame" in err and err.count("\n") == 1
