"""Label swaps (mimika.engine.swaps): the real AnimFace takes hold none; swaps put into them are
found at their frames and undone sample for sample, across gaps, under noise, at the take's start,
as three-way cycles; what the options bound is refused or left alone as documented."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_array_equal

from mimika.engine import Take, find_swaps, fix_swaps, fix_swaps_report
from mimika.engine.swaps import Swap, label_map
from mimika.errors import RecordError

from _takes import TAKES


def _swapped(take: Take, cols, start: int, stop: int, pos=None) -> np.ndarray:
    """A copy of the positions where columns ``cols`` take the markers of ``cols`` rolled by one
    over rows start:stop (a pair: exchanged)."""
    pos = np.array(take.positions if pos is None else pos)
    cols = list(cols)
    pos[start:stop, cols] = pos[start:stop, cols[1:] + cols[:1]]
    return pos


@pytest.mark.parametrize("name", TAKES)
def test_the_real_takes_hold_no_swaps(animface, name):
    take = animface[name]
    out, rep = fix_swaps_report(take)
    assert rep.swaps == () and rep.rounds == 1 and rep.converged
    assert out is take
    assert rep.lines() == ["swaps: none found (tolerance 3 mm, ratio 1.5)"]


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_injected_swaps_are_found_at_their_frames_and_undone_exactly(cheeks, data):
    """Up to three swaps of disjoint random pairs (any two of the 41 markers), each over fewer
    than half the frames, so the labelling most frames hold is the right one."""
    F, m = cheeks.n_frames, cheeks.n_markers
    k = data.draw(st.integers(1, 3))
    cols = data.draw(st.lists(st.integers(0, m - 1), min_size=2 * k, max_size=2 * k, unique=True))
    pos, want = cheeks.positions, []
    for a, b in zip(cols[::2], cols[1::2]):
        start = data.draw(st.integers(0, F - 1))
        length = data.draw(st.integers(1, min(F // 2 - 1, F - start)))
        pos = _swapped(cheeks, (a, b), start, start + length, pos)
        want.append(Swap(tuple(cheeks.labels[c] for c in sorted((a, b))), cheeks.first_frame + start, length))
    out, rep = fix_swaps_report(cheeks.replace(positions=pos))
    assert_array_equal(out.positions, cheeks.positions)
    assert_array_equal(out.residuals, cheeks.residuals)  # all 0 here: see test_a_residual_follows_its_sample
    assert sorted(rep.swaps, key=lambda s: (s.start, s.labels)) == sorted(want, key=lambda s: (s.start, s.labels))
    assert rep.n_samples == sum(2 * s.length for s in want)


def test_a_take_that_starts_swapped_is_mended_at_its_start(cheeks):
    pos = _swapped(cheeks, (28, 29), 0, 120)  # Mouth_Up <-> Mouth_Down for the first 120 of 400 frames
    out, rep = fix_swaps_report(cheeks.replace(positions=pos))
    assert_array_equal(out.positions, cheeks.positions)
    assert rep.swaps == (Swap(("Mouth_Up", "Mouth_Down"), 201, 120),)
    # More than half the frames swapped: the majority labelling is the swapped one, and it is kept.
    pos = _swapped(cheeks, (28, 29), 0, 280)
    out, rep = fix_swaps_report(cheeks.replace(positions=pos))
    assert_array_equal(out.positions, _swapped(cheeks, (28, 29), 0, 400))
    assert rep.swaps == (Swap(("Mouth_Up", "Mouth_Down"), 481, 120),)


def test_a_three_way_relabelling_is_one_cycle(cheeks):
    a, b, c = (cheeks.index(x) for x in ("Mouth_Lend", "Mouth_Rend", "Chin"))
    pos = _swapped(cheeks, (a, b, c), 100, 250)  # Lend holds Rend's marker, Rend Chin's, Chin Lend's
    out, rep = fix_swaps_report(cheeks.replace(positions=pos))
    assert_array_equal(out.positions, cheeks.positions)
    assert rep.swaps == (Swap(("Mouth_Lend", "Mouth_Rend", "Chin"), 301, 150),)
    assert rep.converged and rep.rounds > 2  # a cycle of three is two swaps at each end
    assert rep.lines()[1] == "  Mouth_Lend <- Mouth_Rend <- Chin <- Mouth_Lend frames 301-450 (150)"


def test_a_search_stopped_by_its_round_limit_says_so(cheeks, monkeypatch):
    import mimika.engine.swaps as swaps

    monkeypatch.setattr(swaps, "MAX_ROUNDS", 1)
    a, b, c = (cheeks.index(x) for x in ("Mouth_Lend", "Mouth_Rend", "Chin"))
    _, rep = fix_swaps_report(cheeks.replace(positions=_swapped(cheeks, (a, b, c), 100, 250)))
    assert not rep.converged and rep.rounds == 1
    assert rep.lines()[-1].startswith("swaps: stopped after 1 rounds with swaps still found")


def test_a_swap_across_a_gap_is_found_and_nan_stays_nan(cheeks):
    a, b = cheeks.index("Mouth_UpL1"), cheeks.index("Mouth_DownL")
    ref = np.array(cheeks.positions)
    ref[95:100, a] = np.nan  # one of the two lost for 5 frames, then handed back swapped
    ref[90:100, b] = np.nan  # the other for 10
    pos = _swapped(cheeks, (a, b), 100, 200, ref)
    out = fix_swaps(cheeks.replace(positions=pos))
    assert_array_equal(out.positions, ref)
    assert np.isnan(out.positions[95:100, a]).all() and np.isnan(out.positions[90:100, b]).all()


def test_a_swap_back_while_one_marker_is_lost_is_found_from_the_seen_one(cheeks):
    """Leye_Down and Leyebrow_M swapped over rows 100-199 and Leye_Down lost at rows 200-201: at
    row 200 only Leyebrow_M is seen, back on its own marker. Leye_Up lies between the two, so
    the pair (Leyebrow_M, Leye_Up) passes the ratio test there; Leye_Up's own fit refuses it."""
    d, b = cheeks.index("Leye_Down"), cheeks.index("Leyebrow_M")
    ref = np.array(cheeks.positions)
    ref[200:202, d] = np.nan
    pos = _swapped(cheeks, (d, b), 100, 200, ref)
    out, rep = fix_swaps_report(cheeks.replace(positions=pos))
    assert_array_equal(out.positions, ref)
    assert rep.swaps == (Swap(("Leyebrow_M", "Leye_Down"), 301, 100),)


