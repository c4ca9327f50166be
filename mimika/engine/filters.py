"""Zero-lag low-pass filtering and resampling of takes (METHOD.md §10).

Both work on each contiguous run of valid samples of each marker on its own, so a gap (NaN)
stays a gap: nothing is smeared into it and nothing leaks out of it. Markers without gaps are
processed together in one vectorised call.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from mimika.engine._checks import is_whole, short_repr
from mimika.engine.cleanup import FilterReport, runs
from mimika.engine.records import Take
from mimika.errors import RecordError

__all__ = ["lowpass", "lowpass_report", "resample", "resample_report", "resampled_frames", "check_resample_rate", "check_lowpass_cutoff", "MAX_UPSAMPLE", "MAX_FILTER_ORDER", "MIN_LOWPASS_FRACTION",
           "DEFAULT_FILTER_ORDER"]

#: Largest resampling factor that :func:`resample` accepts (:func:`check_resample_rate`): beyond it
#: the output is interpolation only, and a mistyped 1e9 Hz would ask for 200 GB.
MAX_UPSAMPLE = 16
#: Highest Butterworth order of the one-way low-pass (the forward-backward filter doubles it).
#: Mocap clean-up uses 2 to 4; past about 100 scipy's design loses precision and a take is
#: wrecked (markers moved by metres at order 300), so the order is bounded well below that.
MAX_FILTER_ORDER = 16
#: Lowest low-pass cutoff, as a fraction of the take's rate (0.0006 Hz at 60 Hz, a period of 28
#: minutes): below about 1e-7 of it scipy's Butterworth design is singular (``sosfiltfilt``
#: raises LinAlgError) or no longer passes a still marker unchanged.
MIN_LOWPASS_FRACTION = 1e-5
#: Butterworth order of the one-way low-pass by default (``mimika clean --order``, a job's ``cleanup.order``).
DEFAULT_FILTER_ORDER = 4


def resampled_frames(n_frames: int, rate_in: float, rate_out: float) -> int:
    """How many frames :func:`resample` gives: every output time ``i / rate_out`` within the
    take's duration (a time that hits the last input sample counts, to float rounding)."""
    return int(np.floor((n_frames - 1) * rate_out / rate_in + 1e-9)) + 1


def check_resample_rate(take: Take, rate: float) -> None:
    """Raise RecordError for a rate above ``MAX_UPSAMPLE`` x the take's, or one so low that a take
    of two or more frames would keep only one (:func:`resample` calls it; the CLI and jobs also
    call it before any work)."""
    if float(rate) > MAX_UPSAMPLE * take.rate:
        raise RecordError(f"rate must be at most {MAX_UPSAMPLE}x the take's {take.rate:g} Hz "
                          f"({MAX_UPSAMPLE * take.rate:g} Hz), got {rate!r}")
    if take.n_frames >= 2 and float(rate) > 0 and resampled_frames(take.n_frames, take.rate, float(rate)) < 2:
        low = take.rate / (take.n_frames - 1)  # two frames: the first and the last
        shown = float(f"{low:.6g}")
        if shown < low:  # rounded down (60 Hz, 14 frames: 4.61538 < 4.615384...), a rate that is refused
            shown = float(f"{low * (1 + 1e-5):.6g}")
        raise RecordError(f"rate must keep at least two of the take's {take.n_frames} frames ({(take.n_frames - 1) / take.rate:g} s): "
                          f"at least {shown:.6g} Hz, got {rate!r}")


def check_lowpass_cutoff(take: Take, cutoff_hz) -> float:
    """The cutoff as a float, or RecordError unless it lies in (0, Nyquist) of the take's rate
    (:func:`lowpass_report` and jobs, before any work)."""
    nyq = take.rate / 2.0
    try:
        fc = float(cutoff_hz)
    except (TypeError, ValueError):
        raise RecordError(f"cutoff must be a number of Hz, got {cutoff_hz!r}") from None
    if not (0 < fc < nyq):
        raise RecordError(f"cutoff must lie in (0, {nyq:g}) Hz (half the take's {take.rate:g} Hz rate), got {cutoff_hz!r}")
    if fc < MIN_LOWPASS_FRACTION * take.rate * (1 - 1e-12):  # the bound itself, to rounding, passes
        raise RecordError(f"cutoff must be at least {MIN_LOWPASS_FRACTION * take.rate:g} Hz ({MIN_LOWPASS_FRACTION:g} of the "
                          f"take's {take.rate:g} Hz rate; below it the filter is numerically singular), got {cutoff_hz!r}")
    return fc


