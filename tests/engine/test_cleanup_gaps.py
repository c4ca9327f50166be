"""Gap filling (METHOD.md §10): exactness on rigid motion and cubics, real AnimFace fill errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.transform import Rotation

from mimika.engine import MarkerLayout, Take, fill_gaps, fill_gaps_report
from mimika.engine.cleanup import runs
from mimika.engine.gaps import knock_out, neighbour_table
from mimika.errors import RecordError
from mimika.io import read_take

TAKES = ("Cheeks", "Eyebrows", "Jaw", "Nose")


@pytest.fixture(scope="module")
def animface(animface_dir):
    return {n: read_take(animface_dir / f"{n}.csv") for n in TAKES}


def rigid_take(rng, F=40, m=8) -> tuple[Take, np.ndarray]:
    """Markers of a rigid body under a smooth random motion; returns the take and the body points."""
    body = rng.normal(scale=40.0, size=(m, 3))
    t = np.linspace(0, 1, F)
    rot = Rotation.from_rotvec(np.outer(np.sin(3 * t), rng.normal(size=3)) * 0.3)
    trans = np.outer(t**2, rng.normal(scale=20.0, size=3))
    pos = np.einsum("fij,mj->fmi", rot.as_matrix(), body) + trans[:, None, :]
    return Take(tuple(f"M{i}" for i in range(m)), pos, 60.0), body


def test_runs_finds_every_run():
    mask = np.array([[1, 0], [1, 1], [0, 1], [1, 0], [0, 0]], dtype=bool)
    col, start, stop = runs(mask)
    assert_array_equal(col, [0, 0, 1])
    assert_array_equal(start, [0, 3, 1])
    assert_array_equal(stop, [2, 4, 3])


def test_no_gaps_is_identity(animface):
    take = animface["Jaw"]
    out, rep = fill_gaps_report(take)
    assert_array_equal(out.positions, take.positions)
    assert rep.filled == () and rep.unfilled == ()


@given(seed=st.integers(0, 2**32 - 1), start=st.integers(0, 30), length=st.integers(1, 12))
def test_neighbour_fill_is_exact_for_rigid_motion(seed, start, length):
    rng = np.random.default_rng(seed)
    take, _ = rigid_take(rng)
    pos = np.array(take.positions)
    e = min(start + length, take.n_frames)
    pos[start:e, 3] = np.nan
    gappy = take.replace(positions=pos)
    before = np.array(gappy.positions)
    out, rep = fill_gaps_report(gappy, max_gap_frames=12, method="neighbours")
    assert_array_equal(gappy.positions, before)  # input untouched
    assert [g.method for g in rep.filled] == ["neighbours"]
    assert_allclose(out.positions, take.positions, atol=1e-8)


def test_spline_reproduces_a_cubic_trajectory():
    t = np.arange(50, dtype=np.float64)
    traj = np.stack([0.001 * t**3 - 0.05 * t**2 + t, 2 * t - 0.002 * t**3, 0.01 * t**2 + 3], axis=1)  # (F, 3)
    pos = np.stack([traj, traj + 10.0, traj * 0.5], axis=1)  # (F, 3, 3)
    gappy = pos.copy()
    gappy[20:31, 0] = np.nan
    out, rep = fill_gaps_report(Take(("a", "b", "c"), gappy, 60.0), max_gap_frames=11, method="spline")
    assert [(g.label, g.start, g.length, g.method) for g in rep.filled] == [("a", 21, 11, "spline")]
    assert_allclose(out.positions, pos, atol=1e-9)


def test_auto_falls_back_to_spline_without_three_neighbours():
    rng = np.random.default_rng(3)
    pos = np.cumsum(rng.normal(size=(30, 3, 3)), axis=0)
    pos[10:14, 0] = np.nan
    pos[12, 1] = np.nan  # only one neighbour stays visible over the gap
    out, rep = fill_gaps_report(Take(("a", "b", "c"), pos, 60.0))
    assert {g.label: g.method for g in rep.filled} == {"a": "spline", "b": "spline"}
    assert np.isfinite(out.positions).all()


def test_max_gap_in_seconds_and_frames():
    rng = np.random.default_rng(4)
    take, _ = rigid_take(rng, F=80)
    pos = np.array(take.positions)
    pos[5:20, 0] = np.nan  # 15 frames = 0.25 s at 60 Hz: filled by default
    pos[30:46, 1] = np.nan  # 16 frames: too long
    gappy = take.replace(positions=pos)
    out, rep = fill_gaps_report(gappy)
    assert rep.max_gap_frames == 15
    assert [(g.label, g.length) for g in rep.filled] == [("M0", 15)]
    assert [(g.label, g.start, g.length) for g in rep.unfilled] == [("M1", 31, 16)]
    assert "longer than max gap" in rep.unfilled[0].reason
    assert np.isnan(out.positions[30:46, 1]).all()
    assert_array_equal(fill_gaps(gappy, max_gap_frames=16).missing.sum(), 0)
    assert_array_equal(fill_gaps(gappy, max_gap=0.1).missing.sum(), 31)
    assert any("left 1 gaps missing" in line for line in rep.lines())


def test_gap_at_the_start_is_carried_by_neighbours_only():
    rng = np.random.default_rng(5)
    take, _ = rigid_take(rng)
    pos = np.array(take.positions)
    pos[:6, 2] = np.nan
    pos[-4:, 5] = np.nan
    gappy = take.replace(positions=pos)
    assert_allclose(fill_gaps(gappy).positions, take.positions, atol=1e-8)
    out, rep = fill_gaps_report(gappy, method="spline")
    assert len(rep.unfilled) == 2 and all("extrapolate" in g.reason for g in rep.unfilled)
    assert_array_equal(out.missing, gappy.missing)


def test_neighbours_follow_the_layout_triangles():
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 0], [0.5, 0.1, 0]], dtype=float)[None]
    take = Take(("a", "b", "c", "d", "e"), pos, 60.0)
    near = neighbour_table(take)
    assert_array_equal(near[0][:2], [4, 1])  # nearest first
    layout = MarkerLayout(labels=take.labels, triangles=(("a", "d", "c"),))
    meshed = neighbour_table(take, layout)
    assert_array_equal(meshed[0][:2], [2, 3])  # triangle partners first, nearest first among them


def test_bad_arguments_say_what_came():
    take = Take(("a", "b", "c"), np.zeros((4, 3, 3)), 60.0)
    with pytest.raises(RecordError, match="method must be one of"):
        fill_gaps(take, method="magic")
    with pytest.raises(RecordError, match="non-negative"):
        fill_gaps(take, max_gap=-1)
    with pytest.raises(RecordError, match="neighbours must be >= 3"):
        fill_gaps(take, neighbours=2)


# Fill error on the real AnimFace takes (mm RMS over the knocked-out samples): all four takes,
# 4 rounds of one gap in each of several markers at disjoint times, seed 7 (172 to 420 gaps per
# length). Measured (benchmarks/cleanup.py prints the same procedure):
# length      5      10     20     30     60
# neighbours  0.060  0.190  0.479  0.889  1.314
# spline      0.052  0.174  0.580  1.012  1.880
# The bounds leave about 50 % headroom.
BOUNDS = {5: (0.09, 0.08), 10: (0.28, 0.26), 20: (0.72, 0.87), 30: (1.3, 1.5), 60: (2.0, 2.8)}


def fill_errors(takes, length: int, *, rounds: int = 4, seed: int = 7) -> dict[str, float]:
    """RMS fill error (mm) of each method over knocked-out runs of ``length`` frames."""
    rng = np.random.default_rng(seed)
    err = {"neighbours": [], "spline": []}
    for _ in range(rounds):
        for take in takes:
            gappy = take.replace(positions=knock_out(take, length, rng))
            hole = gappy.missing
            for method in err:
                out, rep = fill_gaps_report(gappy, max_gap_frames=60, method=method)
                assert rep.unfilled == ()
                assert_array_equal(out.positions[~hole], take.positions[~hole])  # only the holes change
                err[method].append(out.positions[hole] - take.positions[hole])
    return {k: float(np.sqrt((np.concatenate(v) ** 2).sum(-1).mean())) for k, v in err.items()}


@pytest.mark.parametrize("length", sorted(BOUNDS))
def test_fill_error_on_animface(animface, length):
    rms = fill_errors([animface[n] for n in TAKES], length)
    assert rms["neighbours"] < BOUNDS[length][0]
    assert rms["spline"] < BOUNDS[length][1]
    if length >= 60:  # over long gaps the neighbours carry motion that a spline cannot guess
        assert rms["neighbours"] < 0.85 * rms["spline"]


def test_the_report_names_the_markers_filled_at_a_frame(animface):
    """What retarget warns about: the neutral frame's filled markers shape the rig."""
    t = animface["Jaw"]
    pos = t.positions.copy()
    a, b = t.labels.index("Leye_Up"), t.labels.index("Chin")
    pos[0:5, a] = np.nan  # file frames first..first+4
    pos[20:22, b] = np.nan
    _, rep = fill_gaps_report(t.replace(positions=pos, residuals=None))
    f0 = t.first_frame
    assert rep.filled_at(f0) == ("Leye_Up",) and rep.filled_at(f0 + 4) == ("Leye_Up",)
    assert rep.filled_at(f0 + 5) == () and rep.filled_at(f0 + 21) == ("Chin",) and rep.filled_at(f0 + 22) == ()


