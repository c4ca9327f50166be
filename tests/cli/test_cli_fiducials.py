"""``mimika fiducials`` and hand-given fiducial files on the real scanned head."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from mimika.cli import main
from mimika.errors import FiducialError
from mimika.io.fiducials import read_fiducials
from mimika.io.mesh import read_mesh


def test_detect_writes_json_and_preview(tmp_path, head_path):
    out, png = tmp_path / "f.json", tmp_path / "f.png"
    assert main(["fiducials", str(head_path), "-o", str(out), "--preview", str(png)]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["fiducials"]) == 14 and doc["sanity"] == []
    e = doc["fiducials"][0]
    assert set(e) >= {"name", "point", "face", "barycentric", "confidence", "flags"}
    assert_allclose(sum(e["barycentric"]), 1.0)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fid = read_fiducials(out)  # the output reads back
    assert_allclose(fid["pronasale"], doc["points"]["pronasale"])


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


def test_units_convert(tmp_path, head_path):
    f = tmp_path / "cm.json"
    f.write_text('{"units": "cm", "points": {"pronasale": [-0.38, 4.72, 11.14]}}')
    fid = read_fiducials(f, read_mesh(head_path))
    assert np.linalg.norm(fid["pronasale"] - [-3.8, 47.2, 111.4]) < 0.5


def test_refuses_to_overwrite_input(head_path, samples):
    given = samples / "lee-perry-smith-head" / "landmarks.json"
    assert main(["fiducials", str(head_path), "-o", str(given), "--given", str(given)]) == 2


def test_help(capsys):
    with pytest.raises(SystemExit):
        main(["fiducials", "--help"])
    assert "--preview" in capsys.readouterr().out
