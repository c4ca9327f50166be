"""Fiducial detection on the real scanned head and the ICT neutral (METHOD.md §3, Eq. 1)."""

import json

import numpy as np
import pytest
import trimesh
from numpy.testing import assert_allclose

from mimika.engine.curvature import paraboloid_curvature
from mimika.engine.fiducials import check_fiducials, detect_fiducials, find_fiducials
from mimika.engine.records import FIDUCIAL_NAMES, Fiducials
from mimika.errors import FiducialError
from mimika.io.fiducials import ICT_MULTIPIE, ict_mesh, load_fiducial_template
from mimika.io.mesh import read_mesh


@pytest.fixture(scope="module")
def template():
    return load_fiducial_template()


@pytest.fixture(scope="module")
def head(head_path):
    return read_mesh(head_path)


@pytest.fixture(scope="module")
def truth(samples):
    return json.loads((samples / "lee-perry-smith-head" / "landmarks.json").read_text())["points"]


def test_curvature_of_a_sphere():
    s = trimesh.creation.icosphere(4, radius=40.0)
    c = paraboloid_curvature(s.vertices, s.faces, radius=8.0)
    assert_allclose(c.k1, 1 / 40, rtol=0.03)
    assert_allclose(c.k2, 1 / 40, rtol=0.03)
    assert_allclose(c.shape_index, 1.0, atol=0.02)
    inv = paraboloid_curvature(s.vertices, s.faces[:, ::-1], radius=8.0)  # inward normals: a cup
    assert_allclose(inv.shape_index, -1.0, atol=0.02)


def test_adaptive_radius_fills_coarse_vertices():
    # a coarse sphere: a 3 mm radius holds too few neighbours (NaN); the adaptive radius grows
    s = trimesh.creation.icosphere(2, radius=40.0)
    fixed = paraboloid_curvature(s.vertices, s.faces, radius=3.0)
    assert np.isnan(fixed.k1).all()
    c = paraboloid_curvature(s.vertices, s.faces, radius=3.0, min_neighbours=8)
    assert_allclose(c.k1, 1 / 40, rtol=0.05)
    assert_allclose(c.k2, 1 / 40, rtol=0.05)
    dense = trimesh.creation.icosphere(4, radius=40.0)  # enough neighbours: same as fixed radius
    assert_allclose(
        paraboloid_curvature(dense.vertices, dense.faces, radius=8.0, min_neighbours=8).k1,
        paraboloid_curvature(dense.vertices, dense.faces, radius=8.0).k1,
    )


def test_head_within_bound_of_hand_landmarks(head, template, truth):
    det = detect_fiducials(head, template)
    assert det.fiducials.names == FIDUCIAL_NAMES
    err = np.array([np.linalg.norm(det.fiducials[n] - truth[n]) for n in FIDUCIAL_NAMES])
    # measured: mean 1.41 mm, max 3.7 mm (endocanthion_L); bounds with headroom
    assert err.mean() < 2.2
    assert err.max() < 5.0
    assert err[FIDUCIAL_NAMES.index("pronasale")] < 1.5
    # nose wings (most lateral wing point, 0.6/1.3 mm) and outer eye corners (lid crease's
    # lateral end, 2.1/0.9 mm) are searched by their anatomical definitions, not copied from the template
    for n in ("alare_L", "alare_R", "exocanthion_L", "exocanthion_R"):
        assert err[FIDUCIAL_NAMES.index(n)] < 3.5, n
        assert det.methods[FIDUCIAL_NAMES.index(n)] == "curvature"
    assert det.flags == ()
    assert ((det.fiducials.confidence > 0) & (det.fiducials.confidence <= 1)).all()