def test_a_marker_between_two_swapped_ones_is_not_a_candidate(cheeks):
    """Leye_Up sits between Leyebrow_M and Leye_Down: with those two swapped, the pair of
    Leyebrow_M and Leye_Up passes the ratio test, and Leye_Up's own fit keeps it out."""
    from mimika.engine.swaps import _candidates

    d, b, u = (cheeks.index(x) for x in ("Leye_Down", "Leyebrow_M", "Leye_Up"))
    pos = _swapped(cheeks, (d, b), 100, 200)
    t, i, j, g, _, _ = _candidates(pos, 3.0, 1.5, 15, np.arange(cheeks.n_frames))
    assert sorted(zip(t.tolist(), i.tolist(), j.tolist())) == [(100, b, d), (200, b, d)]
    # the ratio test alone would take it: label Leyebrow_M shows Leye_Down's point D, Leye_Up is U
    D, B, U = cheeks.positions[100, [d, b, u]]
    keep, swapped = np.sum((D - B) ** 2), np.sum((U - B) ** 2) + np.sum((D - U) ** 2)
    assert 1.5 * swapped < keep


def test_a_test_whose_prediction_straddles_a_swap_waits_for_the_next_round(animface):
    """Nose: Rcheek_up <-> ForeHead_M over rows 662-667, Leyebrow_Inside lost over rows 666-671.
    At row 668 ForeHead_M's velocity spans the swap back (rows 667-668); tested in the round
    that takes the swap back, it paired ForeHead_M with the returning Leyebrow_Inside, a false
    swap to the end of the take."""
    t = animface["Nose"]
    ref = np.array(t.positions)
    ref[666:672, t.index("Leyebrow_Inside")] = np.nan
    pos = _swapped(t, (t.index("Rcheek_up"), t.index("ForeHead_M")), 662, 668, ref)
    out, rep = fix_swaps_report(t.replace(positions=pos))
    assert_array_equal(out.positions, ref)
    assert rep.swaps == (Swap(("ForeHead_M", "Rcheek_up"), 663, 6),)


