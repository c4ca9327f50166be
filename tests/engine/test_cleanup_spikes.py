"""Spikes (mimika.engine.spikes): the real AnimFace takes hold none; spikes put into them are
found sample for sample, become gaps the gap fill restores, and what the options bound is left
alone as documented."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from mimika.engine import Take, fill_gaps, find_spikes, remove_spikes, remove_spikes_report
from mimika.engine.spikes import Spike, _weights
from mimika.errors import RecordError

from _takes import TAKES


def _spiked(take: Take, spikes, pos=None) -> np.ndarray:
    """Positions with each (column, row, length, offset (3,)) added over its run."""
    pos = np.array(take.positions if pos is None else pos)
    for c, r, k, off in spikes:
        pos[r:r + k, c] += off
    return pos


@pytest.mark.parametrize("name", TAKES)
def test_the_real_takes_hold_no_spikes(animface, name):
    take = animface[name]
    out, rep = remove_spikes_report(take)
    assert rep.spikes == () and out is take and rep.rounds == 1
    assert rep.lines() == ["spikes: none found (threshold 5 mm, up to 3 frames)"]


def test_the_cubic_weights_reproduce_cubics():
    """The Lagrange weights through x = -2, -1, k, k + 1 are exact on any cubic."""
    rng = np.random.default_rng(0)
    for k in (1, 2, 3, 5):
        c = rng.normal(size=4)
        f = lambda x: c[0] + c[1] * x + c[2] * x**2 + c[3] * x**3  # noqa: E731
        xs = np.array([-2.0, -1.0, k, k + 1.0])
        assert_allclose(_weights(k) @ f(xs), f(np.arange(k)), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_injected_spikes_are_found_sample_for_sample_and_the_gap_fill_restores_them(cheeks, data):
    """Up to five spikes of 1-3 frames, 6-40 mm in any direction, on any markers, at least 6
    frames from the take's ends and from each other on one marker."""
    F, m = cheeks.n_frames, cheeks.n_markers
    spikes, used = [], {}
    for _ in range(data.draw(st.integers(1, 5))):
        c = data.draw(st.integers(0, m - 1))
        k = data.draw(st.integers(1, 3))
        r = data.draw(st.integers(6, F - k - 6))
        if any(r2 - 6 - k < r < r2 + k2 + 6 for r2, k2 in used.get(c, ())):
            continue
        az, el = data.draw(st.floats(0.0, 2 * np.pi)), data.draw(st.floats(-np.pi / 2, np.pi / 2))
        off = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]) * data.draw(st.floats(6.0, 40.0))
        used.setdefault(c, []).append((r, k))
        spikes.append((c, r, k, off))
    pos = _spiked(cheeks, spikes)
    out, rep = remove_spikes_report(cheeks.replace(positions=pos))
    want = np.zeros((F, m), bool)
    for c, r, k, _ in spikes:
        want[r:r + k, c] = True
    assert_array_equal(out.missing, want)
    assert sorted((s.label, s.start, s.length) for s in rep.spikes) == sorted(
        (cheeks.labels[c], cheeks.first_frame + r, k) for c, r, k, _ in spikes)
    assert all(s.distance > 5.0 for s in rep.spikes)
    assert_array_equal(out.positions[~want], cheeks.positions[~want])  # the other samples as they were
    assert np.isnan(out.residuals[want]).all()  # a removed sample has no residual
    filled = fill_gaps(out)
    assert_allclose(filled.positions, cheeks.positions, atol=0.5)


def test_noise_is_not_a_spike_and_a_spike_under_noise_is_found(cheeks, rng):
    noisy = cheeks.positions + rng.normal(scale=0.3, size=cheeks.positions.shape)
    assert find_spikes(cheeks.replace(positions=noisy)) == ()
    c = cheeks.index("Mouth_Lend")
    pos = _spiked(cheeks, [(c, 150, 2, np.array([0.0, 8.0, 0.0]))], noisy)
    assert [(s.label, s.start, s.length) for s in find_spikes(cheeks.replace(positions=pos))] == [("Mouth_Lend", 351, 2)]


