"""Spikes in marker takes: samples that leave the marker's path for a frame or a few and come back
(docs/cleanup.md, "Spikes").

A reconstruction that merges a marker with a reflection, or a label that jumps to a stray point for
a frame, leaves a sample far off the marker's path while the samples around it are right. The
gap fill cannot see it (nothing is missing), and the rig pulls the skin out and back in a frame.

A run of ``k`` samples (1 <= k <= ``max_frames``) of one marker is a spike when each of them is
more than ``threshold`` mm from every one of five cubics of the marker's path around it: the
cubic through its two samples on either side (Lagrange interpolation through rows ``t - 2,
t - 1, t + k, t + k + 1``), and the four cubics that swap one of those rows for the next one out.
A spike also spoils the cubics of the runs beside it (by at most 2/3 of its distance, the largest
Lagrange weight). One of the five cubics leaves out any one row, so a one-frame spike cannot make
a run beside it look like one. A longer spike can, but it scores higher than the runs it spoils
and is taken first, and a run that touches one taken is not. A spike whose samples are off by
different amounts or ways scores lower (its smallest distance) than its farthest samples alone,
whose cubics go through its other samples; so a run is taken as the longest run that holds it and
passes too, unless a run beside that one, through its cubics' rows, scores higher than it (a good
sample beside a spike longer than ``max_frames`` looks like one too). Runs are tested where the marker is
seen over three rows on either side of them (what the cubics need), but removed only where it is
seen over six: every row a removed run's cubics go through has then been tested itself, so no
spike that escaped the test (at a take's ends, beside a gap) can have made it.
On the AnimFace takes the cubics follow the real skin to about 1 mm at
k = 3, so the default 5 mm leaves a wide margin. The test of every run of every marker at every
frame is vectorised; the runs that pass are then taken by score (each run's smallest distance,
largest first), each as the longest run that holds it (above), skipping any run whose samples or
bracketing samples touch one already taken.
The taken spikes become missing samples (NaN) and the test runs again, until a round finds none.

Spikes within six frames of a take's ends or of a gap are not removed; the gap fill starts from
the samples beside a gap, so one there spoils the fill. A spike longer than ``max_frames`` is not removed whole (its middle
samples are kept): raise ``max_frames`` for longer ones. Two spikes within a few frames of each
other on one marker can spoil every cubic of a run between them: one good sample between two
spikes off the same way scores higher than either and is removed in their place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mimika.engine._checks import is_number, is_whole
from mimika.engine.records import Take
from mimika.errors import RecordError

__all__ = ["Spike", "SpikeReport", "find_spikes", "remove_spikes", "remove_spikes_report",
           "DEFAULT_SPIKE_THRESHOLD", "DEFAULT_SPIKE_FRAMES", "MAX_SPIKE_FRAMES"]

#: mm: a spike's samples are each at least this far from the marker's path.
DEFAULT_SPIKE_THRESHOLD = 5.0
#: Longest spike, frames.
DEFAULT_SPIKE_FRAMES = 3
#: Longest spike ``max_frames`` may ask for: half a second at 60 Hz. The test's work grows with
#: the square of it (7 s for a 1,590-frame take at 30, a minute at 100, hours at 1,000), and a
#: run that long off a marker's path is motion or a swap, not a spike.
MAX_SPIKE_FRAMES = 30
MAX_ROUNDS = 16
_BLOCK_CELLS = 1 << 15  # (frame, marker) cells of one block of the test: its planes (256 KiB each)
# stay in cache over the block's 5 cubics x k rows


@dataclass(frozen=True, slots=True)
class Spike:
    """Samples ``start .. start + length - 1`` (file frames) of marker ``label`` were off its path
    by ``distance`` mm at least (the smallest over the run)."""

    label: str
    start: int
    length: int
    distance: float

    def span(self) -> str:
        return f"{self.label} frames {self.start}-{self.start + self.length - 1} ({self.distance:.1f} mm)"


@dataclass(frozen=True, slots=True)
class SpikeReport:
    """What :func:`remove_spikes_report` did."""

    spikes: tuple[Spike, ...]
    rounds: int
    threshold: float
    max_frames: int

    @property
    def n_samples(self) -> int:
        return sum(s.length for s in self.spikes)

    def lines(self) -> list[str]:
        if not self.spikes:
            return [f"spikes: none found (threshold {self.threshold:g} mm, up to {self.max_frames} frames)"]
        return ([f"spikes: removed {len(self.spikes)} spikes ({self.n_samples} samples, now gaps), threshold "
                 f"{self.threshold:g} mm, up to {self.max_frames} frames"]
                + [f"  {s.span()}" for s in self.spikes])


def _check_spike_options(threshold, max_frames) -> tuple[float, int]:
    """``threshold`` > 0 mm and finite, ``max_frames`` a whole number in 1..``MAX_SPIKE_FRAMES``;
    a clear error else."""
    v = float(threshold) if is_number(threshold) else np.nan
    if not np.isfinite(v) or v <= 0:
        raise RecordError(f"spike threshold must be a finite number > 0 mm, got {threshold!r}")
    if not is_whole(max_frames, 1) or max_frames > MAX_SPIKE_FRAMES:
        raise RecordError(f"spike max_frames must be a whole number in 1..{MAX_SPIKE_FRAMES}, got {max_frames!r}")
    return v, int(max_frames)


def _bracket_sets(k: int) -> tuple[tuple[int, ...], ...]:
    """The rows (relative to a run of ``k`` starting at 0) each cubic goes through: the two on
    either side, then the same with one of them swapped for the next row out."""
    return ((-2, -1, k, k + 1), (-3, -2, k, k + 1), (-3, -1, k, k + 1), (-2, -1, k + 1, k + 2), (-2, -1, k, k + 2))


def _weights(k: int, nodes=None) -> np.ndarray:
    """(k, 4) Lagrange weights of the cubic through ``nodes`` (default -2, -1, k, k + 1) at
    x = 0 .. k - 1."""
    xs = np.array(_bracket_sets(k)[0] if nodes is None else nodes, dtype=np.float64)
    x = np.arange(k, dtype=np.float64)
    w = np.ones((k, 4))
    for i in range(4):  # four nodes
        for j in range(4):
            if j != i:
                w[:, i] *= (x - xs[j]) / (xs[i] - xs[j])
    return w


def _candidates(pos: np.ndarray, threshold: float, max_frames: int):
    """Every (row, length, column, score, safe) run that is off all its cubics by more than
    ``threshold``; ``safe`` where the marker is seen over six rows on either side of it."""
    F, m, _ = pos.shape
    valid = ~np.isnan(pos[..., 0])
    # (3, F, m) coordinate planes: every cubic's rows are slices (views), not gathered copies
    X, Y, Z = np.ascontiguousarray(np.where(valid[..., None], pos, 0.0).transpose(2, 0, 1))
    out = []
    for k in range(1, max_frames + 1):
        n = F - k - 5  # runs start at rows 3 .. F - k - 3: the cubics reach 3 rows each side
        if n <= 0:
            break
        rows = np.arange(3, 3 + n)
        ok = np.ones((n, m), bool)
        for b in range(-3, k + 3):
            ok &= valid[rows + b]
        # safe: seen over 6 rows each side, so every row the cubics go through is tested itself
        safe = ok & (rows >= 6)[:, None] & (rows + k + 6 <= F)[:, None]
        for b in (*range(-6, -3), *range(k + 3, k + 6)):
            safe &= valid[np.clip(rows + b, 0, F - 1)]
        sets = [(nodes, _weights(k, nodes)) for nodes in _bracket_sets(k)]
        block = max(1, _BLOCK_CELLS // max(m, 1))
        for s in range(0, n, block):
            r = rows[s:s + block]
            a, e = int(r[0]), int(r[-1]) + 1  # rows a .. e - 1; row a + b .. e - 1 + b is r + b
            best = np.full((r.size, m), np.inf)  # the smallest squared distance
            for nodes, w in sets:
                for q in range(k):
                    sq = None
                    for P in (X, Y, Z):  # the squared norm summed x, y, z in order, as np.linalg.norm does
                        est = w[q, 0] * P[a + nodes[0]:e + nodes[0]]
                        for i in range(1, 4):
                            est += w[q, i] * P[a + nodes[i]:e + nodes[i]]
                        d = P[a + q:e + q] - est
                        d *= d
                        sq = d if sq is None else sq + d
                    np.minimum(best, sq, out=best)
            score = np.sqrt(best)  # sqrt is monotonic: the smallest distance, exactly
            t, c = np.nonzero(ok[s:s + block] & (score > threshold))
            out.append(np.stack([r[t], np.full(t.size, k), c, score[t, c], safe[s:s + block][t, c]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 5))


def _take_best(cand: np.ndarray) -> list[tuple[int, int, int, float]]:
    """Runs by score, largest first, skipping those that touch a run taken (samples or cubic
    rows). A run is taken as the longest run that holds it and passes too, unless a run beside
    that one (not overlapping it) that goes through its cubics' rows scores higher: a spike
    whose samples are off by different amounts or ways scores lower than its farthest samples
    alone (whose cubics it spoils), and taking those alone left the rest of it beside the gap.
    A run that is not safe is taken only to block the runs it touches, not removed."""
    order = np.lexsort((cand[:, 2], cand[:, 0], -cand[:, 3]))
    runs = {(int(r[2]), int(r[0]), int(r[1])): (float(r[3]), bool(r[4])) for r in cand}
    longest = max((k for _, _, k in runs), default=0)
    ends: dict[tuple[int, int], float] = {}  # (column, last row): the highest score of a run ending there
    starts: dict[tuple[int, int], float] = {}  # (column, first row): likewise, starting there
    for (c, t, k), (score, _) in runs.items():
        ends[c, t + k - 1] = max(ends.get((c, t + k - 1), score), score)
        starts[c, t] = max(starts.get((c, t), score), score)
    taken: dict[int, list[tuple[int, int]]] = {}
    chosen = []
    for row in cand[order]:  # the candidates: sparse, a few per spike
        t, k, c = int(row[0]), int(row[1]), int(row[2])
        if not _free(taken.get(c, ()), t, k):
            continue
        holders = sorted((-k2, t2) for t2 in range(t + k - longest, t + 1)
                         for k2 in range(t + k - t2, longest + 1) if (c, t2, k2) in runs)
        for nk, t2 in holders:  # longest first, then earliest; the run itself is the last
            score = runs[c, t2, -nk][0]
            if (t2, -nk) == (t, k) or (_free(taken.get(c, ()), t2, -nk)
                                        and all(ends.get((c, r), 0.0) <= score for r in range(t2 - 3, t2))
                                        and all(starts.get((c, r), 0.0) <= score for r in range(t2 - nk, t2 - nk + 3))):
                t, k = t2, -nk
                break
        score, safe = runs[c, t, k]
        taken.setdefault(c, []).append((t, t + k))
        if safe:
            chosen.append((t, k, c, score))
    return chosen


def _free(taken, t: int, k: int) -> bool:
    """The run ``t .. t + k - 1`` and its cubics' rows (3 on either side) touch no run taken."""
    return not any(a < t + k + 3 and t - 3 < b for a, b in taken)


