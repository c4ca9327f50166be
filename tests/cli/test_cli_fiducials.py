"""``mimika fiducials`` and hand-given fiducial files on the real scanned head."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mimika.cli import main
from mimika.errors import FiducialError
from mimika.engine.fiducials import detect_fiducials
from mimika.io import load_fiducial_template
from mimika.io.fiducials import read_fiducials
from mimika.io.mesh import read_mesh


def test_detect_writes_json_and_preview(tmp_path, head_path, capsys):
    out, png = tmp_path / "f.json", tmp_path / "f.png"
    assert main(["fiducials", str(head_path), "-o", str(out), "--preview", str(png)]) == 0
    doc = json.loads(out.read_text())
    said = capsys.readouterr().out  # one summary line naming the low-confidence fiducials
    low = [e["name"] for e in doc["fiducials"] if e["confidence"] < 0.75]
    assert said == f"wrote {out}: 14 fiducials found automatically; low confidence (< 0.75): {', '.join(low) or 'none'}; preview {png}\n"
    assert len(doc["fiducials"]) == 14 and doc["sanity"] == []
    e = doc["fiducials"][0]
    assert set(e) >= {"name", "point", "face", "barycentric", "confidence", "flags"}
    assert_allclose(sum(e["barycentric"]), 1.0)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fid = read_fiducials(out)  # the output reads back
    assert_allclose(fid["pronasale"], doc["points"]["pronasale"])
    # the CLI writes what the engine detects with the shipped template, to the JSON's rounding
    det = detect_fiducials(read_mesh(head_path), load_fiducial_template())
    for n in det.fiducials.names:
        assert_allclose(doc["points"][n], det.fiducials[n], atol=1e-3)
    # and it is close to the hand-placed landmarks (the engine test's bounds)
    truth = json.loads((head_path.parent / "landmarks.json").read_text())["points"]
    err = np.array([np.linalg.norm(np.subtract(doc["points"][n], truth[n])) for n in truth if n in doc["points"]])
    assert len(err) >= 10 and err.mean() < 2.2 and err.max() < 5.0
    # the preview is a picture, not just a PNG header: several colours over a real size
    from PIL import Image

    im = np.asarray(Image.open(png).convert("RGB"))
    assert min(im.shape[:2]) >= 256 and len(np.unique(im.reshape(-1, 3), axis=0)) > 50


def test_given_file_is_snapped(tmp_path, head_path, samples):
    out = tmp_path / "g.json"
    given = samples / "lee-perry-smith-head" / "landmarks.json"
    assert main(["fiducials", str(head_path), "-o", str(out), "--given", str(given)]) == 0
    doc = json.loads(out.read_text())
    src = json.loads(given.read_text())["points"]
    for e in doc["fiducials"]:
        assert e["method"] == "given"
        assert np.linalg.norm(np.subtract(e["point"], src[e["name"]])) < 0.05  # already on the surface, rounded


@pytest.mark.parametrize(
    "content, match",
    [
        ("{not json", "invalid JSON"),
        ('{"points": {"nose": [0, 0, 0]}}', "fiducial names"),
        ('{"points": {"pronasale": [0, 0]}}', "three finite numbers"),
        ('{"points": {"pronasale": [0, "a", 0]}}', "three finite numbers"),
        ('{"units": "inch", "points": {"pronasale": [0, 0, 0]}}', "units"),
        ("[1, 2]", "JSON object"),
    ],
)
def test_bad_given_files(tmp_path, head_path, content, match, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    with pytest.raises(FiducialError, match=match):
        read_fiducials(bad)
    out = tmp_path / "o.json"
    assert main(["fiducials", str(head_path), "-o", str(out), "--given", str(bad)]) == 2
    assert "error" in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("x", [1e160, 1e300])
def test_a_given_point_too_far_for_float64_is_refused_in_one_line(tmp_path, head_path, capsys, x):
    """Its squared distances overflow: the closest-point search found no face and ended in an
    IndexError traceback (the 20 mm check after snapping never ran)."""
    bad = tmp_path / "far.json"
    bad.write_text(json.dumps({"units": "mm", "points": {"pronasale": [x, 0, 0]}}))
    out = tmp_path / "o.json"
    assert main(["fiducials", str(head_path), "-o", str(out), "--given", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "fiducial points must lie within 1e+150 mm of the origin" in err and err.count("\n") == 1
    assert not out.exists()


def test_a_scan_in_the_wrong_unit_is_refused_with_its_size(tmp_path, head_path, capsys):
    """The scanned head read as mm (it is stored in units of about 43 mm) is 8.6 mm across:
    refused with the size and the options to fix it, nothing written."""
    out = tmp_path / "f.json"
    assert main(["fiducials", str(head_path), "--units", "mm", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "60-1500 mm across, got 8.55 mm (read as mm): check --units or --scale" in err
    assert not out.exists()
    assert main(["fiducials", str(head_path), "--scale", "1000", "-o", str(out)]) == 2  # 8.6 m
    assert "got 8.55e+03 mm" in capsys.readouterr().err


def test_a_z_up_scan_is_refused_with_what_to_do(tmp_path, head_path, capsys):
    """The scan saved Z-up (face toward -Y), as many DCCs and scanners write it: detection put the
    eye and mouth corners on the mid-line and `mimika fiducials` wrote them with exit 0; now one
    line, exit 2, nothing written."""
    import trimesh

    head = read_mesh(head_path)
    zup = tmp_path / "zup.ply"
    trimesh.Trimesh(head.vertices @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T, head.faces, process=False).export(zup)
    out = tmp_path / "f.json"
    assert main(["fiducials", str(zup), "--units", "mm", "-o", str(out)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if "warning" not in ln]
    assert len(err) == 1 and err[0].startswith("mimika fiducials: error: found no face in the expected pose: ")
    assert err[0].endswith('rotate the scan (a Z-up scan, front toward -Y: up_axis = "Z" in its <stem>.mimika.toml '
                           'sidecar, docs/meshes.md)')
    assert not out.exists()
    # as the message says: the sidecar turns it back, and the fiducials are the upright scan's
    (tmp_path / "zup.mimika.toml").write_text('units = "mm"\nup_axis = "Z"\n')
    assert main(["fiducials", str(zup), "-o", str(out)]) == 0
    upright = detect_fiducials(head, load_fiducial_template()).fiducials
    got = read_fiducials(out)
    for n in upright.names:
        assert_allclose(got[n], upright[n], atol=1e-3)  # the JSON's rounding


def test_units_convert(tmp_path, head_path):
    f = tmp_path / "cm.json"
    f.write_text('{"units": "cm", "points": {"pronasale": [-0.38, 4.72, 11.14]}}')
    fid = read_fiducials(f, read_mesh(head_path))
    assert np.linalg.norm(fid["pronasale"] - [-3.8, 47.2, 111.4]) < 0.5


def test_refuses_to_overwrite_input(tmp_path, head_path, samples, capsys):
    given = tmp_path / "landmarks.json"  # a copy: a broken guard must not touch the sample
    given.write_bytes((samples / "lee-perry-smith-head" / "landmarks.json").read_bytes())
    before = given.read_bytes()
    assert main(["fiducials", str(head_path), "-o", str(given), "--given", str(given)]) == 2
    err = capsys.readouterr().err
    assert "overwrite" in err and err.count("\n") == 1
    assert given.read_bytes() == before


def test_help(capsys):
    with pytest.raises(SystemExit):
        main(["fiducials", "--help"])
    assert "--preview" in capsys.readouterr().out