def test_ict_within_bound_of_multipie(template, ict_dir):
    v, f = ict_mesh()
    lm = np.load(ict_dir / "ict_expressions_53.npz", allow_pickle=False)["landmarks_multipie68"]
    # perturbed template so ICT is not found with itself: anisotropic scale and a shift
    S = np.diag([1.06, 0.95, 1.02])
    pt = type(template)(template.vertices @ S + [1.5, -2.0, 0.5], template.faces, template.names, template.points @ S + [1.5, -2.0, 0.5])
    det = detect_fiducials((v, f), pt)
    same = [n for n in ICT_MULTIPIE if not n.startswith("alare")]  # Multi-PIE 31/35: alar base, not alare
    err = [np.linalg.norm(det.fiducials[n] - v[lm[ICT_MULTIPIE[n]]]) for n in same]
    assert np.mean(err) < 2.0  # measured about 1.4 mm (benchmark: 1.37 with its own perturbation)
    assert np.max(err) < 4.5
    # open eyes: the outer corners are the lateral ends of the eye holes' rims, near Multi-PIE 45/36
    for n in ("exocanthion_L", "exocanthion_R"):
        assert np.linalg.norm(det.fiducials[n] - v[lm[ICT_MULTIPIE[n]]]) < 2.0
    # alare: the most lateral wing points, outside the nostril corners, an adult al-al width
    al, ar = det.fiducials["alare_L"], det.fiducials["alare_R"]
    assert al[0] > v[lm[35], 0] + 2.0 and ar[0] < v[lm[31], 0] - 2.0
    assert 30.0 < np.linalg.norm(al - ar) < 42.0


@pytest.mark.parametrize("pose, R", [
    ("Z-up (face toward -Y)", [[1, 0, 0], [0, 0, -1], [0, 1, 0]]),
    ("facing -Z", [[-1, 0, 0], [0, 1, 0], [0, 0, -1]]),
    ("facing +X", [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
])
def test_a_scan_in_another_pose_is_refused_not_detected_as_nonsense(head, template, pose, R):
    """Turned away from +Z / +Y up, the front-most point is no nose tip and detection put both eye
    corners and both mouth corners on the mid-line; `mimika fiducials` wrote that with exit 0 and
    retarget failed later, naming the markers. Now: one error that says to rotate the scan."""
    v = head.vertices @ np.array(R, dtype=float).T
    with pytest.raises(FiducialError, match=r"^found no face in the expected pose: [234] of the 4 left/right pairs .* "
                                            r"expected a face toward \+Z with \+Y up, in mm .*: rotate the scan"):
        detect_fiducials((v, head.faces), template)


def test_a_small_turn_still_detects(head, template):
    a = np.radians(20.0)  # 20 degrees of yaw: still a face toward +Z, flagged past 25 only
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    det = detect_fiducials((head.vertices @ R.T, head.faces), template)
    assert "side" not in {fl.code for fl in det.flags}
    exo = det.fiducials["exocanthion_L"] - det.fiducials["exocanthion_R"]
    assert 65.0 < np.linalg.norm(exo) < 115.0


def test_mirrored_scan_is_flagged(head, template):
    v = head.vertices * np.array([-1.0, 1, 1])  # mirrored, winding kept: normals now point inward
    det = detect_fiducials((v, head.faces), template)
    assert "inward_normals" in {fl.code for fl in det.flags}
    with pytest.warns(Warning, match="inverted winding"):
        find_fiducials((v, head.faces), template=template)


def test_swapped_and_squashed_fiducials_are_flagged(truth):
    names = list(FIDUCIAL_NAMES)
    pts = np.array([truth[n] for n in names])
    assert check_fiducials(Fiducials(tuple(names), pts)) == ()
    sw = [n.replace("_L", "_X").replace("_R", "_L").replace("_X", "_R") for n in names]
    codes = {fl.code for fl in check_fiducials(Fiducials(tuple(sw), pts))}
    assert "mirrored" in codes
    one = [{"alare_L": "alare_R", "alare_R": "alare_L"}.get(n, n) for n in names]  # one pair swapped
    flags = check_fiducials(Fiducials(tuple(one), pts))
    assert any(fl.code == "side" and set(fl.names) == {"alare_L", "alare_R"} for fl in flags)
    assert "mirrored" not in {fl.code for fl in flags}
    squashed = check_fiducials(Fiducials(tuple(names), pts * np.array([0.5, 1, 1])))
    assert any(fl.code == "distance" and "cheilion_L" in fl.names for fl in squashed)


def test_needs_a_template(head):
    with pytest.raises(FiducialError, match="template"):
        find_fiducials(head)
    with pytest.raises(FiducialError, match="mesh"):
        find_fiducials(np.zeros((3, 3)), template=load_fiducial_template())