_KINDS = ("cubic", "linear")


def _valid_runs(take: Take):
    """(column, start, stop) of runs of valid samples, and the mask of gap-free markers."""
    miss = take.missing  # (F, m)
    full = ~miss.any(axis=0)  # (m,)
    cols, starts, stops = runs(~miss[:, ~full] if (~full).any() else np.zeros((take.n_frames, 0), bool))
    part = np.flatnonzero(~full)
    return part[cols] if cols.size else cols, starts, stops, full


def lowpass_report(take: Take, cutoff_hz: float, *, order: int = DEFAULT_FILTER_ORDER) -> tuple[Take, FilterReport]:
    """Zero-lag Butterworth low-pass of every marker coordinate; also return a report.

    Parameters
    ----------
    take : Take
        Positions (F, m, 3) mm at ``take.rate`` Hz. Not changed.
    cutoff_hz : float
        Cutoff in Hz, in (0, rate / 2): the -3 dB point of the one-way Butterworth filter.
        ``sosfiltfilt`` runs it forward and backward, so the response is squared: the zero-lag
        filter as a whole is at 1/2 (-6 dB) at the cutoff, with the effective order doubled.
    order : int
        Butterworth order of the one-way filter, 1..``MAX_FILTER_ORDER`` (16).

    Returns
    -------
    take : Take
        Filtered positions. Each run of valid samples is filtered on its own (edges padded
        by reflection, ``padlen`` shortened for short runs); runs of fewer than 2 samples are
        kept as they are; NaN stays NaN.
    report : FilterReport
    """
    fc = check_lowpass_cutoff(take, cutoff_hz)
    if not is_whole(order, 1) or order > MAX_FILTER_ORDER:
        raise RecordError(f"filter order must be an integer in 1..{MAX_FILTER_ORDER}, got {short_repr(order)}")
    from scipy.signal import butter, sosfiltfilt  # here: scipy.signal pulls in scipy.stats, 0.3 s of every start-up

    sos = butter(int(order), fc, btype="low", fs=take.rate, output="sos")
    padlen = 3 * (2 * len(sos) + 1)  # sosfiltfilt's default
    pos = take.positions
    out = np.array(pos, copy=True)
    cols, starts, stops, full = _valid_runs(take)
    F = take.n_frames
    if full.any() and F >= 2:
        block = pos[:, full].reshape(F, -1)  # (F, m_full * 3)
        out[:, full] = sosfiltfilt(sos, block, axis=0, padlen=min(padlen, F - 1)).reshape(F, -1, 3)
    short = 0
    for j, s, e in zip(cols.tolist(), starts.tolist(), stops.tolist()):  # one per run of a gappy marker
        if e - s < 2:
            short += 1
            continue
        out[s:e, j] = sosfiltfilt(sos, pos[s:e, j], axis=0, padlen=min(padlen, e - s - 1))
    moved = np.abs(out - pos)
    biggest = float(np.nanmax(moved)) if np.isfinite(moved).any() else 0.0
    text = (
        f"Butterworth order {int(order)} at {fc:g} Hz, forward-backward (zero lag); "
        f"{int(full.sum())} gap-free markers, {len(cols)} runs of gappy markers"
        + (f" ({short} single samples kept)" if short else "")
        + f"; largest change {biggest:.3f} mm"
    )
    return take.replace(positions=out), FilterReport("lowpass", text)


def lowpass(take: Take, cutoff_hz: float, *, order: int = DEFAULT_FILTER_ORDER) -> Take:
    """Zero-lag Butterworth low-pass (``scipy.signal.sosfiltfilt``); see :func:`lowpass_report`."""
    return lowpass_report(take, cutoff_hz, order=order)[0]


def _interp(t_in: np.ndarray, y: np.ndarray, t_out: np.ndarray, kind: str) -> np.ndarray:
    """Interpolate ``y (r, c)`` sampled at ``t_in (r,)`` at ``t_out (q,)`` inside [t_in[0], t_in[-1]]."""
    if len(t_in) == 1:
        return np.broadcast_to(y[0], (len(t_out), y.shape[1])).copy()
    if kind == "cubic" and len(t_in) >= 4:
        return CubicSpline(t_in, y, axis=0)(t_out)
    i = np.clip(np.searchsorted(t_in, t_out, side="right") - 1, 0, len(t_in) - 2)  # (q,) left sample
    u = ((t_out - t_in[i]) / (t_in[i + 1] - t_in[i]))[:, None]
    return (1.0 - u) * y[i] + u * y[i + 1]