def test_the_threshold_and_the_length_bound_what_is_a_spike(cheeks):
    c = cheeks.index("Chin")
    small = _spiked(cheeks, [(c, 100, 1, np.array([4.0, 0.0, 0.0]))])  # 4 mm: under the default 5
    assert find_spikes(cheeks.replace(positions=small)) == ()
    assert [s.start for s in find_spikes(cheeks.replace(positions=small), threshold=3.0)] == [301]
    long = _spiked(cheeks, [(c, 100, 4, np.array([0.0, 0.0, 12.0]))])  # 4 frames: longer than the default 3
    assert [(s.start, s.length) for s in find_spikes(cheeks.replace(positions=long), max_frames=4)] == [(301, 4)]
    # with the default 3 it is not removed whole: its two middle samples are kept
    kept = remove_spikes(cheeks.replace(positions=long))
    assert not kept.missing[101:103, c].any()


def test_a_spike_near_the_ends_or_a_gap_is_not_tested_and_spoils_no_neighbour(cheeks):
    """Two-frame spikes at rows 1-2 and 4-5, one 4 rows before the end and one beside a gap: not removed, and the runs beside them,
    whose cubics they spoil by up to 2/3 of 30 mm, are not taken for spikes either."""
    c = cheeks.index("Chin")
    off = np.array([30.0, 0, 0])
    pos = _spiked(cheeks, [(c, 1, 2, off), (c, 200, 1, off), (c, 396, 1, off), (cheeks.index("Chin_L1"), 4, 2, off)])
    pos[203, c] = np.nan  # three rows after the second spike
    assert find_spikes(cheeks.replace(positions=pos)) == ()
    pos[203, c] = cheeks.positions[203, c]  # seen again: the second spike is tested and found alone
    assert [(s.start, s.length) for s in find_spikes(cheeks.replace(positions=pos))] == [(401, 1)]


def test_a_large_spike_does_not_take_its_neighbours_with_it(cheeks):
    """A 200 mm spike spoils the cubic of the runs beside it by up to 2/3 of that, far over the
    threshold; only the spike is removed."""
    c = cheeks.index("NoseTop")
    pos = _spiked(cheeks, [(c, 200, 1, np.array([0.0, 200.0, 0.0]))])
    out, rep = remove_spikes_report(cheeks.replace(positions=pos))
    assert [(s.start, s.length) for s in rep.spikes] == [(401, 1)]
    assert int(out.missing.sum()) == 1
    assert rep.spikes[0].distance == pytest.approx(200.0, abs=1.0)


def test_the_result_does_not_depend_on_the_column_order(cheeks, rng):
    pos = _spiked(cheeks, [(3, 50, 1, np.array([9.0, 0, 0])), (30, 120, 3, np.array([0, 0, -15.0]))])
    order = rng.permutation(cheeks.n_markers)
    shuffled = Take(tuple(cheeks.labels[k] for k in order), pos[:, order], cheeks.rate, cheeks.first_frame)
    assert_array_equal(remove_spikes(shuffled).missing, remove_spikes(cheeks.replace(positions=pos)).missing[:, order])
    assert find_spikes(shuffled) == find_spikes(cheeks.replace(positions=pos))


def test_the_report_names_each_spike(cheeks):
    c = cheeks.index("Mouth_UpL1")
    _, rep = remove_spikes_report(cheeks.replace(positions=_spiked(cheeks, [(c, 100, 1, np.array([0, 12.0, 0]))])))
    assert rep.lines()[0] == "spikes: removed 1 spikes (1 samples, now gaps), threshold 5 mm, up to 3 frames"
    assert rep.lines()[1].startswith("  Mouth_UpL1 frames 301-301 (12.")
    assert isinstance(rep.spikes[0], Spike) and rep.n_samples == 1


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"threshold": 0}, "spike threshold must be a finite number > 0 mm, got 0"),
        ({"threshold": float("inf")}, "spike threshold must be a finite number > 0 mm, got inf"),
        ({"threshold": "5"}, "spike threshold must be a finite number > 0 mm, got '5'"),
        ({"max_frames": 0}, "spike max_frames must be a whole number in 1..30, got 0"),
        ({"max_frames": 2.5}, "spike max_frames must be a whole number in 1..30, got 2.5"),
        # the test's work grows with the square of it: 100000 ran for hours on a real take
        ({"max_frames": 31}, "spike max_frames must be a whole number in 1..30, got 31"),
        ({"max_frames": 100000}, "spike max_frames must be a whole number in 1..30, got 100000"),
    ],
)
def test_bad_options_are_refused(cheeks, kw, needle):
    with pytest.raises(RecordError) as exc:
        remove_spikes(cheeks, **kw)
    assert str(exc.value) == needle


