"""Zero-lag low-pass and resampling (METHOD.md §10): pass band, stop band, gaps, round trips."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal
from scipy.signal import butter, sosfiltfilt

from mimika.engine import Take, lowpass, lowpass_report, resample, resample_report
from mimika.engine.filters import MIN_LOWPASS_FRACTION
from mimika.errors import RecordError

RATE = 60.0


def sine_take(freq_hz: float, F: int = 600, gaps=()) -> Take:
    t = np.arange(F) / RATE
    pos = np.zeros((F, 2, 3))
    pos[:, 0, 0] = 5.0 * np.sin(2 * np.pi * freq_hz * t)
    pos[:, 0, 1] = 3.0 * np.cos(2 * np.pi * freq_hz * t) + 100.0
    pos[:, 1] = pos[:, 0] + 20.0
    for s, e in gaps:
        pos[s:e, 1] = np.nan
    return Take(("a", "b"), pos, RATE)


def test_sine_below_cutoff_passes_without_lag():
    take = sine_take(1.0)
    out = lowpass(take, 8.0)
    mid = slice(60, -60)  # away from the edges' padding
    assert_allclose(out.positions[mid], take.positions[mid], atol=0.02)  # 5 mm amplitude, no phase shift


def test_sine_above_cutoff_is_attenuated():
    take = sine_take(15.0)
    out = lowpass(take, 4.0)
    mid = slice(60, -60)
    amp_in = np.ptp(take.positions[mid, 0, 0])
    amp_out = np.ptp(out.positions[mid, 0, 0])
    assert amp_out < 1e-3 * amp_in
    assert_allclose(out.positions[mid, 0, 1], 100.0, atol=0.01)  # the offset passes


def test_nan_runs_are_preserved_and_each_run_is_filtered_alone():
    take = sine_take(2.0, gaps=[(100, 130), (400, 401)])
    out, rep = lowpass_report(take, 6.0)
    assert_array_equal(out.missing, take.missing)
    sos = butter(4, 6.0, fs=RATE, output="sos")
    for s, e in [(0, 100), (130, 400), (401, 600)]:
        assert_allclose(out.positions[s:e, 1], sosfiltfilt(sos, take.positions[s:e, 1], axis=0), atol=1e-12)
    assert "lowpass" in rep.lines()[0]


def test_lowpass_refuses_cutoff_at_or_above_nyquist():
    with pytest.raises(RecordError, match=r"cutoff must lie in \(0, 30\) Hz"):
        lowpass(sine_take(1.0), 30.0)
    with pytest.raises(RecordError, match=r"order must be an integer in 1\.\.16, got 0"):
        lowpass(sine_take(1.0), 5.0, order=0)


@pytest.mark.parametrize("order", [1, 2, 4, 16])
def test_lowpass_refuses_a_cutoff_too_low_for_the_filter(order):
    """Far below the rate (1e-9 of it) scipy's Butterworth is singular: sosfiltfilt raised
    LinAlgError (a traceback from mimika clean) or moved a still marker; refused in one line, and
    the lowest cutoff allowed keeps a still marker where it is."""
    take = sine_take(0.0)  # still markers
    with pytest.raises(RecordError, match=r"cutoff must be at least 0\.0006 Hz \(1e-05 of the take's 60 Hz rate"):
        lowpass(take, 1e-9, order=order)
    out = lowpass(take, MIN_LOWPASS_FRACTION * RATE, order=order)
    assert_allclose(out.positions, take.positions, atol=1e-6)


@given(seed=st.integers(0, 2**32 - 1), kind=st.sampled_from(["cubic", "linear"]))
def test_resample_same_rate_is_identity(seed, kind):
    rng = np.random.default_rng(seed)
    pos = rng.normal(size=(25, 3, 3))
    pos[5:9, 1] = np.nan
    take = Take(("a", "b", "c"), pos, RATE)
    out = resample(take, RATE, kind=kind)
    assert_array_equal(out.positions, take.positions)


@given(seed=st.integers(0, 2**32 - 1), factor=st.sampled_from([2, 3, 4]), kind=st.sampled_from(["cubic", "linear"]))
def test_upsample_then_downsample_round_trips(seed, factor, kind):
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(size=(31, 2, 3)), axis=0)
    pos[10:13, 0] = np.nan
    take = Take(("a", "b"), pos, RATE)
    up = resample(take, RATE * factor, kind=kind)
    assert up.n_frames == (take.n_frames - 1) * factor + 1
    assert_allclose(up.duration, take.duration)
    back = resample(up, RATE, kind=kind)
    assert_array_equal(back.positions, take.positions)
    # the gap stays a gap: outputs strictly between the samples around a missing one are NaN
    assert np.isnan(up.positions[9 * factor + 1 : 13 * factor, 0]).all()
    assert np.isfinite(up.positions[: 9 * factor + 1, 0]).all()


def test_downsample_takes_the_coinciding_samples():
    take = sine_take(1.0, F=61)
    out, rep = resample_report(take, 24.0)
    assert out.rate == 24.0 and out.n_frames == 25
    assert_array_equal(out.positions[::2], take.positions[::5])  # every 2nd output hits a sample
    assert "no anti-alias filter" in rep.lines()[0]
    # after a low-pass below the new Nyquist (12 Hz) nothing to say; at or above it, said
    assert "alias" not in resample_report(take, 24.0, lowpassed_hz=10.0)[1].lines()[0]
    assert "the low-pass at 12 Hz is not below the new Nyquist 12 Hz" in resample_report(take, 24.0, lowpassed_hz=12.0)[1].lines()[0]
    assert_array_equal(resample_report(take, 24.0, lowpassed_hz=10.0)[0].positions, out.positions)  # only the words differ


def test_linear_motion_is_reproduced_exactly():
    t = np.arange(40, dtype=np.float64)
    pos = np.stack([np.stack([t, 2 * t, -t + 4], axis=1)] * 2, axis=1)  # (F, 2, 3)
    out = resample(Take(("a", "b"), pos, RATE), 25.0, kind="cubic")
    u = np.arange(out.n_frames) * RATE / 25.0
    assert_allclose(out.positions[:, 0], np.stack([u, 2 * u, -u + 4], axis=1), atol=1e-9)


def test_resample_refuses_bad_rates():
    with pytest.raises(RecordError, match="positive number of Hz"):
        resample(sine_take(1.0), 0)
    with pytest.raises(RecordError, match="kind must be one of"):
        resample(sine_take(1.0), 30.0, kind="nearest")


# found by a mutation review: the suite missed a change here
def test_two_sample_run_is_filtered():
    F = 40
    pos = np.zeros((F, 1, 3)); pos[:, 0, 0] = np.sin(np.arange(F))
    pos[:10] = np.nan; pos[12:] = np.nan  # one run of 2 samples
    out = lowpass(Take(("a",), pos, 60.0), 5.0).positions
    assert not np.allclose(out[10:12], pos[10:12])


# found by a mutation review: the suite missed a change here
@pytest.mark.parametrize("rate_in, rate_out, F, n_out", [(29.97, 29.97, 12, 12), (59.94, 29.97, 23, 12), (23.976, 29.97, 45, 56)])
def test_an_output_time_on_the_last_sample_counts_at_ntsc_rates(rate_in, rate_out, F, n_out):
    """Output i is at i / rate for every such time within the take's duration; the last one hits
    the last input sample exactly, although (F - 1) * rate_out / rate_in rounds just below an
    integer at these rates."""
    rng = np.random.default_rng(0)
    take = Take(("a", "b"), np.cumsum(rng.normal(size=(F, 2, 3)), axis=0), rate_in)
    out = resample(take, rate_out)
    assert out.n_frames == n_out and out.rate == rate_out
    assert_array_equal(out.positions[-1], take.positions[-1])
    if rate_in == rate_out:
        assert_array_equal(out.positions, take.positions)


# found by a mutation review: the suite missed a change here
@pytest.mark.parametrize("gappy", [False, True])
def test_runs_of_three_samples_are_interpolated_linearly(gappy):
    """resample: runs of fewer than 4 samples are interpolated linearly even with kind='cubic'
    (a 3-sample cubic would be the parabola through them)."""
    y = np.array([0.0, 1.0, 4.0, 9.0, 16.0, 25.0])
    pos = np.zeros((6, 2, 3))
    pos[:, 0, 0] = y
    pos[:, 1, 1] = y
    if gappy:
        pos[3:, 0] = np.nan  # marker a: one run of 3 samples
    else:
        pos = pos[:3]  # a 3-frame take, no gaps
    take = Take(("a", "b"), pos, RATE)
    out = resample(take, 2 * RATE, kind="cubic")
    assert_allclose(out.positions[:5, 0, 0], [0.0, 0.5, 1.0, 2.5, 4.0], atol=1e-12)