def test_an_unfilled_gap_says_why_for_the_method_asked(animface):
    """With method='spline' the reason named the neighbour fill, which was never tried."""
    t = animface["Jaw"]
    pos = t.positions.copy()
    pos[:6, t.labels.index("Chin")] = np.nan  # at the take's start: no spline past it
    _, rep = fill_gaps_report(t.replace(positions=pos, residuals=None), method="spline")
    assert [g.reason for g in rep.unfilled] == ["a spline does not extrapolate past the take's start"]


# found by a mutation review: the suite missed a change here
@pytest.mark.parametrize("context", [1, 2])
def test_the_spline_passes_through_context_frames_on_each_side_only(context):
    """Up to ``context`` valid frames on each side: with 1 the spline is the chord through the two
    bracketing samples; with 2, the cubic through four samples (one more on a side would change
    both on this trajectory, which no cubic reproduces)."""
    t = np.arange(30, dtype=np.float64)
    traj = np.stack([np.exp(t / 6.0), np.sin(t / 3.0), 0.05 * t**4], axis=1)  # (F, 3)
    pos = np.stack([traj, traj + 10.0, traj * 0.5], axis=1)
    gappy = pos.copy()
    gappy[12:16, 0] = np.nan
    out = fill_gaps(Take(("a", "b", "c"), gappy, 60.0), max_gap_frames=4, method="spline", context=context)
    rows = np.r_[12 - context : 12, 16 : 16 + context].astype(np.float64)
    coef = np.polyfit(rows, traj[rows.astype(int)], 2 * context - 1)  # the interpolant through them
    want = np.stack([np.polyval(coef[:, k], np.arange(12, 16)) for k in range(3)], axis=1)
    assert_allclose(out.positions[12:16, 0], want, rtol=1e-9, atol=1e-9)