def resample_report(take: Take, rate: float, *, kind: str = "cubic", lowpassed_hz: float | None = None) -> tuple[Take, FilterReport]:
    """Sample a take at a new rate by interpolation at the output times; also return a report.

    Parameters
    ----------
    take : Take
        Positions (F, m, 3) mm at ``take.rate`` Hz. Not changed.
    rate : float
        Output rate, Hz (> 0, at most ``MAX_UPSAMPLE`` times the take's). Output sample i is at
        ``i / rate`` seconds, for every such time within the take's duration.
    kind : {"cubic", "linear"}
        Cubic spline (not-a-knot) through each run of valid samples (runs of fewer than 4
        samples are interpolated linearly), or piecewise linear.
    lowpassed_hz : float, optional
        The cutoff the take was low-passed at, if it was: the report then says nothing of
        aliasing when it is below the new Nyquist frequency, and says it is above when it is.

    Returns
    -------
    take : Take
        At ``rate`` Hz, ``first_frame`` kept. An output time inside a gap of a marker (strictly
        between two samples of which one is missing) is NaN; an output time that hits an input
        sample gives that sample exactly. Residuals are dropped (None): they belong to the
        input samples. Downsampling does not low-pass first; call :func:`lowpass` below the
        new Nyquist frequency to avoid aliasing.
    report : FilterReport
    """
    try:
        r_out = float(rate)
    except (TypeError, ValueError):
        raise RecordError(f"rate must be a number of Hz, got {rate!r}") from None
    if not np.isfinite(r_out) or r_out <= 0:
        raise RecordError(f"rate must be a positive number of Hz, got {rate!r}")
    check_resample_rate(take, r_out)
    if kind not in _KINDS:
        raise RecordError(f"interpolation kind must be one of {list(_KINDS)}, got {kind!r}")
    F, m = take.n_frames, take.n_markers
    # positions in input-sample units: output i sits at u_i = i * rate_in / rate_out, so a time
    # that hits an input sample is exactly its integer index (i * rate_in is an exact product)
    n_out = resampled_frames(F, take.rate, r_out)
    u = np.arange(n_out, dtype=np.float64) * take.rate / r_out  # (q,)
    u = np.minimum(u, F - 1)
    pos = take.positions
    out = np.full((n_out, m, 3), np.nan)
    cols, starts, stops, full = _valid_runs(take)
    t_in = np.arange(F, dtype=np.float64)
    if full.any():
        y = pos[:, full].reshape(F, -1)  # (F, m_full * 3)
        out[:, full] = _interp(t_in, y, u, kind).reshape(n_out, -1, 3)
    for j, s, e in zip(cols.tolist(), starts.tolist(), stops.tolist()):  # one per run of a gappy marker
        a, b = int(np.searchsorted(u, s, side="left")), int(np.searchsorted(u, e - 1, side="right"))
        if b > a:
            out[a:b, j] = _interp(t_in[s:e], pos[s:e, j], u[a:b], kind)
    hit = np.abs(u - np.round(u)) < 1e-9  # outputs that coincide with input samples
    idx = np.round(u[hit]).astype(np.int64)
    out[hit] = pos[idx]  # exact, NaN included
    text = f"{take.rate:g} Hz -> {r_out:g} Hz ({kind}), {F} -> {n_out} frames"
    if r_out < take.rate:
        if lowpassed_hz is None:
            text += "; no anti-alias filter (use lowpass below the new Nyquist first)"
        elif lowpassed_hz >= r_out / 2:
            text += f"; the low-pass at {lowpassed_hz:g} Hz is not below the new Nyquist {r_out / 2:g} Hz: aliasing possible"
    res = take.replace(positions=out, rate=r_out, residuals=None)
    return res, FilterReport("resample", text)


def resample(take: Take, rate: float, *, kind: str = "cubic") -> Take:
    """Sample a take at ``rate`` Hz by interpolation (NaN spans stay NaN); see :func:`resample_report`."""
    return resample_report(take, rate, kind=kind)[0]