def _extend(pos: np.ndarray, best: list, threshold: float, max_frames: int) -> list:
    """Each taken run grown, one sample at a time up to ``max_frames``, by the samples beside it
    that are more than ``threshold`` from the per-axis median of the seven rows centred on them
    (a Hampel test, on the positions the round tested). A sample beside a spike cannot be tested
    by the cubics, whose rows the spike spoils, but the median of seven rows is not moved by the
    three or fewer spike samples among them; without this, the smaller samples of a spike whose
    samples are off by different amounts stayed beside the gap, and the gap fill started from
    them."""
    F = pos.shape[0]
    out = []
    for t, k, c, score in best:  # the runs taken in a round: a few
        grew = True
        while grew and k < max_frames:
            grew = False
            for s in (t - 1, t + k):
                if k >= max_frames or s < 3 or s + 4 > F or np.isnan(pos[s, c, 0]):
                    continue
                win = pos[s - 3:s + 4, c]  # (7, 3)
                if np.isnan(win[:, 0]).sum() > 2:
                    continue
                d = float(np.linalg.norm(pos[s, c] - np.nanmedian(win, axis=0)))
                if d > threshold:
                    t, k, score, grew = min(t, s), k + 1, min(score, d), True
        out.append((t, k, c, score))
    return out


def _find(take: Take, threshold: float, max_frames: int) -> tuple[np.ndarray, list, int]:
    pos = np.array(take.positions)
    found, rounds = [], 0
    while rounds < MAX_ROUNDS:
        rounds += 1
        best = _take_best(_candidates(pos, threshold, max_frames))
        if not best:
            break
        best = _extend(pos, best, threshold, max_frames)
        for t, k, c, _ in best:
            pos[t:t + k, c] = np.nan
        found += best
    return pos, found, rounds


def remove_spikes_report(take: Take, *, threshold: float = DEFAULT_SPIKE_THRESHOLD,
                         max_frames: int = DEFAULT_SPIKE_FRAMES) -> tuple[Take, SpikeReport]:
    """Find spikes and make them missing samples (module docstring), for the gap fill to fill.

    Returns the take with the spikes' samples NaN (the input itself when none is found) and the
    report."""
    threshold, max_frames = _check_spike_options(threshold, max_frames)
    pos, found, rounds = _find(take, threshold, max_frames)
    spikes = tuple(sorted((Spike(take.labels[c], take.first_frame + t, k, score) for t, k, c, score in found),
                          key=lambda s: (s.start, s.label)))
    rep = SpikeReport(spikes, rounds, threshold, max_frames)
    if not spikes:
        return take, rep
    return take.replace(positions=pos), rep


def remove_spikes(take: Take, **options) -> Take:
    """:func:`remove_spikes_report` without the report."""
    return remove_spikes_report(take, **options)[0]


def find_spikes(take: Take, **options) -> tuple[Spike, ...]:
    """The spikes :func:`remove_spikes_report` would remove, without changing the take."""
    return remove_spikes_report(take, **options)[1].spikes