def test_a_marker_back_from_a_gap_during_fast_motion_is_not_read_as_its_neighbour(animface):
    """Cheeks: Mouth_Down lost over rows 741-754 and Mouth_DownL over 741-758 while the mouth
    moves at 2.4 mm a frame. Back at row 755, Mouth_Down is 26 mm from its own prediction (its
    speed carried over the gap) and 14 mm from Mouth_DownL's; a label unseen the frame before is
    no evidence of a swap (the reviewer's case: 1,488 samples were relabelled)."""
    t = animface["Cheeks"]
    ref = np.array(t.positions)
    ref[741:755, t.index("Mouth_Down")] = np.nan
    ref[741:759, t.index("Mouth_DownL")] = np.nan
    out, rep = fix_swaps_report(t.replace(positions=ref))
    assert rep.swaps == ()
    assert_array_equal(out.positions, ref)


def test_markers_passing_each_other_fast_are_not_a_swap():
    """Two markers 1 mm apart across their paths, passing each other at 6 mm a frame each way:
    at the crossing each is where the other was a frame before. The velocity term predicts
    them; from their last positions alone every crossing would read as a swap."""
    F = 41
    x = 6.0 * (np.arange(F) - 20.5)
    pos = np.stack([np.stack([x, np.zeros(F), np.zeros(F)], 1), np.stack([-x, np.ones(F), np.zeros(F)], 1),
                    np.stack([np.zeros(F), np.full(F, 40.0), np.zeros(F)], 1)], axis=1)
    assert find_swaps(Take(("a", "b", "c"), pos, 60.0)) == ()


def test_a_max_age_under_one_frame_is_refused(cheeks):
    with pytest.raises(RecordError, match="swap max_age 0.01 s is under one frame at 60 Hz"):
        find_swaps(cheeks, max_age=0.01)


def test_a_marker_unseen_longer_than_max_age_is_not_tested(cheeks):
    a, b = cheeks.index("Mouth_UpL1"), cheeks.index("Mouth_DownL")
    ref = np.array(cheeks.positions)
    ref[230:250, a] = np.nan  # 20 frames = 0.33 s > the default 0.25 s, then swapped to the end
    pos = _swapped(cheeks, (a, b), 250, 400, ref)
    assert find_swaps(cheeks.replace(positions=pos)) == ()
    assert find_swaps(cheeks.replace(positions=pos), max_age=0.5) == (Swap(("Mouth_UpL1", "Mouth_DownL"), 451, 150),)


def test_noise_is_not_a_swap_and_a_swap_under_noise_is_found(cheeks, rng):
    noisy = cheeks.positions + rng.normal(scale=0.5, size=cheeks.positions.shape)  # 0.5 mm per axis
    assert find_swaps(cheeks.replace(positions=noisy)) == ()
    i, j = cheeks.index("Leyebrow_Inside"), cheeks.index("Eyebrow_Center")  # the closest pair, ~10 mm
    out = fix_swaps(cheeks.replace(positions=_swapped(cheeks, (i, j), 150, 300, noisy)))
    assert_array_equal(out.positions, noisy)


def test_markers_closer_than_the_tolerance_are_not_read_as_swapped():
    """Two markers 2 mm apart on a moving body: their exchange gains 2 * 2^2 = 8 mm^2, under the
    default 2 * 3^2 = 18 and over 2 * 1^2 = 2 with a 1 mm tolerance."""
    F = 60
    path = np.stack([np.linspace(0, 30, F), np.sin(np.linspace(0, 3, F)) * 10, np.zeros(F)], axis=1)
    pos = path[:, None, :] + np.array([[0.0, 0, 0], [2.0, 0, 0], [0, 40.0, 0]])
    take = Take(("a", "b", "c"), pos, 60.0)
    swapped = take.replace(positions=_swapped(take, (0, 1), 30, 45))
    assert find_swaps(swapped) == ()
    assert find_swaps(swapped, tolerance=1.0) == (Swap(("a", "b"), 31, 15),)


def test_the_mend_does_not_depend_on_the_column_order(cheeks, rng):
    pos = _swapped(cheeks, (3, 7), 50, 150)
    order = rng.permutation(cheeks.n_markers)
    shuffled = Take(tuple(cheeks.labels[k] for k in order), pos[:, order], cheeks.rate, cheeks.first_frame)
    assert_array_equal(fix_swaps(shuffled).positions, cheeks.positions[:, order])
    cols, _, _ = label_map(shuffled)
    assert {tuple(sorted(map(int, r))) for r in cols} == {tuple(range(cheeks.n_markers))}  # each row a permutation


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"tolerance": 0}, "swap tolerance must be a finite number > 0, got 0"),
        ({"tolerance": float("nan")}, "swap tolerance must be a finite number > 0, got nan"),
        ({"tolerance": "3"}, "swap tolerance must be a finite number > 0, got '3'"),
        ({"ratio": 1.0}, "swap ratio must be a finite number > 1, got 1.0"),
        ({"max_age": -0.1}, "swap max_age must be a finite number >= 0, got -0.1"),
        ({"max_age": True}, "swap max_age must be a finite number >= 0, got True"),
    ],
)
def test_bad_options_are_refused(cheeks, kw, needle):
    with pytest.raises(RecordError) as exc:
        fix_swaps(cheeks, **kw)
    assert str(exc.value) == needle


