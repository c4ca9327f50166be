"""Retargeting identities (METHOD §9): onto itself, onto a scaled face, there and back.

The source is a synthetic take made from the real ICT expression shapes: the 41 AnimFace
markers sit at documented ICT face vertices (samples/ict-facekit/ict41.markers.csv), every
frame is a seeded random mix of expressions, and a known rigid head motion is added.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest
import trimesh
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mimika.engine import MarkerLayout, Take, apply_transforms
from mimika.engine.records import Fiducials
from mimika.engine.retarget import group_gains, retarget
from mimika.engine.triangulate import triangulate_markers
from mimika.errors import MimikaWarning, RetargetError
from mimika.io import read_layout
from mimika.io.fiducials import ict_mesh

FACE = 9409  # ICT face region (vertices 0..9408)
# the synthetic takes without head motion are still on purpose: the warning for a take that looks
# stabilised already is checked once, in its own test
pytestmark = pytest.mark.filterwarnings("ignore:the take's rigid markers do not move")


@pytest.fixture(scope="module")
def ict(samples):
    v, f = ict_mesh(samples / "ict-facekit", region=FACE)
    with np.load(samples / "ict-facekit" / "ict_expressions_53.npz", allow_pickle=False) as z:
        deltas = np.asarray(z["expression_deltas"][:, :FACE], dtype=np.float64) * 10.0  # cm -> mm
    with open(samples / "ict-facekit" / "ict41.markers.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    labels = tuple(r["label"] for r in rows)
    vid = np.array([int(r["vertex"]) for r in rows])
    return trimesh.Trimesh(v, f, process=False), deltas, labels, vid


@pytest.fixture(scope="module")
def layout(samples):
    return read_layout(samples / "animface" / "animface41.layout.toml")


RIGID = ("ForeHead_M", "ForeHead_L", "ForeHead_R", "NoseTop")


def _take(ict, F=12, seed=7, head_motion=True):
    mesh, deltas, labels, vid = ict
    rng = np.random.default_rng(seed)
    w = rng.uniform(0, 0.6, size=(F, len(deltas))) * (rng.random((F, len(deltas))) < 0.15)
    w[0] = 0.0  # frame 0 is the neutral
    d = deltas[:, vid].copy()  # (E, m, 3)
    d[:, [labels.index(lab) for lab in RIGID]] = 0.0  # the layout's rigid markers stay rigid
    pos = mesh.vertices[vid][None] + np.einsum("fe,emk->fmk", w, d)  # (F, m, 3)
    T = np.broadcast_to(np.eye(4), (F, 4, 4)).copy()
    if head_motion:
        ang = np.linspace(0, 1, F)[:, None] * np.array([8.0, -12.0, 4.0])
        T[:, :3, :3] = Rotation.from_euler("xyz", ang, degrees=True).as_matrix()
        T[:, :3, 3] = np.linspace(0, 1, F)[:, None] * np.array([5.0, -3.0, 10.0])
        T[0] = np.eye(4)
    world = apply_transforms(pos, T)
    return Take(labels, world, 60.0, source="synthetic-ict"), pos, T


def _own_fiducials(ict, layout):
    mesh, _, labels, vid = ict
    names = [layout.fiducials[lab] for lab in labels if lab in layout.fiducials]
    pts = [mesh.vertices[vid[labels.index(lab)]] for lab in labels if lab in layout.fiducials]
    return Fiducials(tuple(names), np.array(pts))


def test_onto_its_own_face_returns_the_take(ict, layout):
    take, head_pos, T = _take(ict)
    r = retarget(take, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), build=False)
    order = [take.labels.index(lab) for lab in r.take.labels]
    np.testing.assert_allclose(r.take.positions, head_pos[:, order], atol=1e-6)
    np.testing.assert_allclose(r.head_transforms, T, atol=1e-9)
    np.testing.assert_allclose(r.world_positions(), take.positions[:, order], atol=1e-6)
    np.testing.assert_allclose(r.jacobians, np.broadcast_to(np.eye(3), r.jacobians.shape), atol=1e-7)
    assert r.report["placement_fallbacks"] == []


# no shrink phase: each example is a whole retarget of the ICT head, and shrinking a failure
# (seen with a broken retarget) grew to ~15 GB before it was stopped; the first failing example is enough
@settings(max_examples=6, deadline=None, phases=(Phase.explicit, Phase.reuse, Phase.generate))
@given(
    s=st.floats(0.7, 1.4),
    euler=st.tuples(*[st.floats(-25.0, 25.0)] * 3),
    t0=st.tuples(*[st.floats(-200.0, 200.0)] * 3),
)
def test_head_motion_is_carried_into_a_moved_targets_space(ict, layout, s, euler, t0):
    """The target is the source face under a known similarity X (scale s, rotation R0, shift t0).
    The warp is then X itself, the head motion in the target's space is X T X^-1, and the
    target's world markers are X applied to the source's world markers, frame by frame."""
    take, head_pos, T = _take(ict)
    mesh = ict[0]
    X = np.eye(4)
    X[:3, :3] = s * Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
    X[:3, 3] = t0
    moved = trimesh.Trimesh(apply_transforms(mesh.vertices, X), mesh.faces, process=False)
    fid = _own_fiducials(ict, layout)
    r = retarget(take, layout, moved, target_fiducials=Fiducials(fid.names, apply_transforms(fid.points, X)), build=False)
    order = [take.labels.index(lab) for lab in r.take.labels]
    np.testing.assert_allclose(r.warp.similarity, X, atol=1e-6 * max(1.0, np.abs(t0).max()))
    want_T = X @ T @ np.linalg.inv(X)
    np.testing.assert_allclose(r.head_transforms, want_T, atol=1e-6)
    # the head moves (else this would not tell X T X^-1 from T)
    assert np.abs(r.head_transforms[-1, :3, :3] - np.eye(3)).max() > 0.05
    np.testing.assert_allclose(r.take.positions, apply_transforms(head_pos[:, order], X), atol=1e-5)
    np.testing.assert_allclose(r.world_positions(), apply_transforms(take.positions[:, order], X), atol=1e-5)


def test_neutral_frame_other_than_the_first(ict, layout):
    """The neutral at row k: displacements are measured from row k and row k lands on the placed
    markers (a retarget that took row 0 as the neutral moves every marker of row k)."""
    take, head_pos, T = _take(ict, F=10)
    k = 4
    rolled = take.replace(positions=np.roll(take.positions, k, axis=0))
    r = retarget(rolled, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), neutral_frame=k, build=False)
    order = [take.labels.index(lab) for lab in r.take.labels]
    np.testing.assert_allclose(r.take.positions[k], r.placement.points, atol=1e-9)
    np.testing.assert_allclose(r.take.positions, np.roll(head_pos, k, axis=0)[:, order], atol=1e-6)
    np.testing.assert_allclose(r.head_transforms, np.roll(T, k, axis=0), atol=1e-9)
    assert r.report["neutral_frame"] == take.first_frame + k
    # row 0 is not a neutral: taking it as one gives another result
    r0 = retarget(rolled, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), build=False)
    assert np.abs(r0.take.positions - r.take.positions).max() > 1.0


@pytest.mark.parametrize("s", [0.8, 1.25])
def test_uniformly_scaled_target_scales_displacements(ict, layout, s):
    take, head_pos, _ = _take(ict, head_motion=False)
    mesh = ict[0]
    scaled = trimesh.Trimesh(mesh.vertices * s, mesh.faces, process=False)
    fid = _own_fiducials(ict, layout)
    r = retarget(take, layout, scaled, target_fiducials=Fiducials(fid.names, fid.points * s), build=False)
    order = [take.labels.index(lab) for lab in r.take.labels]
    d_src = head_pos[:, order] - head_pos[0, order]
    d_tgt = r.take.positions - r.take.positions[0]
    np.testing.assert_allclose(d_tgt, s * d_src, atol=1e-6)
    np.testing.assert_allclose(r.take.positions[0], s * head_pos[0, order], atol=1e-6)
    np.testing.assert_allclose(r.warp.scale, s, rtol=1e-9)
    # the default placement tolerance is 5 % of the TARGET fiducials' RMS radius (found by a mutation
    # review: the suite missed a change here)
    D = r.target_fiducials.points
    np.testing.assert_allclose(r.report["placement_tolerance_mm"], 0.05 * np.sqrt(((D - D.mean(0)) ** 2).sum(1).mean()), rtol=1e-9)


def _other_actor(mesh):
    """A different face: anisotropic scale plus a smooth non-linear bulge (mm)."""
    v = mesh.vertices * [1.08, 0.94, 1.02]
    v = v + 3.0 * np.sin(v[:, [1, 2, 0]] / 40.0)
    return trimesh.Trimesh(v, mesh.faces, process=False)


def test_there_and_back_returns_the_take(ict, layout):
    take, head_pos, _ = _take(ict, head_motion=False)
    mesh = ict[0]
    other = _other_actor(mesh)
    fid = _own_fiducials(ict, layout)
    _, _, labels, vid = ict
    fid_b = Fiducials(fid.names, other.vertices[[vid[labels.index(layout.marker_on(n))] for n in fid.names]])
    ab = retarget(take, layout, other, target_fiducials=fid_b, build=False)
    ba = retarget(ab.take, layout, mesh, target_fiducials=fid, build=False, stabilized=True)
    order = [take.labels.index(lab) for lab in ba.take.labels]
    err = np.linalg.norm(ba.take.positions - head_pos[:, order], axis=-1)
    # Measured: max 0.11 mm, RMS 0.033 mm (the two warps are inverse only at the fiducials;
    # the neutral is re-snapped to the surface each way). Bounds with about 3x headroom.
    assert err.max() < 0.3 and np.sqrt((err**2).mean()) < 0.1
    # displacements through both Jacobians: J_BA J_AB ~ I
    d_err = np.linalg.norm((ba.take.positions - ba.take.positions[0]) - (head_pos[:, order] - head_pos[0, order]), axis=-1)
    assert d_err.max() < 0.05  # measured 0.012 mm


def test_gains_and_nan(ict, layout):
    take, head_pos, _ = _take(ict, head_motion=False)
    pos = take.positions.copy()
    j = take.labels.index("Mouth_Down")
    pos[5, j] = np.nan
    take = take.replace(positions=pos)
    r = retarget(take, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), gains={"mouth": 2.0}, build=False)
    k = r.take.labels.index("Mouth_Down")
    assert np.isnan(r.take.positions[5, k]).all()  # NaN stays NaN
    m = r.take.labels.index("Mouth_Up")
    d = r.take.positions[:, m] - r.take.positions[0, m]
    np.testing.assert_allclose(d, 2.0 * (head_pos[:, take.labels.index("Mouth_Up")] - head_pos[0, take.labels.index("Mouth_Up")]), atol=1e-6)
    g = group_gains(layout, r.take.labels, {"mouth": 2.0, "lower_lip": 0.5})
    assert g[k] == 1.0 and g[m] == 2.0
    with pytest.raises(RetargetError, match="layout has groups"):
        group_gains(layout, r.take.labels, {"nope": 1.0})
    with pytest.raises(RetargetError, match=">= 0"):
        group_gains(layout, r.take.labels, {"mouth": -1})
    # a gain of 1e300 wrote markers infinite in the C3D's float32 (a take mimika refuses to read)
    with pytest.raises(RetargetError, match=r"gain for group 'mouth' must be at most 100 \(a factor on the group's motion\), got 1e\+300"):
        group_gains(layout, r.take.labels, {"mouth": 1e300})
    assert group_gains(layout, r.take.labels, {"mouth": 100.0})[m] == 100.0


def test_retarget_builds_the_target_rig(ict, layout):
    take, _, _ = _take(ict, F=4, head_motion=False)
    other = _other_actor(ict[0])
    fid = _own_fiducials(ict, layout)
    _, _, labels, vid = ict
    fid_b = Fiducials(fid.names, other.vertices[[vid[labels.index(layout.marker_on(n))] for n in fid.names]])
    r = retarget(take, layout, other, target_fiducials=fid_b)
    assert r.rig.labels == r.take.labels
    np.testing.assert_allclose(r.rig.rest_markers, r.take.positions[0], atol=1e-9)
    # the rig is of the target mesh, with the triangulation made on the source neutral (step 6)
    np.testing.assert_array_equal(r.rig.vertices, other.vertices)
    np.testing.assert_array_equal(r.rig.faces, other.faces)
    want = triangulate_markers(r.source.positions[0], r.take.labels, layout)
    np.testing.assert_array_equal(r.rig.triangles, want)


def test_errors(ict, layout):
    take, _, _ = _take(ict, F=3, head_motion=False)
    with pytest.raises(RetargetError, match="neutral frame index"):
        retarget(take, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), neutral_frame=9)
    few = Fiducials(("pronasale", "nasion", "pogonion"), np.zeros((3, 3)) + np.arange(3)[:, None])
    with pytest.raises(RetargetError, match="share 3 fiducials"):
        retarget(take, layout, ict[0], target_fiducials=few, build=False)
    lay = MarkerLayout(("a", "b"))
    with pytest.raises(RetargetError, match="a rig needs >= 3"):
        retarget(take, lay, ict[0], build=False)
    pos = take.positions.copy()
    pos[0, take.labels.index("Mouth_Up")] = np.nan  # missing in the neutral frame: another frame would do
    with pytest.raises(RetargetError, match=r"missing \['Mouth_Up'\] \(fill gaps or pick another frame\)$"):
        retarget(take.replace(positions=pos), layout, ict[0], target_fiducials=_own_fiducials(ict, layout), build=False)
    pos[:, take.labels.index("Mouth_Up")] = np.nan  # never seen: no frame would do
    with pytest.raises(RetargetError, match=r"\['Mouth_Up'\] is never seen in the take: leave it out of the layout$"):
        retarget(take.replace(positions=pos), layout, ict[0], target_fiducials=_own_fiducials(ict, layout), build=False)


@pytest.mark.slow
def test_jaw_onto_the_scanned_head_end_to_end(samples, layout):
    """A real AnimFace take onto the real scan, fiducials found automatically, rig built."""
    import warnings

    from mimika.engine import deform, fill_gaps
    from mimika.io import load_fiducial_template, read_mesh, read_take

    take = read_take(samples / "animface" / "Jaw.c3d")
    res = None if take.residuals is None else take.residuals[::40]
    take = take.replace(positions=take.positions[::40], residuals=res, rate=take.rate / 40)  # 40 frames
    head = read_mesh(samples / "lee-perry-smith-head" / "LeePerrySmith.glb")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = retarget(fill_gaps(take, layout), layout, head, template=load_fiducial_template())
    rig = r.rig
    # the face moves, the back of the head and the shoulders do not
    z = head.vertices[:, 2]
    back = z < np.percentile(z, 30)
    assert rig.static[back].all()
    assert 0.2 < (~rig.static).mean() < 0.7
    assert rig.triangles.shape[0] >= 50  # the source triangulation carried over (58 measured)
    # the smaller target face gets proportionally smaller motion
    assert 0.5 < r.warp.scale < 0.9
    p = deform(rig, r.take.positions)
    assert np.isfinite(p).all()
    chin = r.take.labels.index("Chin")
    src_move = np.linalg.norm(r.source.positions[:, chin] - r.source.positions[0, chin], axis=1).max()
    tgt_move = np.linalg.norm(r.take.positions[:, chin] - r.take.positions[0, chin], axis=1).max()
    assert 0.4 * src_move < tgt_move < 1.1 * src_move


def test_source_fiducials_rig_params_and_placement_tolerance_are_used(ict, layout):
    """The optional arguments change the result the way their docs say."""
    from mimika.engine.retarget import source_fiducials_from_take

    take, head_pos, _ = _take(ict, F=4, head_motion=False)
    fid = _own_fiducials(ict, layout)
    base = retarget(take, layout, ict[0], target_fiducials=fid, build=False)
    # source fiducials: the default is the neutral's fiducial markers; given explicitly, the same
    labels = base.take.labels
    src = source_fiducials_from_take(base.source.positions[0], labels, layout)
    same = retarget(take, layout, ict[0], target_fiducials=fid, source_fiducials=src, build=False)
    np.testing.assert_allclose(same.take.positions, base.take.positions, atol=1e-9)
    # a source actor twice as large: the warp halves, so do the displacements
    big = Fiducials(src.names, 2.0 * src.points)
    half = retarget(take, layout, ict[0], target_fiducials=fid, source_fiducials=big, build=False)
    np.testing.assert_allclose(half.warp.scale, 0.5, rtol=1e-6)
    d_half = half.take.positions - half.take.positions[0]
    np.testing.assert_allclose(d_half, 0.5 * (base.take.positions - base.take.positions[0]), atol=1e-6)
    # rig_params reach build_rig
    r = retarget(take, layout, ict[0], target_fiducials=fid, rig_params={"falloff": 0.0, "smooth_iterations": 0})
    p = r.rig.provenance["parameters"]
    assert p["falloff"] == 0.0 and p["smooth_iterations"] == 0 and r.rig.band.sum() == 0
    # onto another face the warped markers sit off its surface: a zero tolerance sends them to the
    # closest surface point (fallbacks), a generous one lets Eq. 2's normal line reach the surface
    other = _other_actor(ict[0])
    _, _, labs, vid = ict
    fid_b = Fiducials(fid.names, other.vertices[[vid[labs.index(layout.marker_on(n))] for n in fid.names]])
    fall = {tol: retarget(take, layout, other, target_fiducials=fid_b, placement_tolerance=tol, build=False).report["placement_fallbacks"]
            for tol in (0.0, 50.0)}
    assert len(fall[0.0]) > 10 and len(fall[50.0]) < len(fall[0.0])


def test_a_take_stabilised_already_is_warned_about(ict, layout):
    """Retargeting a take whose rigid markers are still (`mimika clean --stabilize` output) loses
    its head motion: said. A take with head motion, or stabilized=True, is not warned about."""
    import warnings

    still, _, _ = _take(ict, F=4, head_motion=False)
    with pytest.warns(MimikaWarning, match=r"rigid markers do not move .* retarget the raw take to keep it"):
        retarget(still, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), build=False)
    moving, _, _ = _take(ict, F=4)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MimikaWarning)
        retarget(moving, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), build=False)
        retarget(still, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), build=False, stabilized=True)
    # with a neutral take of another session (another head pose), a still take's head transform
    # is constant but not the identity: still said; a moving take still is not
    G = np.eye(4)
    c, s = np.cos(0.1), np.sin(0.1)
    G[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    G[:3, 3] = [20.0, -5.0, 8.0]
    session = still.replace(positions=apply_transforms(still.positions, G))
    with pytest.warns(MimikaWarning, match=r"rigid markers do not move"):
        retarget(still, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), build=False, neutral_take=session)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MimikaWarning)
        retarget(moving, layout, ict[0], target_fiducials=_own_fiducials(ict, layout), build=False, neutral_take=session)


def test_a_take_in_the_wrong_units_is_warned_about(ict, layout):
    """The warp does not care about scale, so a take in metres labelled mm would retarget and hide
    the mistake: its span is said. The real-size take is not warned about."""
    import warnings

    take, _, _ = _take(ict, F=3)
    fid = _own_fiducials(ict, layout)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MimikaWarning)
        retarget(take, layout, ict[0], target_fiducials=fid, build=False)
    for factor, span in ((1e-3, r"0\.\d+ mm"), (1e3, r"[\d.]+e\+05 mm")):
        scaled = take.replace(positions=take.positions * factor)
        with pytest.warns(MimikaWarning, match=rf"the take's markers span {span} in its neutral frame, where a face's markers span 30-600 mm: check its units"):
            retarget(scaled, layout, ict[0], target_fiducials=fid, build=False)

    # with a neutral take, each of the two is checked and named: before, a take in metres beside a
    # neutral take in mm was not warned about at all, and a neutral take in metres was called the take
    with warnings.catch_warnings():
        warnings.simplefilter("error", MimikaWarning)
        retarget(take, layout, ict[0], target_fiducials=fid, build=False, neutral_take=take)
    small = take.replace(positions=take.positions * 1e-3)
    with pytest.warns(MimikaWarning, match=rf"the take's markers span 0\.\d+ mm in frame {take.first_frame}, where a face"):
        retarget(small, layout, ict[0], target_fiducials=fid, build=False, neutral_take=take)
    with pytest.warns(MimikaWarning, match=r"the neutral take's markers span 0\.\d+ mm in its neutral frame, where a face"):
        retarget(take, layout, ict[0], target_fiducials=fid, build=False, neutral_take=small)


def test_frames_the_stabilisation_cannot_fit_are_warned_about(ict, layout):
    """Two of the four rigid markers hidden over frames 4-7 (a hand on the forehead): those frames
    get no head pose, so every marker in them came out NaN, and the head transforms too, with no
    word; mimika render and export-usd then refused the whole take and a job blamed 'no visible
    marker'. Said now, with the frames; a take whose rigid markers are all seen is not."""
    import warnings

    take, _, _ = _take(ict, F=10)
    fid = _own_fiducials(ict, layout)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MimikaWarning)
        retarget(take, layout, ict[0], target_fiducials=fid, build=False)
    pos = np.array(take.positions)
    pos[4:8, [take.index("ForeHead_L"), take.index("ForeHead_R")]] = np.nan
    pos[9, [take.index("NoseTop"), take.index("ForeHead_M")]] = np.nan
    hidden = take.replace(positions=pos)
    with pytest.warns(MimikaWarning, match=r"head stabilisation failed in 5 of 10 frames \(file frames 5-8, 10\): "
                                           r"fewer than 3 of the rigid markers \['ForeHead_M', 'ForeHead_L', "
                                           r"'ForeHead_R', 'NoseTop'\] seen there"):
        res = retarget(hidden, layout, ict[0], target_fiducials=fid, build=False)
    assert np.isnan(res.take.positions[4:8]).all() and np.isfinite(res.take.positions[:4]).all()
    np.testing.assert_allclose(np.flatnonzero(res.stabilization.failed), [4, 5, 6, 7, 9])
