"""write_fiducials / read_fiducials round trip and the preview picture, on the real scanned head."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from PIL import Image

from mimika.io import read_mesh
from mimika.io.fiducials import read_fiducials, write_fiducials, write_preview


@pytest.fixture(scope="module")
def head_and_given(head_path):
    mesh = read_mesh(head_path)
    return mesh, read_fiducials(head_path.parent / "landmarks.json", mesh)


def test_write_then_read_gives_the_same_fiducials_on_their_faces(tmp_path, head_and_given):
    mesh, fid = head_and_given
    out = write_fiducials(tmp_path / "f.json", fid, source="landmarks.json")
    back = read_fiducials(out, mesh)
    assert back.names == fid.names
    assert_allclose(back.points, fid.points, atol=1e-6)  # written to 6 decimals, snapped again
    doc = json.loads(out.read_text())
    assert doc["units"] == "mm" and doc["source"] == "landmarks.json"
    # each entry's face and barycentric coordinates give its point on the mesh
    for e in doc["fiducials"]:
        tri = mesh.vertices[mesh.faces[e["face"]]]
        assert_allclose(np.asarray(e["barycentric"]) @ tri, e["point"], atol=1e-4)
        assert e["method"] == "given"
    assert not list(tmp_path.glob("*.tmp*"))  # atomic: no temporary left


def test_a_written_detection_keeps_its_confidences_when_read_back(tmp_path, head_and_given):
    """Re-used as --target-fiducials, a detection's low-confidence points stay flagged."""
    from mimika.engine import Fiducials

    mesh, fid = head_and_given
    conf = np.linspace(0.2, 1.0, len(fid.names))
    out = write_fiducials(tmp_path / "f.json", Fiducials(fid.names, fid.points, faces=fid.faces,
                                                         barycentric=fid.barycentric, confidence=conf))
    assert_allclose(read_fiducials(out, mesh).confidence, conf, atol=1e-4)  # written to 4 decimals
    assert_allclose(read_fiducials(out).confidence, conf, atol=1e-4)


def test_preview_marks_each_fiducial_in_red_over_the_shaded_face(tmp_path, head_and_given):
    mesh, fid = head_and_given
    p = write_preview(tmp_path / "p.png", mesh.vertices, mesh.faces, fid, size=400)
    im = np.asarray(Image.open(p).convert("RGB")).astype(int)
    assert 200 < im.shape[1] <= 400  # `size` px wide before the tight crop
    red = (im[..., 0] > 180) & (im[..., 1] < 80) & (im[..., 2] < 80)
    grey = (np.abs(im[..., 0] - im[..., 1]) < 6) & (np.abs(im[..., 1] - im[..., 2]) < 6) & (im[..., 0] > 30) & (im[..., 0] < 230)
    assert red.sum() > 20 * len(fid)  # a cross and a name per fiducial
    assert grey.mean() > 0.2  # the face, shaded by its normals
    # the marks follow the points: moving one fiducial moves red pixels
    moved = type(fid)(fid.names, fid.points + np.where(np.arange(len(fid))[:, None] == 0, [25.0, 0.0, 0.0], 0.0))
    q = write_preview(tmp_path / "q.png", mesh.vertices, mesh.faces, moved, size=400)
    assert not np.array_equal(np.asarray(Image.open(q)), np.asarray(Image.open(p)))


def test_a_given_point_far_from_the_scan_is_refused_not_snapped(tmp_path, head_and_given, head_path):
    """A point a metre off (other units, another space) would snap to some surface point and
    pass with sanity warnings only; it is refused, naming the point and the distance."""
    from mimika.errors import FiducialError

    mesh, fid = head_and_given
    doc = json.loads((head_path.parent / "landmarks.json").read_text())
    doc["points"]["pronasale"] = [1000.0, 0.0, 0.0]
    far = tmp_path / "far.json"
    far.write_text(json.dumps(doc))
    with pytest.raises(FiducialError, match=r"within 20 mm of it, got pronasale \d+\.\d mm away \(1 of 14 beyond"):
        read_fiducials(far, mesh)
    # a few mm off the surface is a hand-placed point: snapped as before
    doc["points"]["pronasale"] = (np.asarray(fid["pronasale"]) + [0.0, 0.0, 4.0]).tolist()
    near = tmp_path / "near.json"
    near.write_text(json.dumps(doc))
    assert_allclose(read_fiducials(near, mesh)["pronasale"], fid["pronasale"], atol=1.0)


@pytest.mark.parametrize("doc, match", [
    ('{"points": {"pronasale": [0, 0, 0], "pronasale": [1, 1, 1]}}', "'pronasale' twice"),
    ('{"fiducials": [{"name": "pronasale", "point": [0, 0, 0]}, {"name": "pronasale", "point": [1, 1, 1]}]}',
     r"\['pronasale'\] more than once"),
    ('{"fiducials": [{"name": "pronasale", "point": [0, 0, 0], "confidence": 1.5}]}', "confidence must be a number in"),
    ("[" * 100_000 + "]" * 100_000, "nested too deep to parse"),
])
def test_duplicate_fiducials_and_bad_confidences_are_refused_not_last_wins(tmp_path, doc, match):
    from mimika.errors import FiducialError

    p = tmp_path / "f.json"
    p.write_text(doc)
    with pytest.raises(FiducialError, match=match):
        read_fiducials(p)
