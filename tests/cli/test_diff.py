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