def test_two_swaps_of_one_round_that_share_a_marker_are_both_undone(cheeks):
    """Mouth_Up <-> Mouth_Down over rows 50-199 and, inside it, the label Mouth_Up (then showing
    Mouth_Down's marker) exchanged with NoseTop over rows 100-149. One round finds all four events;
    the one at row 100 must exchange the columns that hold those markers once the swap at row 50
    is undone. Mouth_Up is lost over rows 75-124, so a later round cannot test row 100 again and
    mend a wrong exchange there."""
    up, down, nose = (cheeks.index(x) for x in ("Mouth_Up", "Mouth_Down", "NoseTop"))
    ref = np.array(cheeks.positions)
    ref[75:125, up] = np.nan
    pos = _swapped(cheeks, (up, down), 50, 200, ref)
    pos = _swapped(cheeks, (up, nose), 100, 150, pos)
    out, rep = fix_swaps_report(cheeks.replace(positions=pos))
    assert_array_equal(out.positions, ref)
    assert rep.rounds == 2


def test_the_majority_labelling_is_taken_for_each_group_of_swapped_labels(cheeks):
    """Three pairs, each swapped over its own 30 % of the take and right over the other 70 %:
    every pair is mended where it was swapped. Taken over whole frames instead, the labellings
    are 120 frames each (only the first pair swapped; the first and second pair's mends; the first
    and third's) and 40 frames (the first pair's mend alone), and the tie would keep the first
    pair swapped where it was right."""
    pairs = [(cheeks.index(a), cheeks.index(b)) for a, b in
             (("Mouth_Up", "Mouth_Down"), ("ForeHead_M", "ForeHead_L"), ("Reye_Inside", "Reye_Outside"))]
    pos = cheeks.positions
    for k, pair in enumerate(pairs):
        pos = _swapped(cheeks, pair, 120 * k, 120 * (k + 1), pos)
    out, rep = fix_swaps_report(cheeks.replace(positions=pos))
    assert_array_equal(out.positions, cheeks.positions)
    assert [(s.start, s.length) for s in rep.swaps] == [(201, 120), (321, 120), (441, 120)]


def test_the_pair_test_memory_does_not_grow_with_the_square_of_the_markers():
    """200 markers (19,900 pairs) over 600 frames: the pair test works in blocks of a bounded
    number of (frame, pair) cells, so its peak stays near 100 MB (a block of 512 frames held
    about 1.2 GB here)."""
    import tracemalloc

    rng = np.random.default_rng(3)
    F, m = 600, 200
    grid = np.stack(np.meshgrid(np.arange(20.0), np.arange(10.0), [0.0]), -1).reshape(-1, 3) * 30.0
    pos = grid[None] + np.cumsum(rng.normal(scale=0.2, size=(F, m, 3)), axis=0)
    take = Take(tuple(f"m{k}" for k in range(m)), pos, 60.0)
    tracemalloc.start()
    try:
        assert find_swaps(take) == ()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 250e6, f"{peak / 1e6:.0f} MB"


def test_a_residual_follows_its_sample(cheeks):
    """The AnimFace residuals are all 0, so the tests above cannot see them move: here each
    marker has its own, swapped with its positions."""
    res = np.broadcast_to(np.arange(cheeks.n_markers, dtype=float), (cheeks.n_frames, cheeks.n_markers)) + 0.5
    a, b = cheeks.index("Mouth_Up"), cheeks.index("Mouth_Down")
    res_swapped = np.array(res)
    res_swapped[100:200, [a, b]] = res[100:200, [b, a]]
    out = fix_swaps(cheeks.replace(positions=_swapped(cheeks, (a, b), 100, 200), residuals=res_swapped))
    assert_array_equal(out.positions, cheeks.positions)
    assert_array_equal(out.residuals, res)