@pytest.mark.parametrize("offs", [
    [[30.0, 0, 0], [8.0, 0, 0]],  # one far sample, one near
    [[0, 20.0, 0], [20.0, 0, 0]],  # as far, two ways
    [[10.0, 0, 0], [20.0, 0, 0], [30.0, 0, 0]],  # a ramp
    [[0, 0, 8.0], [0, 30.0, 0], [8.0, 0, 0]],
])
def test_a_spike_whose_samples_differ_is_removed_whole(cheeks, offs):
    """Its farthest samples alone score higher than the whole run (their cubics go through its
    other samples); taken alone they left the rest of the spike beside the new gap, untested."""
    c = cheeks.index("Mouth_Lend")
    pos = _spiked(cheeks, [(c, 150 + i, 1, np.array(o)) for i, o in enumerate(offs)])
    out, rep = remove_spikes_report(cheeks.replace(positions=pos))
    assert [(s.start, s.length) for s in rep.spikes] == [(351, len(offs))]
    assert_array_equal(np.nonzero(out.missing[:, c])[0], np.arange(150, 150 + len(offs)))
    assert_allclose(fill_gaps(out).positions, cheeks.positions, atol=0.5)


@pytest.mark.parametrize("offs", [
    [[0, 6.5, 0], [0, 0, 21.5], [22.0, 0, 0]],  # a near sample first, below what the cubics can tell
    [[19.7, 0, 0], [0, -6.5, 0], [0, 0, 22.2]],  # a near one between two far ones
    [[0, 0, -33.3], [0, 25.2, 0], [10.7, 0, 0]],
    [[16.4, 0, 0], [0, 38.0, 0], [0, 0, -36.0]],
])
def test_the_near_samples_of_a_spike_are_taken_with_it(cheeks, offs):
    """A spike whose samples are off by 6 to 38 mm in their own directions: its near samples are
    within 5 mm of one of the cubics (whose error grows over a 3-frame hole), and beside the
    gap of its far ones the cubics cannot test them; the median of the 7 rows around them,
    which 3 spike samples do not move, does. All of it goes; the fill restores it."""
    c = cheeks.index("Mouth_Lend")
    pos = _spiked(cheeks, [(c, 150 + i, 1, np.array(o)) for i, o in enumerate(offs)])
    out, rep = remove_spikes_report(cheeks.replace(positions=pos))
    assert [(s.start, s.length) for s in rep.spikes] == [(351, 3)]
    assert_array_equal(np.nonzero(out.missing[:, c])[0], np.arange(150, 153))
    assert_allclose(fill_gaps(out).positions, cheeks.positions, atol=0.5)


def test_growing_a_spike_takes_no_good_sample_in_fast_motion(animface):
    """Spikes of 1 to 3 samples on the Jaw take's fastest markers at their fastest frames: each is
    removed as it was put in, no sample beside it with it."""
    jaw = animface["Jaw"]
    speed = np.linalg.norm(np.diff(jaw.positions, axis=0), axis=-1)  # (F - 1, m) mm per frame
    for c in np.argsort(-np.nanmax(speed, axis=0))[:4]:
        f = int(np.clip(np.nanargmax(speed[:, c]), 10, jaw.n_frames - 20))
        for k in (1, 2, 3):
            pos = _spiked(jaw, [(int(c), f, k, np.array([0.0, 0.0, 15.0]))])
            out, rep = remove_spikes_report(jaw.replace(positions=pos, residuals=None))
            assert [(s.start, s.length) for s in rep.spikes] == [(jaw.first_frame + f, k)], (jaw.labels[c], f, k)
