"""``mimika diff``: exit 0 within tolerance, 1 not, 2 bad input; JSON report; point caches."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mimika.cli import main
from mimika.engine.records import Take
from mimika.render.images import write_png
from mimika.render.diff import HAVE_FLIP


@pytest.fixture
def seqs(tmp_path, rng):
    img = rng.integers(0, 250, size=(30, 40, 4), dtype=np.uint8)
    for k in (10, 11):
        write_png(tmp_path / "ref" / f"f.{k:04d}.png", img)
        write_png(tmp_path / "same" / f"f.{k:04d}.png", img)
        bad = img.copy()
        if k == 11:
            bad[5, 5, 0] += 4  # one pixel, 4/255
        write_png(tmp_path / "one" / f"f.{k:04d}.png", bad)
    return tmp_path


def test_exit_statuses(seqs, capsys):
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--verbose"]) == 0
    line = capsys.readouterr().out.splitlines()[1]  # frame 11: one pixel 4/255 off, in 1200 px x 4 channels
    assert line.startswith("ok   frame 11: max 4.0/255, 0.083% over, rmse 0.058/255,"), line
    # by default a passing frame gets no line: only the summary, which names the worst frame
    assert main(["diff", str(seqs / "ref"), str(seqs / "one")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == ["PASS: 2/2 frames within 2.00/255 on all but 0.1% of pixels; worst frame 11: max 4.0/255, 0.083% over"
                   + ("" if HAVE_FLIP else " (FLIP: flip-evaluator not installed)")]
    # a failing frame does get its line
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--max-fraction", "0"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and out[0].startswith("FAIL frame 11: max 4.0/255") and out[1].startswith("FAIL: 1/2 frames")
    assert main(["diff", str(seqs / "ref"), str(seqs / "same")]) == 0
    assert main(["diff", str(seqs / "ref"), str(seqs / "one")]) == 0  # 1 of 1200 px < 0.1 %
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--max-fraction", "0"]) == 1
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--threshold", "4/255", "--max-fraction", "0"]) == 0
    capsys.readouterr()
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--threshold", "1e300"]) == 0  # passes, said shortly
    assert capsys.readouterr().out.startswith("PASS: 2/2 frames within 2.55e+302/255 on all but")
    (seqs / "same" / "f.0011.png").unlink()
    capsys.readouterr()
    assert main(["diff", str(seqs / "ref"), str(seqs / "same")]) == 2
    err = capsys.readouterr().err
    assert "lacks frames [11]" in err and "Traceback" not in err and err.count("\n") == 1


def test_report_and_heatmaps(seqs):
    rep, hm = seqs / "r.json", seqs / "hm"
    code = main(["diff", str(seqs / "ref"), str(seqs / "one"), "--max-fraction", "0", "--report", str(rep),
                 "--heatmaps", str(hm), "--quiet"])
    assert code == 1
    data = json.loads(rep.read_text())
    assert data["passed"] is False and data["n_failed"] == 1
    f11 = [f for f in data["frames"] if f["frame"] == 11][0]
    assert f11["pixels_over"] == 1 and (hm / "diff.0011.png").exists()
    assert data["frames"][0]["psnr"] == "inf"


def test_geometry_mode(tmp_path, rng):
    a = rng.normal(size=(2, 5, 3))
    np.save(tmp_path / "a.npy", a)
    np.save(tmp_path / "b.npy", a + 0.01)
    assert main(["diff", "--geometry", str(tmp_path / "a.npy"), str(tmp_path / "b.npy")]) == 1
    assert main(["diff", "--geometry", "--tolerance", "0.1", str(tmp_path / "a.npy"), str(tmp_path / "b.npy")]) == 0
    assert main(["diff", "--geometry", str(tmp_path / "a.npy"), str(tmp_path / "nope.npy")]) == 2


def test_help_runs(capsys):
    with pytest.raises(SystemExit) as e:
        main(["diff", "--help"])
    assert e.value.code == 0


def test_folders_of_png_and_exr_frames_compare_one_kind(tmp_path, rng, capsys):
    """`mimika render --exr` writes f.####.png and f.####.exr side by side: REF's one kind is
    compared by default, a folder of both needs --ext, and --ext exr compares the EXRs."""
    from mimika.render.images import write_exr

    img = rng.integers(0, 250, size=(20, 24, 4), dtype=np.uint8)
    lin = img.astype(np.float32) / 255.0
    for k in (1, 2):
        write_png(tmp_path / "both" / f"f.{k:04d}.png", img)
        write_exr(tmp_path / "both" / f"f.{k:04d}.exr", lin)
        write_png(tmp_path / "png" / f"f.{k:04d}.png", img)
        changed = lin.copy()
        changed[..., 0] += 0.5 * (k == 2)  # every pixel of frame 2's EXR differs; the PNGs do not
        write_exr(tmp_path / "both2" / f"f.{k:04d}.exr", changed)
        write_png(tmp_path / "both2" / f"f.{k:04d}.png", img)
    capsys.readouterr()
    assert main(["diff", str(tmp_path / "png"), str(tmp_path / "both"), "--quiet"]) == 0  # REF holds PNGs: PNGs compared
    assert main(["diff", str(tmp_path / "both"), str(tmp_path / "both2"), "--quiet"]) == 2  # REF holds both: say which
    err = capsys.readouterr().err
    assert "frame 1 appears twice (f.0001.exr, f.0001.png); compare one kind with --ext png or --ext exr" in err
    assert main(["diff", str(tmp_path / "both"), str(tmp_path / "both2"), "--ext", "png", "--quiet"]) == 0
    assert main(["diff", str(tmp_path / "both"), str(tmp_path / "both2"), "--ext", "exr", "--quiet"]) == 1  # frame 2 differs
    for f in (tmp_path / "both2").glob("*.png"):
        f.unlink()
    capsys.readouterr()
    assert main(["diff", str(tmp_path / "png"), str(tmp_path / "both2"), "--quiet"]) == 2  # PNGs against a folder of EXRs
    assert "expected numbered .png frames (the kind compared; --ext picks it), found none, only .exr files" in capsys.readouterr().err


def test_depth_and_normal_passes_of_exr_frames_are_compared_when_asked(tmp_path, rng, capsys):
    """An EXR whose Z is 1.5x and whose N is flipped passed `mimika diff` (RGBA only); with
    --depth and --normals it fails, each pass reports its own max and share over, and a pixel
    with no surface (Z inf) equals only inf."""
    import json

    from mimika.render import write_exr

    rgba = rng.random((24, 32, 4)).astype(np.float32)
    z = rng.uniform(300, 400, (24, 32)).astype(np.float32)
    z[:4] = np.inf  # no surface
    n = rng.normal(size=(24, 32, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    for name, zz, nn in (("ref", z, n), ("same", z.copy(), n.copy()), ("bad", z * 1.5, -n)):
        (tmp_path / name).mkdir()
        write_exr(tmp_path / name / "f.0001.exr", rgba, z=zz, normals=nn)
    ref, same, bad = (str(tmp_path / k) for k in ("ref", "same", "bad"))
    assert main(["diff", ref, bad]) == 0  # colour alone: the same
    capsys.readouterr()
    assert main(["diff", ref, same, "--depth", "0.01", "--normals", "1e-4", "--verbose"]) == 0
    assert "; Z max 0 mm, 0.000% over; N max 0, 0.000% over" in capsys.readouterr().out
    report = tmp_path / "r.json"
    assert main(["diff", ref, bad, "--depth", "0.01", "--normals", "1e-4", "--report", str(report)]) == 1
    out = capsys.readouterr().out
    assert "FAIL frame 1:" in out and "(FAIL)" in out
    data = json.loads(report.read_text())
    assert data["depth_tolerance"] == 0.01 and data["normal_tolerance"] == 1e-4
    z_pass, n_pass = data["frames"][0]["passes"]["Z"], data["frames"][0]["passes"]["N"]
    assert not z_pass["passed"] and not n_pass["passed"]
    np.testing.assert_allclose(z_pass["fraction_over"], 20 / 24)  # the 4 rows of inf match inf
    np.testing.assert_allclose(z_pass["max_abs"], float(np.max(z[4:] * 0.5)), rtol=1e-6)
    # a PNG, or an EXR without the pass, is one clear line
    (tmp_path / "png").mkdir()
    write_png(tmp_path / "png" / "f.0001.png", (rgba * 255).astype(np.uint8))
    assert main(["diff", str(tmp_path / "png"), str(tmp_path / "png"), "--depth", "0.01"]) == 2
    assert "depth and normal tolerances compare EXR passes" in capsys.readouterr().err
    (tmp_path / "noz").mkdir()
    write_exr(tmp_path / "noz" / "f.0001.exr", rgba)
    assert main(["diff", ref, str(tmp_path / "noz"), "--depth", "0.01"]) == 2
    assert "expected a Z pass to compare" in capsys.readouterr().err
    assert main(["diff", ref, same, "--geometry", "--depth", "1"]) == 2
    assert "--depth compares images; --geometry compares point caches" in capsys.readouterr().err


def test_max_shift_catches_a_one_step_shift_the_per_pixel_bound_lets_through(tmp_path, rng, capsys):
    """A light or gain 1 % up moves most pixels one or two steps: under --threshold 2/255, so it
    passed; --max-shift bounds the mean signed difference (capped at the threshold)."""
    base = rng.integers(20, 230, size=(40, 50, 4), dtype=np.uint8)
    base[..., 3] = 255
    up = base.copy()
    up[..., :3] += (rng.random((40, 50, 3)) < 0.6).astype(np.uint8)  # +1 step on 60 % of the values
    for name, img in (("ref", base), ("up", up)):
        (tmp_path / name).mkdir()
        write_png(tmp_path / name / "f.0001.png", img)
    ref, out = str(tmp_path / "ref"), str(tmp_path / "up")
    assert main(["diff", ref, out, "--verbose"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    want = np.clip(up.astype(int) - base, -2, 2).mean()  # in 1/255
    assert f"shift {want:+.3f}/255" in line, line
    assert main(["diff", ref, out, "--max-shift", "0.05/255"]) == 1
    assert main(["diff", ref, ref, "--max-shift", "0"]) == 0
    assert main(["diff", ref, out, "--geometry", "--max-shift", "0.1"]) == 2


def test_the_summary_names_a_failing_frame_as_the_worst_and_says_nan_mismatches(tmp_path, rng, capsys):
    """Frame 1 differs in colour but passes; frame 2's colour is equal but its Z pass fails: the
    summary's worst frame is 2, the failing one. In geometry, frames failing on NaN alone are
    said to be NaN mismatches, and empty caches (nothing compared) are bad input, not a pass."""
    from mimika.render import write_exr

    rgba = rng.random((20, 30, 4)).astype(np.float32)
    z = rng.uniform(300, 400, (20, 30)).astype(np.float32)
    n = np.dstack([np.zeros((20, 30)), np.zeros((20, 30)), np.ones((20, 30))]).astype(np.float32)
    tinted = rgba.copy()
    tinted[0, :3, 0] += 0.5  # 3 of 600 pixels: 0.5 % over, allowed with --max-fraction 0.01
    for name, frames in (("ref", ((rgba, z), (rgba, z))), ("out", ((tinted, z), (rgba, z * 1.5)))):
        (tmp_path / name).mkdir()
        for k, (c, d) in enumerate(frames, start=1):
            write_exr(tmp_path / name / f"f.{k:04d}.exr", c, z=d, normals=n)
    capsys.readouterr()
    assert main(["diff", str(tmp_path / "ref"), str(tmp_path / "out"), "--max-fraction", "0.01", "--depth", "0.01"]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("FAIL frame 2:") and len(lines) == 2
    assert "; worst frame 2: max 0.0/255, 0.000% over" in lines[1]
    a = rng.normal(size=(3, 4, 3))
    b = a.copy()
    b[1, 2] = np.nan
    np.save(tmp_path / "a.npy", a)
    np.save(tmp_path / "b.npy", b)
    assert main(["diff", "--geometry", str(tmp_path / "a.npy"), str(tmp_path / "b.npy")]) == 1
    assert "1 frames over or with NaN points at other places (1): [1]" in capsys.readouterr().out
    np.save(tmp_path / "e.npy", np.zeros((0, 4, 3)))
    assert main(["diff", "--geometry", str(tmp_path / "e.npy"), str(tmp_path / "e.npy")]) == 2
    assert "expected points to compare, got 0 frames of 4 points" in capsys.readouterr().err


def test_marker_takes_compare_by_label_and_frame_number(tmp_path, animface_dir, capsys):
    """Two takes, C3D and CSV, the CSV's markers in another order: within the tolerance; a marker
    moved 0.05 mm in one frame fails that frame and is named; a gap in one take only fails its
    frame; other labels or frames are bad input."""
    from mimika.io import read_take, write_take

    src = read_take(animface_dir / "Jaw.c3d")
    take = src.replace(positions=src.positions[:200], residuals=None)
    ref = write_take(take, tmp_path / "ref.c3d")
    order = list(range(take.n_markers))[::-1]
    flipped = take.replace(labels=tuple(take.labels[i] for i in order), positions=take.positions[:, order])
    write_take(flipped, tmp_path / "out.csv")
    assert main(["diff", str(ref), str(tmp_path / "out.csv")]) == 0
    assert capsys.readouterr().out.startswith("PASS: 200 frames x 41 markers, largest marker distance")
    pos = np.array(take.positions)
    k = take.index("Chin")
    pos[50, k, 1] += 0.05
    pos[120, 3] = np.nan
    write_take(take.replace(positions=pos), tmp_path / "moved.c3d")
    rep = tmp_path / "r.json"
    assert main(["diff", str(ref), str(tmp_path / "moved.c3d"), "--tolerance", "0.01", "--report", str(rep)]) == 1
    line = capsys.readouterr().out.strip()
    assert line.startswith("FAIL: 200 frames x 41 markers, largest marker distance 0.05 mm (Chin, frame 51) (tolerance "
                           "0.01 mm), 2 frames over or missing in one only (1): [51, 121]")
    frames = json.loads(rep.read_text())["frames"]
    assert frames[50]["worst"] == "Chin" and frames[120]["nan_mismatch"] == 1
    xml = tmp_path / "junit.xml"
    assert main(["diff", str(ref), str(tmp_path / "moved.c3d"), "--tolerance", "0.01", "--junit", str(xml), "--quiet"]) == 1
    failed = {k: m for k, m in _junit_cases(xml).items() if m is not None}
    assert failed == {"frame 51": "frame 51: largest distance 0.05 mm (marker Chin), tolerance 0.01 mm",
                      "frame 121": "frame 121: largest distance 0 mm, tolerance 0.01 mm; 1 missing in one only"}
    # bad input: other labels, other frames, a take beside a curves file
    write_take(take.replace(labels=("Kinn",) + take.labels[1:]), tmp_path / "renamed.c3d")
    assert main(["diff", str(ref), str(tmp_path / "renamed.c3d")]) == 2
    assert f"the marker labels differ: only {ref} has {take.labels[0]}; only {tmp_path / 'renamed.c3d'} has Kinn" in \
        capsys.readouterr().err
    write_take(take.replace(first_frame=11), tmp_path / "later.c3d")
    assert main(["diff", str(ref), str(tmp_path / "later.c3d")]) == 2
    assert "the takes hold other frames: " in capsys.readouterr().err
    # a resampled take holds other frames too; the rate is what differs, and is said first
    twice = np.repeat(take.positions, 2, axis=0)  # as a resampling to twice the rate gives: twice the frames
    write_take(Take(take.labels, twice, 2 * take.rate, first_frame=take.first_frame), tmp_path / "faster.c3d")
    assert main(["diff", str(ref), str(tmp_path / "faster.c3d")]) == 2
    assert f"the takes have other rates: {ref} {take.rate:g} Hz, {tmp_path / 'faster.c3d'} {2 * take.rate:g} Hz" in \
        capsys.readouterr().err
    assert main(["diff", str(ref), str(tmp_path / "out.csv"), "--max-fraction", "0.1"]) == 2
    assert "--max-fraction compares images; two marker takes compare with --tolerance: drop one" in capsys.readouterr().err


def test_shape_curves_compare_by_name_and_frame_number(tmp_path, capsys):
    from mimika.engine.solve import ShapeCurves
    from mimika.io.curves import write_curves

    rng = np.random.default_rng(5)
    names = ("jawOpen", "jawLeft", "mouthSmile_L")
    W = rng.uniform(0, 1, (40, 3))
    a = ShapeCurves(names, W, rng.uniform(0, 1, 40), np.full(40, 41), 60.0, 7)
    write_curves(a, tmp_path / "a.curves.csv")
    order = [2, 0, 1]
    write_curves(ShapeCurves(tuple(names[i] for i in order), W[:, order], a.residual, a.visible, 60.0, 7), tmp_path / "b.curves.csv")
    assert main(["diff", str(tmp_path / "a.curves.csv"), str(tmp_path / "b.curves.csv")]) == 0
    assert capsys.readouterr().out.strip() == ("PASS: 40 frames x 3 shapes, largest weight difference 0 (tolerance 0.001), "
                                               "0 frames over")
    W2 = W.copy()
    W2[9, 1] += 0.002
    W2[30] = np.nan  # unsolved in one only
    r2 = a.residual.copy()
    r2[30] = np.nan
    write_curves(ShapeCurves(names, W2, r2, a.visible, 60.0, 7), tmp_path / "c.curves.csv")
    assert main(["diff", str(tmp_path / "a.curves.csv"), str(tmp_path / "c.curves.csv")]) == 1
    assert capsys.readouterr().out.strip() == (
        "FAIL: 40 frames x 3 shapes, largest weight difference 0.002 (jawLeft, frame 16) (tolerance 0.001), 2 frames "
        "over or unsolved in one only (1): [16, 37]")
    assert main(["diff", str(tmp_path / "a.curves.csv"), str(tmp_path / "c.curves.csv"), "--tolerance", "0.01"]) == 1
    assert "1 frames over or unsolved in one only (1): [37]" in capsys.readouterr().out
    write_curves(ShapeCurves(("jawOpen", "jawRight", "mouthSmile_L"), W, a.residual, a.visible, 60.0, 7),
                 tmp_path / "d.curves.csv")
    assert main(["diff", str(tmp_path / "a.curves.csv"), str(tmp_path / "d.curves.csv")]) == 2
    assert "the shape names differ: only" in capsys.readouterr().err


def test_usd_exports_and_point_caches_without_geometry_are_told_to_add_it(tmp_path, rng, capsys):
    """`mimika diff a.usdc b.usdc` (the README's --geometry left out) was told 'expected a .png or
    .exr image, got .usdc': it is told to add --geometry, in one line, exit 2."""
    np.save(tmp_path / "a.npy", rng.normal(size=(2, 5, 3)))
    (tmp_path / "a.usdc").write_bytes(b"")
    for ref, out in (("a.usdc", "a.usdc"), ("a.npy", "a.npy"), ("a.npy", "a.usdc")):
        assert main(["diff", str(tmp_path / ref), str(tmp_path / out)]) == 2
        err = capsys.readouterr().err
        assert "add --geometry" in err and err.count("\n") == 1 and "Traceback" not in err, err


def test_a_missing_take_or_curves_file_is_said_missing(tmp_path, capsys):
    """A missing .csv beside a curves file is a missing file, not a take of another kind."""
    from mimika.engine.solve import ShapeCurves
    from mimika.io.curves import write_curves

    write_curves(ShapeCurves(("jawOpen", "jawLeft"), np.zeros((4, 2)), np.zeros(4), np.full(4, 3), 60.0, 1), tmp_path / "a.csv")
    for args in ([tmp_path / "a.csv", tmp_path / "gone.csv"], [tmp_path / "gone.csv", tmp_path / "a.csv"]):
        assert main(["diff", *map(str, args)]) == 2
        assert capsys.readouterr().err.strip() == f"mimika diff: error: No such file or directory: {tmp_path / 'gone.csv'}"


def _junit_cases(path) -> dict[str, str | None]:
    """{case name: its failure message or None} of a JUnit XML report, and its suite's counts."""
    suite = ET.parse(path).getroot().find("testsuite")
    cases = {c.get("name"): (None if c.find("failure") is None else c.find("failure").get("message"))
             for c in suite.findall("testcase")}
    assert int(suite.get("tests")) == len(cases)
    assert int(suite.get("failures")) == sum(m is not None for m in cases.values())
    return cases


def test_junit_has_a_case_per_frame_and_fails_the_frames_that_fail(seqs, tmp_path, rng, capsys):
    """Images, point caches and takes: a test case per frame, the failing frames as failures with
    their numbers and the tolerance; the exit status is unchanged; refused where it would
    overwrite an input or the JSON report."""
    xml = tmp_path / "junit.xml"
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--max-fraction", "0", "--junit", str(xml)]) == 1
    cases = _junit_cases(xml)
    assert list(cases) == ["frame 10", "frame 11"] and cases["frame 10"] is None
    assert cases["frame 11"].startswith("frame 11: max 4.0/255, 0.083% over") \
        and cases["frame 11"].endswith("(allowed: 0% of pixels over 2.00/255)")
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--junit", str(xml)]) == 0  # 1 px is under 0.1 %
    assert set(_junit_cases(xml).values()) == {None}
    a = rng.normal(size=(3, 5, 3))
    b = a.copy()
    b[2, 4] += 0.01
    np.save(tmp_path / "a.npy", a)
    np.save(tmp_path / "b.npy", b)
    assert main(["diff", "--geometry", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"), "--junit", str(xml), "--quiet"]) == 1
    assert _junit_cases(xml) == {"frame 0": None, "frame 1": None,
                                 "frame 2": "frame 2: largest distance 0.0173 mm (point 4), tolerance 0.001 mm"}
    # a point at infinity in both: the distance is NaN, the verdict FAIL (exit 1), so the frame's case fails too
    a[1, 2] = np.inf
    np.save(tmp_path / "a.npy", a)
    np.save(tmp_path / "b.npy", a)
    with np.errstate(invalid="ignore"):  # inf - inf
        assert main(["diff", "--geometry", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"), "--junit", str(xml), "--quiet"]) == 1
    assert _junit_cases(xml) == {"frame 0": None, "frame 1": "frame 1: largest distance nan mm, tolerance 0.001 mm",
                                 "frame 2": None}
    capsys.readouterr()
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--junit", str(seqs / "ref" / "f.0010.png")]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--junit", str(xml), "--report", str(xml)]) == 2
    assert "--junit and --report must be two files" in capsys.readouterr().err


def test_a_run_stopped_by_bad_input_leaves_an_error_case_not_the_last_report(seqs, tmp_path, capsys):
    """A CI server reads the JUnit file after the command: one left by an earlier, passing run
    must not stand for a run that stopped on bad input. It becomes one error case with the
    message; a file that is not a JUnit report (an input) is never written over."""
    xml = tmp_path / "junit.xml"
    assert main(["diff", str(seqs / "ref"), str(seqs / "same"), "--junit", str(xml)]) == 0
    (seqs / "same" / "f.0011.png").unlink()
    assert main(["diff", str(seqs / "ref"), str(seqs / "same"), "--junit", str(xml)]) == 2
    err = capsys.readouterr().err.strip().removeprefix("mimika diff: error: ")
    suite = ET.parse(xml).getroot().find("testsuite")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("1", "0", "1")
    assert suite.find("testcase/error").get("message") == err and "lacks frames [11]" in err
    png = seqs / "ref" / "f.0010.png"
    before = png.read_bytes()
    assert main(["diff", str(seqs / "ref"), str(seqs / "same"), "--junit", str(png)]) == 2
    assert png.read_bytes() == before


def test_reports_inside_a_compared_folder_are_written_again_on_the_next_run(seqs, tmp_path, capsys):
    """A CI job that writes its --junit and --report into the folder it compares (out/) reruns:
    the reports from the last run are not inputs (a folder's inputs are its frames), so they are
    written again; a report named as a frame of the folder is still refused."""
    import shutil

    out = tmp_path / "out"
    shutil.copytree(seqs / "one", out)
    for run in range(2):
        assert main(["diff", str(seqs / "ref"), str(out), "--junit", str(out / "junit.xml"),
                     "--report", str(out / "diff.json"), "--quiet"]) == 0, capsys.readouterr().err
        assert set(_junit_cases(out / "junit.xml").values()) == {None}
        assert json.loads((out / "diff.json").read_text())["passed"] is True
    frame = sorted(out.glob("*.png"))[0]
    before = frame.read_bytes()
    assert main(["diff", str(seqs / "ref"), str(out), "--report", str(frame)]) == 2
    assert "would overwrite the input" in capsys.readouterr().err and frame.read_bytes() == before
