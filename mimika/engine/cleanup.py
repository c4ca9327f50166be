"""Take clean-up shared pieces (METHOD.md §10): runs of frames and the report records.

The steps themselves live beside this module: :mod:`mimika.engine.swaps` (label swaps),
:mod:`mimika.engine.spikes` (spikes), :mod:`mimika.engine.gaps` (gap filling), :mod:`mimika.engine.stabilize` (head stabilisation),
:mod:`mimika.engine.filters` (low-pass, resampling). Every step is a pure function ``step(take, ...) -> Take`` with a companion
``step_report(take, ...) -> (Take, Report)`` that also says what it did; the input take is
never changed. A report's :meth:`lines` are the human-readable summary the CLI prints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mimika.engine._checks import freeze_arrays

__all__ = ["runs", "Gap", "GapReport", "StabilizeReport", "FilterReport"]


def runs(mask, /) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Runs of True along axis 0 of a boolean mask.

    Parameters
    ----------
    mask : (F,) or (F, m) bool

    Returns
    -------
    column, start, stop : (r,) int64 each
        Run ``i`` covers rows ``start[i] : stop[i]`` (stop exclusive) of column ``column[i]``;
        sorted by column, then by start.
    """
    a = np.asarray(mask, dtype=bool)
    if a.ndim == 1:
        a = a[:, None]
    F, m = a.shape
    pad = np.zeros((F + 2, m), dtype=np.int8)
    pad[1:-1] = a
    d = np.diff(pad, axis=0)  # (F+1, m): +1 at a run's start, -1 just after its end
    sc, sr = np.nonzero(d.T == 1)  # column-major so runs come sorted by column
    _, er = np.nonzero(d.T == -1)
    return sc.astype(np.int64), sr.astype(np.int64), er.astype(np.int64)


@dataclass(frozen=True, slots=True)
class Gap:
    """One run of missing samples of one marker.

    ``start`` is the file frame number of the first missing sample (``Take.first_frame`` based),
    ``length`` the number of missing frames; ``method`` is ``"neighbours"``, ``"spline"`` or
    ``""`` (left missing), ``reason`` says why a gap was left missing.
    """

    label: str
    start: int
    length: int
    method: str = ""
    neighbours: tuple[str, ...] = ()
    reason: str = ""


@dataclass(frozen=True, slots=True)
class GapReport:
    """What :func:`~mimika.engine.fill_gaps` did: the gaps filled and those left missing."""

    filled: tuple[Gap, ...]
    unfilled: tuple[Gap, ...]
    max_gap_frames: int
    rate: float

    @property
    def n_filled_samples(self) -> int:
        return sum(g.length for g in self.filled)

    @property
    def n_unfilled_samples(self) -> int:
        return sum(g.length for g in self.unfilled)

    def filled_at(self, frame: int) -> tuple[str, ...]:
        """The markers whose sample at file frame ``frame`` was filled (sorted): a neutral frame
        with any is a rig built from guessed positions."""
        return tuple(sorted({g.label for g in self.filled if g.start <= frame < g.start + g.length}))

    def lines(self) -> list[str]:
        by = {m: sum(1 for g in self.filled if g.method == m) for m in ("neighbours", "spline")}
        out = [
            f"gaps: filled {len(self.filled)} gaps ({self.n_filled_samples} samples; "
            f"{by['neighbours']} from neighbours, {by['spline']} by spline), max gap "
            f"{self.max_gap_frames} frames ({self.max_gap_frames / self.rate:.3g} s)"
        ]
        if self.unfilled:
            out.append(f"gaps: left {len(self.unfilled)} gaps missing ({self.n_unfilled_samples} samples):")
            out += [f"  {g.label} frames {g.start}-{g.start + g.length - 1} ({g.length}): {g.reason}" for g in self.unfilled]
        return out


@dataclass(frozen=True, slots=True, eq=False)
class StabilizeReport:
    """What :func:`~mimika.engine.stabilize` did.

    Attributes
    ----------
    rigid : tuple of str
        The rigid markers used.
    neutral_frame : int
        Row of the take (0-based) whose pose defines head space.
    residual : (F,) float64, mm
        RMS distance over the frame's valid rigid markers between the head-space neutral pose
        carried by the frame's transform and the captured rigid markers; NaN for failed frames.
    failed : (F,) bool
        Frames with fewer than 3 valid rigid markers (NaN transform and NaN markers).
    first_frame : int
        The take's first file frame number, so the report can name the neutral frame as the file does.
    """

    rigid: tuple[str, ...]
    neutral_frame: int
    residual: np.ndarray
    failed: np.ndarray
    first_frame: int = 1

    def __post_init__(self) -> None:
        freeze_arrays(self, "residual", "failed")

    def lines(self) -> list[str]:
        r = self.residual[np.isfinite(self.residual)]
        out = [f"stabilize: head space from frame {self.first_frame + self.neutral_frame} (row {self.neutral_frame}) "
               f"over rigid markers {list(self.rigid)}"]
        if r.size:
            out.append(
                f"stabilize: residual RMS median {np.median(r):.3f} mm, 95th pct {np.percentile(r, 95):.3f} mm, "
                f"max {r.max():.3f} mm"
            )
        if self.failed.any():
            out.append(f"stabilize: {int(self.failed.sum())} frames with < 3 valid rigid markers left missing")
        return out


@dataclass(frozen=True, slots=True)
class FilterReport:
    """What :func:`~mimika.engine.lowpass` or :func:`~mimika.engine.resample` did (one line)."""

    step: str
    text: str

    def lines(self) -> list[str]:
        return [f"{self.step}: {self.text}"]
