"""``mimika diff``: exit 0 within tolerance, 1 not, 2 bad input; JSON report; point caches."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mimika.cli import main
from mimika.render.images import write_png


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
    assert main(["diff", str(seqs / "ref"), str(seqs / "one")]) == 0
    line = capsys.readouterr().out.splitlines()[1]  # frame 11: one pixel 4/255 off, in 1200 px x 4 channels
    assert line.startswith("ok   frame 11: max 4.0/255, 0.083% over, rmse 0.058/255,"), line
    assert main(["diff", str(seqs / "ref"), str(seqs / "same")]) == 0
    assert main(["diff", str(seqs / "ref"), str(seqs / "one")]) == 0  # 1 of 1200 px < 0.1 %
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--max-fraction", "0"]) == 1
    assert main(["diff", str(seqs / "ref"), str(seqs / "one"), "--threshold", "4/255", "--max-fraction", "0"]) == 0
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
