"""Faces turned over (mimika.engine.turned_faces): the QC measure of docs/rig.md's known limits."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from _rigdata import ict_face, ict_markers
from mimika.engine import Rig, build_rig, deform, turned_faces
from mimika.errors import RecordError


@pytest.fixture(scope="module")
def ict():
    mesh, names, deltas = ict_face()
    markers, ids, layout = ict_markers()
    rig = build_rig(mesh, markers, layout)
    return rig, ids, names, deltas


def _brute(rig, positions):
    """Frame by frame, face by face in numpy: the turned faces' rest area (test-only loop)."""
    f, v0 = rig.faces, rig.vertices
    out = []
    for p in positions:  # a few frames
        v = deform(rig, p)
        turned = 0.0
        for a, b, c in f:
            n0 = np.cross(v0[b] - v0[a], v0[c] - v0[a])
            n1 = np.cross(v[b] - v[a], v[c] - v[a])
            if np.dot(n0, n1) < 0:
                turned += 0.5 * np.linalg.norm(n0)
        out.append(turned)
    return np.array(out)


def test_the_rest_pose_turns_nothing_and_strong_motion_turns_faces_where_the_brute_force_says(ict):
    rig, ids, names, deltas = ict
    rest = rig.rest_markers
    jaw = deltas[names.index("jawOpen")][ids]
    poses = np.stack([rest, rest + jaw, rest + 3.0 * jaw, rest - 3.0 * jaw])
    folds = turned_faces(rig, poses, frame_numbers=[11, 12, 13, 14], chunk=3)  # a chunk boundary inside
    assert folds.area[0] == 0.0 and folds.area[-1] > 0.0
    assert_allclose(folds.area, _brute(rig, poses), rtol=1e-9, atol=1e-9)
    assert folds.frames.shape == (len(rig.faces),) and folds.frames.max() <= 3
    frame, mm2 = folds.worst
    assert frame == 11 + int(np.argmax(folds.area)) and mm2 == folds.area.max()
    line = folds.lines(threshold=0.0)[0]
    assert f"worst frame {frame} ({mm2:.0f} mm² of rest area)" in line
    assert f"{int((folds.area > 0).sum())} of 4 frames over 0 mm²" in line
    # static faces never turn: the area is the expressive region's
    static_faces = rig.static[rig.faces].all(axis=1)
    assert_array_equal(folds.frames[static_faces], 0)


def test_a_missing_marker_leaves_its_faces_unjudged_not_nan(ict):
    rig, ids, names, deltas = ict
    pos = rig.rest_markers + 3.0 * deltas[names.index("jawOpen")][ids]
    gap = pos.copy()
    gap[rig.index("Chin")] = np.nan
    a, b = turned_faces(rig, pos), turned_faces(rig, gap)
    assert np.isfinite(b.area).all() and b.area[0] <= a.area[0]


def test_bad_shapes_are_refused(ict):
    rig = ict[0]
    m = rig.n_markers
    with pytest.raises(RecordError, match=rf"positions must be \(F, {m}, 3\)"):
        turned_faces(rig, np.zeros((2, m - 1, 3)))
    with pytest.raises(RecordError, match=r"frame_numbers must be \(2,\)"):
        turned_faces(rig, np.zeros((2, m, 3)), frame_numbers=[1])


def test_the_worst_frame_is_the_first_of_those_that_tie():
    from mimika.engine import Folds

    # the same faces turned in consecutive frames give areas equal but for float rounding
    f = Folds(np.array([1.0, 3.0 * (1 - 1e-12), 3.0, 2.0]), np.zeros(2, dtype=np.int64), np.array([7, 8, 9, 10]))
    assert f.worst == (8, 3.0 * (1 - 1e-12))
    assert Folds(np.array([1.0, 2.0, 3.0]), np.zeros(2, dtype=np.int64), np.array([1, 2, 3])).worst == (3, 3.0)


def test_a_frame_with_every_marker_missing_is_nan_not_fold_free(ict):
    """A frame nothing can be judged in says so: NaN, passed over by worst and the count."""
    rig, ids, names, deltas = ict
    bent = rig.rest_markers + 3.0 * deltas[names.index("jawOpen")][ids]
    poses = np.stack([bent, np.full_like(bent, np.nan), rig.rest_markers])
    folds = turned_faces(rig, poses, frame_numbers=[5, 6, 7])
    assert folds.area[0] > 0 and np.isnan(folds.area[1]) and folds.area[2] == 0
    assert folds.worst == (5, folds.area[0]) and folds.not_judged == 1
    assert "1 frame not judged (missing markers)" in folds.lines()[0]
    none = turned_faces(rig, np.full((4, rig.n_markers, 3), np.nan))
    assert np.isnan(none.area).all() and np.isnan(none.worst[1]) and none.frames_over() == 0
    assert none.lines() == ["folds: none of the 4 frames could be judged (every face that can move has a missing vertex in each)"]


def test_bad_chunk_and_frame_numbers_are_refused(ict):
    rig = ict[0]
    pos = np.repeat(rig.rest_markers[None], 2, axis=0)
    with pytest.raises(RecordError, match="chunk must be a whole number"):
        turned_faces(rig, pos, chunk=float("nan"))
    with pytest.raises(RecordError, match="frame_numbers must be whole numbers"):
        turned_faces(rig, pos, frame_numbers=[1.0, float("nan")])


def _one_face_rig(static_vertex: bool = False) -> Rig:
    """One face whose corner i follows marker i with weight 1 (vertex 2 static if asked)."""
    pts = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    infl = np.repeat(np.arange(3, dtype=np.int32)[:, None], 6, axis=1)
    w = np.zeros((3, 6), dtype=np.float32)
    w[:, 0] = 1.0
    static = np.array([False, False, static_vertex])
    w[static], infl[static] = 0.0, 0
    return Rig(labels=("a", "b", "c"), rest_markers=pts, vertices=pts, faces=np.array([[0, 1, 2]]),
               triangles=np.array([[0, 1, 2]], dtype=np.int32), owner=np.where(static, -1, 0).astype(np.int32),
               influences=infl, weights=w, static=static)


# found by a mutation review: the suite missed a change here
def test_a_face_collapsed_to_a_line_is_not_turned_over():
    """Turned over means n_frame . n_rest < 0: a face squashed flat (its deformed normal 0) is
    not, a mirrored one is."""
    rig = _one_face_rig()
    rest = rig.rest_markers
    collapsed, mirrored = rest.copy(), rest.copy()
    collapsed[2] = rest[0]  # corner 2 onto corner 0: zero area
    mirrored[2] = [0.0, -10.0, 0.0]
    folds = turned_faces(rig, np.stack([rest, collapsed, mirrored]))
    assert_array_equal(folds.area, [0.0, 0.0, 50.0])
    assert_array_equal(folds.frames, [1])


# found by a mutation review: the suite missed a change here
def test_a_face_with_a_static_corner_is_judged():
    """Only faces whose corners are all static never move; one static corner is not enough."""
    rig = _one_face_rig(static_vertex=True)
    moved = rig.rest_markers.copy()
    moved[1] = [-10.0, 0.0, 0.0]  # corner 1 across corner 0: the face turns over
    folds = turned_faces(rig, np.stack([rig.rest_markers, moved]))
    assert_array_equal(folds.area, [0.0, 50.0])
    assert_array_equal(folds.frames, [1])
