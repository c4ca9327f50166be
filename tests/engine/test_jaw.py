"""fit_jaw: the jaw's rigid motion about a pivot from the markers on it (docs/rig.md, "The jaw").

On the ICT face's rig (its five jaw-line markers): known rotations about a known pivot come back
exactly, with and without the pivot's own travel; the pivot is the least-squares fixed point in the
directions the motion fixes and the jaw markers' centroid along the others; the angles follow the
head axes (open about +X drops the chin); missing markers drop out, frames with fewer than three
are NaN; any pivot reproduces the same motion; the real Jaw take on the scanned head opens with
the chin; bad input is one line.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from _rigdata import ict_face, ict_markers
from mimika.engine import Take, build_rig
from mimika.engine.jaw import fit_jaw
from mimika.errors import RigError

JAW = ("JawR2", "JawR1", "Chin", "JawL1", "JawL2")


@pytest.fixture(scope="module")
def rig():
    mesh, _, _ = ict_face()
    markers, _, layout = ict_markers()
    return build_rig(mesh, markers, layout)


def _moved(rig, R, pivot, travel=None):
    """(F, m, 3): every marker at rest, the jaw markers turned by R (F, 3, 3) about ``pivot`` and
    moved by ``travel`` (F, 3)."""
    F = len(R)
    P = np.repeat(rig.rest_markers[None], F, axis=0)
    idx = [rig.labels.index(lab) for lab in JAW]
    x = rig.rest_markers[idx] - pivot
    P[:, idx] = np.einsum("fij,kj->fki", R, x) + pivot + (0.0 if travel is None else travel[:, None, :])
    return P


def _turns(n, seed, open_max=30.0, side=3.0):
    rng = np.random.default_rng(seed)
    eul = np.stack([rng.uniform(-5, open_max, n), rng.uniform(-side, side, n), rng.uniform(-side, side, n)], axis=1)
    return eul, Rotation.from_euler("xyz", eul, degrees=True).as_matrix()


def test_known_turns_about_a_known_pivot_come_back(rig):
    idx = [rig.labels.index(lab) for lab in JAW]
    centroid = rig.rest_markers[idx].mean(axis=0)
    pivot = centroid + [0.0, 40.0, -70.0]  # above and behind the jaw line, in the mid-plane
    eul, R = _turns(50, seed=1, side=20.0)  # turns about every axis: the pivot is fixed in all three
    j = fit_jaw(rig, Take(rig.labels, _moved(rig, R, pivot), 60.0, first_frame=11), JAW)
    assert j.pivot_fitted == 3 and j.labels == JAW and j.rate == 60.0 and j.first_frame == 11
    np.testing.assert_allclose(j.pivot, pivot, atol=1e-8)
    np.testing.assert_allclose(j.transforms[:, :3, :3], R, atol=1e-10)
    np.testing.assert_allclose(j.angles, eul, atol=1e-8)
    np.testing.assert_allclose(j.translation, 0.0, atol=1e-8)
    np.testing.assert_allclose(j.residual, 0.0, atol=1e-8)
    np.testing.assert_array_equal(j.visible, 5)
    assert j.summary["fitted_frames"] == 50
    np.testing.assert_allclose(j.summary["open_max_deg"], eul[:, 0].max(), atol=1e-8)


def test_a_jaw_that_only_opens_keeps_the_centroid_along_its_axis(rig):
    """Opening about X fixes the pivot across X only: along X it keeps the jaw markers' rest
    centroid (the face's mid-plane), whatever the motion's own axis position there."""
    idx = [rig.labels.index(lab) for lab in JAW]
    centroid = rig.rest_markers[idx].mean(axis=0)
    pivot = centroid + [0.0, 40.0, -70.0]
    _, R = _turns(80, seed=2, side=0.0)
    j = fit_jaw(rig, _moved(rig, R, pivot), JAW)
    assert j.pivot_fitted == 2
    np.testing.assert_allclose(j.pivot, pivot, atol=1e-8)
    off = fit_jaw(rig, _moved(rig, R, pivot + [15.0, 0, 0]), JAW)  # the axis through a point 15 mm aside
    assert off.pivot_fitted == 2
    np.testing.assert_allclose(off.pivot, pivot, atol=1e-8)
    np.testing.assert_allclose(off.translation, 0.0, atol=1e-8)  # on the axis: no travel either way
    # a few degrees of side turn: the weak direction is fitted no longer, the pivot stays near
    _, R = _turns(80, seed=3, side=1.0)
    near = fit_jaw(rig, _moved(rig, R, pivot), JAW)
    assert near.pivot_fitted == 2 and np.linalg.norm(near.pivot - pivot) < 1.0
    # no turn at all: nothing is fitted
    still = fit_jaw(rig, _moved(rig, np.repeat(np.eye(3)[None], 4, axis=0), pivot), JAW)
    assert still.pivot_fitted == 0
    np.testing.assert_allclose(still.pivot, centroid, atol=1e-12)


def test_a_pivot_the_take_cannot_tell_keeps_the_centroid(rig):
    """A take that never turns the jaw by 5 degrees fits no direction, however exact; a direction
    whose standard error is over 10 mm (the pivot travels far from frame to frame) keeps the
    centroid, and the fitted ones stay within the bound."""
    idx = [rig.labels.index(lab) for lab in JAW]
    centroid = rig.rest_markers[idx].mean(axis=0)
    pivot = centroid + [0.0, 40.0, -70.0]
    R = Rotation.from_euler("xyz", np.random.default_rng(7).uniform(-2.5, 2.5, (40, 3)), degrees=True).as_matrix()
    small = fit_jaw(rig, _moved(rig, R, pivot), JAW)
    assert small.pivot_fitted == 0 and small.summary["pivot_error_mm"] == 0.0
    np.testing.assert_allclose(small.pivot, centroid, atol=1e-12)
    _, R = _turns(40, seed=8, side=0.0)
    exact = fit_jaw(rig, _moved(rig, R, pivot), JAW)
    travel = np.random.default_rng(9).normal(0.0, 40.0, (40, 3))
    loose = fit_jaw(rig, _moved(rig, R, pivot, travel), JAW)
    assert exact.pivot_fitted == 2 and loose.pivot_fitted < 2 and loose.summary["pivot_error_mm"] <= 10.0


def test_the_pivots_travel_is_the_translation(rig):
    idx = [rig.labels.index(lab) for lab in JAW]
    pivot = rig.rest_markers[idx].mean(axis=0) + [0.0, 40.0, -70.0]
    eul, R = _turns(40, seed=3)
    travel = np.random.default_rng(4).normal(0.0, 3.0, (40, 3))
    j = fit_jaw(rig, _moved(rig, R, pivot, travel), JAW, pivot=pivot)
    np.testing.assert_allclose(j.translation, travel, atol=1e-8)
    np.testing.assert_allclose(j.angles, eul, atol=1e-8)
    assert j.pivot_fitted == 0 and j.pivot.tolist() == pivot.tolist()


def test_open_is_the_turn_about_x_that_drops_the_chin(rig):
    idx = [rig.labels.index(lab) for lab in JAW]
    pivot = rig.rest_markers[idx].mean(axis=0) + [0.0, 40.0, -70.0]
    R = Rotation.from_euler("x", [[10.0]], degrees=True).as_matrix()
    j = fit_jaw(rig, _moved(rig, R, pivot), JAW, pivot=pivot)
    np.testing.assert_allclose(j.angles[0], [10.0, 0.0, 0.0], atol=1e-9)
    chin = rig.labels.index("Chin")
    moved = _moved(rig, R, pivot)[0, chin]
    assert moved[1] < rig.rest_markers[chin, 1] - 5.0  # down


def test_missing_markers_drop_out_and_too_few_are_nan(rig):
    idx = [rig.labels.index(lab) for lab in JAW]
    pivot = rig.rest_markers[idx].mean(axis=0) + [0.0, 40.0, -70.0]
    eul, R = _turns(6, seed=5)
    P = _moved(rig, R, pivot)
    P[1, idx[:2]] = np.nan  # three left: still exact
    P[3, idx[:3]] = np.nan  # two left: no fit
    P[4] += np.random.default_rng(6).normal(0.0, 0.5, P[4].shape)  # noise: the residual says so
    j = fit_jaw(rig, P, JAW, pivot=pivot)
    np.testing.assert_array_equal(j.visible, [5, 3, 5, 2, 5, 5])
    np.testing.assert_allclose(j.angles[[0, 1, 2, 5]], eul[[0, 1, 2, 5]], atol=1e-8)
    assert np.isnan(j.transforms[3]).all() and np.isnan(j.angles[3]).all() and np.isnan(j.residual[3])
    assert 0.1 < j.residual[4] < 1.0 and j.residual[1] < 1e-8
    assert j.summary["fitted_frames"] == 5


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(-100, 100), st.floats(-100, 100), st.floats(-100, 100))
def test_any_pivot_gives_the_same_motion(rig, seed, px, py, pz):
    """x -> R (x - p) + p + d is the fitted rigid motion for every pivot p: the pivot splits it,
    it does not change it (local() is what a jaw joint bound at the pivot carries)."""
    _, R = _turns(5, seed=seed, side=10.0)
    rng = np.random.default_rng(seed)
    P = _moved(rig, R, rng.normal(0, 50, 3), rng.normal(0, 2, (5, 3)))
    j = fit_jaw(rig, P, JAW, pivot=[px, py, pz])
    Rl, tl = j.local()
    x = rng.normal(0, 80, (7, 3))
    via_joint = np.einsum("fij,kj->fki", Rl, x - j.pivot) + tl[:, None, :]
    direct = np.einsum("fij,kj->fki", j.transforms[:, :3, :3], x) + j.transforms[:, None, :3, 3]
    np.testing.assert_allclose(via_joint, direct, atol=1e-9)


def test_bad_input_is_refused(rig):
    P = rig.rest_markers
    cases = [
        (dict(labels=("Chin", "JawL1", "Nope")), "jaw markers must be rig markers, got 'Nope'"),
        (dict(labels=("Chin", "JawL1")), "three or more distinct labels"),
        (dict(labels=("Chin", "JawL1", "JawL1")), "three or more distinct labels"),
        (dict(pivot=[0, 0]), "the jaw pivot must be three finite numbers"),
        (dict(pivot=[0, 0, np.nan]), "the jaw pivot must be three finite numbers"),
        (dict(pivot=[0, 0, 1e300]), r"the jaw pivot must be three finite numbers within 1e\+06 mm of the origin"),
        (dict(pivot=["a", "b", "c"]), "the jaw pivot must be three finite numbers"),
        (dict(pivot=[1, None, 2]), "the jaw pivot must be three finite numbers"),
        (dict(take=P[:-1]), r"must be \(m, 3\) or \(F, m, 3\)"),
        (dict(take="markers"), "must be a Take or numbers"),
        (dict(take=np.full_like(P, np.inf)), "finite or NaN"),
    ]
    for kw, msg in cases:
        args = dict(rig=rig, take=P, labels=JAW)
        args.update(kw)
        with pytest.raises(RigError, match=msg):
            fit_jaw(**args)
    # three markers on one line at rest fix no turn about it
    flat = rig.rest_markers.copy()
    a, b = rig.labels.index("JawL1"), rig.labels.index("JawL2")
    flat[rig.labels.index("Chin")] = 0.5 * (flat[a] + flat[b])
    with pytest.raises(RigError, match="must not lie on one line at rest"):
        fit_jaw(dataclasses.replace(rig, rest_markers=flat), P, ("Chin", "JawL1", "JawL2"))


def test_the_real_jaw_take_opens_with_the_chin():
    """AnimFace Jaw retargeted onto the scanned head (tests/render/scene.py): the open angle
    follows the chin's drop, the fitted pivot lies above and behind the chin, the side turn stays
    small, and the skin slides about 2 mm on the fit (measured: r 0.954, 27.8 degrees open,
    2.2 mm RMS)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "render"))
    from scene import jaw_scene

    rig, pos, _, take = jaw_scene("Jaw")
    labels = ("Chin", "Chin_R1", "Chin_R2", "Chin_L1", "Chin_L2")
    j = fit_jaw(rig, pos, labels)
    chin = rig.labels.index("Chin")
    drop = rig.rest_markers[chin, 1] - pos[:, chin, 1]
    assert np.corrcoef(j.angles[:, 0], drop)[0, 1] > 0.9
    assert 20.0 < j.summary["open_max_deg"] < 40.0 and j.summary["lateral_max_abs_deg"] < 6.0
    above, behind = j.pivot[1] - rig.rest_markers[chin, 1], rig.rest_markers[chin, 2] - j.pivot[2]
    assert above > 10.0 and behind > 20.0
    assert 1.0 < j.summary["residual_rms_mm"] < 3.5 and j.pivot_fitted == 2
