"""Label swaps in marker takes: find them and undo them (docs/cleanup.md, "Label swaps").

A marker tracker that loses two close markers for a moment can hand them back with their labels
exchanged: from then on label A follows the marker B and B follows A, until a second swap puts
them back, or to the end of the take. Every step after it (gap fill, stabilisation, the rig)
then moves the skin the wrong way, and a swap of lip markers drags a lip corner across the mouth.

Detection compares, at every frame and for every pair of markers with a prediction there (below)
and at least one of them seen, the ways of giving the pair's points their labels:

- each label's position is predicted from its own last samples: constant velocity from the two
  last valid frames when they are consecutive, else the last valid position; a marker unseen for
  longer than ``max_age`` seconds has no prediction, and its pairs are not tested at that frame;
- with prediction ``A, B`` and observation ``a, b``, the kept labels cost
  ``c = |a - A|^2 + |b - B|^2`` and the exchanged ones ``s = |b - A|^2 + |a - B|^2``;
  ``c - s = -2 (a - b).(A - B)``, so a swap is the pair's difference vector turning round;
- a pair swaps at the frame when ``ratio * s < c`` (default 1.5), ``c - s > 2 tolerance^2`` (the
  gain is more than two markers each ``tolerance`` mm off their prediction, so noise on markers
  closer than the tolerance is never read as a swap), and each of the two labels on its own fits
  its exchanged point better than its kept one;
- a pair where one label is unseen at the frame (but predicted) swaps when the seen label, seen
  the frame before too, has its point where the unseen one was predicted: ``ratio |a - B|^2 < |a - A|^2`` and
  ``|a - A|^2 - |a - B|^2 > tolerance^2``. That is a swap back (or a swap) that happens while one
  of the two markers is lost: the seen label takes its own marker back before the other returns.

The ratio is below 2 on purpose: in a three-way relabelling the best of its three pairs fits at
least twice as well exchanged, so every such cycle is found. A marker *beside* a real swap (label
A shows B's marker and C sits between them) can pass the ratio test with A, but C's own label
fits its kept point better, so the per-label condition refuses it. Each round takes, at each
frame, only the pair with the largest gain; a second swap at that frame waits for the next round.

The swaps are taken in time order, and each exchanges the two columns from its frame to the end
of the take. A test whose prediction takes its velocity across a swap just taken is off by the
swap's whole jump, so it waits for the next round, which sees that swap mended. The rounds repeat
until one finds nothing (at most :data:`MAX_ROUNDS`; the report says when that stops them). A
swap changes no test beyond ``max_age`` frames after it, so rounds after the first test only
those frames. The labelling held by the most frames is taken as the right one, for each group of
labels that exchange markers with one another (so swaps of other markers elsewhere do not split
its count), and a take that *starts* swapped is mended at its start, not after its swap back.

Only the columns move: the result holds the input's samples exactly (NaN stays NaN, residuals
follow their samples), so undoing a swap is lossless and the same input gives the same output.
Every test is vectorised over frames and pairs; the loops are over rounds and the swaps found.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from mimika.engine._checks import is_number
from mimika.engine.records import Take
from mimika.errors import RecordError

__all__ = ["Swap", "SwapReport", "describe_swaps", "find_swaps", "fix_swaps", "fix_swaps_report", "label_map",
           "DEFAULT_SWAP_TOLERANCE", "DEFAULT_SWAP_RATIO", "DEFAULT_SWAP_MAX_AGE"]

#: mm: a swap must gain more than two markers this far off their predictions.
DEFAULT_SWAP_TOLERANCE = 3.0
#: The exchanged labels' squared error must be at least this many times smaller (< 2: cycles).
DEFAULT_SWAP_RATIO = 1.5
#: s: the longest a marker may be unseen and still be predicted (the default longest gap filled).
DEFAULT_SWAP_MAX_AGE = 0.25
#: Rounds of detection and repair at most; each round mends the swaps it can tell apart.
MAX_ROUNDS = 64
#: (frame, pair) cells per block of the pair test: each of its (frames, m(m-1)/2) arrays is 4 MB
#: in float64, whatever the number of markers (the block's frames are this over the pairs).
_BLOCK_CELLS = 1 << 19


@dataclass(frozen=True, slots=True)
class Swap:
    """One relabelling mended: over file frames ``start .. start + length - 1`` the labels in
    ``labels`` held each other's markers. For a pair ``(A, B)``, A held B's marker and B held A's;
    a longer cycle ``(A, B, C)`` means A held B's, B held C's and C held A's."""

    labels: tuple[str, ...]
    start: int
    length: int

    def text(self) -> str:
        """``A <-> B`` for a pair; ``A <- B <- C <- A`` (each held the next one's marker) for a cycle."""
        if len(self.labels) == 2:
            return f"{self.labels[0]} <-> {self.labels[1]}"
        return " <- ".join(self.labels + self.labels[:1])

    def span(self) -> str:
        """``A <-> B frames 301-420``."""
        return f"{self.text()} frames {self.start}-{self.start + self.length - 1}"


def describe_swaps(swaps, shown: int = 3) -> str:
    """``N (first spans; K more)``: the swaps in one line, for a note or a warning."""
    swaps = tuple(swaps)
    more = f"; {len(swaps) - shown} more" if len(swaps) > shown else ""
    return f"{len(swaps)} ({'; '.join(s.span() for s in swaps[:shown])}{more})"


@dataclass(frozen=True, slots=True)
class SwapReport:
    """What :func:`fix_swaps_report` did."""

    swaps: tuple[Swap, ...]
    rounds: int
    tolerance: float
    ratio: float
    max_age: float
    converged: bool = True

    @property
    def n_samples(self) -> int:
        """Samples (marker x frame) whose label was mended."""
        return sum(s.length * len(s.labels) for s in self.swaps)

    def lines(self) -> list[str]:
        head = (f"swaps: mended {len(self.swaps)} label swaps ({self.n_samples} samples), tolerance "
                f"{self.tolerance:g} mm, ratio {self.ratio:g}")
        if not self.swaps:
            return [f"swaps: none found (tolerance {self.tolerance:g} mm, ratio {self.ratio:g})"]
        out = [head] + [f"  {s.span()} ({s.length})" for s in self.swaps]
        if not self.converged:
            out.append(f"swaps: stopped after {self.rounds} rounds with swaps still found: the take's labels are "
                       "too tangled to mend here; check the frames above")
        return out


def _check_swap_options(tolerance, ratio, max_age) -> tuple[float, float, float]:
    """The three options as floats: tolerance > 0 mm, ratio > 1, max_age >= 0 s; a clear error
    names a bad one."""
    out = []
    for name, value, lo, strict in (("tolerance", tolerance, 0.0, True), ("ratio", ratio, 1.0, True),
                                    ("max_age", max_age, 0.0, False)):
        v = float(value) if is_number(value) else np.nan
        if not np.isfinite(v) or v < lo or (strict and v == lo):
            raise RecordError(f"swap {name} must be a finite number {'>' if strict else '>='} {lo:g}, got {value!r}")
        out.append(v)
    return out[0], out[1], out[2]


def _predictions(pos: np.ndarray, max_age_frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each marker's position predicted from its own earlier samples (module docstring).

    Returns (F, m, 3) predictions (NaN where none), (F, m) int64 row of the last valid sample
    before each frame (-1 where none or too old), and (F, m) bool where the prediction uses a
    velocity (the last two valid samples are consecutive rows)."""
    F, m, _ = pos.shape
    valid = ~np.isnan(pos[..., 0])
    rows = np.arange(F)[:, None]
    last = np.maximum.accumulate(np.where(valid, rows, -1), axis=0)  # last valid row <= t
    prev = np.vstack([np.full((1, m), -1), last[:-1]])  # last valid row < t
    cols = np.broadcast_to(np.arange(m), (F, m))
    prev2 = np.where(prev >= 1, last[np.maximum(prev - 1, 0), cols], -1)  # last valid row < prev
    age = rows - prev
    have = (prev >= 0) & (age <= max_age_frames)
    prev = np.where(have, prev, -1)
    p1 = pos[np.maximum(prev, 0), cols]
    p2 = pos[np.maximum(prev2, 0), cols]
    moving = have & (prev2 >= 0) & (prev2 == prev - 1)
    vel = np.where(moving[..., None], p1 - np.where(moving[..., None], p2, 0.0), 0.0)
    pred = np.where(have[..., None], p1 + vel * age[..., None], np.nan)
    return pred, prev, moving


def _candidates(pos: np.ndarray, tolerance: float, ratio: float, max_age_frames: int,
                rows: np.ndarray) -> tuple[np.ndarray, ...]:
    """Every (frame, i, j, gain) among ``rows`` (sorted frame rows) where the pair's exchanged
    labels fit better (module docstring), and the (F, m) ``prev`` and ``moving`` of
    :func:`_predictions`."""
    F, m, _ = pos.shape
    pred, prev, moving = _predictions(pos, max_age_frames)
    have = prev >= 0  # a prediction
    seen = ~np.isnan(pos[..., 0])
    obs = np.where(seen[..., None], pos, 0.0)
    prd = np.where(have[..., None], pred, 0.0)
    pi, pj = np.triu_indices(m, 1)
    tol2 = tolerance * tolerance
    out_t, out_i, out_j, out_g = [], [], [], []
    chunk = max(1, _BLOCK_CELLS // max(pi.size, 1))
    for s in range(0, rows.size, chunk):
        r = rows[s:s + chunk]
        o, p, sn, hv = obs[r], prd[r], seen[r], have[r]
        # Squared distances from each label's point to each label's prediction, by one batched
        # product per block: d[f, x, y] = |o_x - p_y|^2, in coordinates centred on the frame's
        # predictions (a head far from the origin would cost digits otherwise).
        c = p.sum(axis=1, keepdims=True) / np.maximum(hv.sum(axis=1), 1)[:, None, None]
        o, p = o - c, p - c
        d = (np.einsum("fxk,fxk->fx", o, o)[:, :, None] + np.einsum("fyk,fyk->fy", p, p)[:, None, :]
             - 2.0 * np.matmul(o, p.transpose(0, 2, 1)))
        keep_i, keep_j = d[:, pi, pi], d[:, pj, pj]  # |a - A|^2, |b - B|^2: the labels kept
        swap_i, swap_j = d[:, pj, pi], d[:, pi, pj]  # |b - A|^2, |a - B|^2: the labels exchanged
        both = hv[:, pi] & hv[:, pj]
        si, sj = sn[:, pi], sn[:, pj]
        two = both & si & sj
        gain2 = keep_i + keep_j - swap_i - swap_j
        hit2 = two & (ratio * (swap_i + swap_j) < keep_i + keep_j) & (gain2 > 2.0 * tol2) & (swap_i < keep_i) & (swap_j < keep_j)
        # One of the two unseen: the seen label's point is where the other's was predicted, and
        # the seen label was seen the frame before (an old prediction, carried over a gap at the
        # marker's last speed, can land nearer a neighbour's than its own: no evidence then).
        fresh = prev[r] == r[:, None] - 1
        si_fresh, sj_fresh = fresh[:, pi], fresh[:, pj]
        one_i = both & si & si_fresh & ~sj  # i seen: exchanged, j gets a (label i's point)
        gi = keep_i - swap_j
        hit_i = one_i & (ratio * swap_j < keep_i) & (gi > tol2)
        one_j = both & sj & sj_fresh & ~si
        gj = keep_j - swap_i
        hit_j = one_j & (ratio * swap_i < keep_j) & (gj > tol2)
        gain = np.where(hit2, gain2, np.where(hit_i, gi, gj))
        t, q = np.nonzero(hit2 | hit_i | hit_j)
        out_t.append(r[t])
        out_i.append(pi[q])
        out_j.append(pj[q])
        out_g.append(gain[t, q])
    return (*(np.concatenate(a) for a in (out_t, out_i, out_j, out_g)), prev, moving)


def _resolve(t, i, j, g, prev, moving) -> list[tuple[int, int, int]]:
    """The swaps one round accepts, in time order: at each frame the pair with the largest gain
    (ties: lower columns first). One pair per frame: the largest gain is the surest, and a second
    swap at the same frame is found in the next round, with the first one mended. A frame whose best pair has a
    marker whose prediction takes its velocity across a swap accepted in this round (from the
    swap's frame to the next) is left to the next round, which sees the swap mended: such a
    prediction is off by the swap's whole jump."""
    order = np.lexsort((j, i, -g, t))
    chosen, frame, swapped_at = [], None, {}
    for k in order:
        u, a, b = int(t[k]), int(i[k]), int(j[k])
        if u == frame:
            continue
        frame = u  # the frame's best pair, or nothing at this frame in this round
        if any(moving[u, c] and swapped_at.get(c) == prev[u, c] for c in (a, b)):
            continue
        swapped_at[a] = swapped_at[b] = u
        chosen.append((u, a, b))
    return chosen


def label_map(take: Take, *, tolerance: float = DEFAULT_SWAP_TOLERANCE, ratio: float = DEFAULT_SWAP_RATIO,
              max_age: float = DEFAULT_SWAP_MAX_AGE) -> tuple[np.ndarray, int, bool]:
    """(F, m) int64 source column of every output label at every frame (identity where nothing
    is swapped), the rounds of detection run, and whether the last round found nothing (else
    :data:`MAX_ROUNDS` stopped it). ``take.positions[t, cols[t]]`` is mended.

    The first round tests every frame. A swap applied from frame t on changes no test outside
    t .. t + max_age + 1 (later frames see both labels exchanged alike, and a prediction looks
    back at most that far), so each later round tests only those frames of the last round's swaps."""
    tolerance, ratio, max_age = _check_swap_options(tolerance, ratio, max_age)
    F, m = take.n_frames, take.n_markers
    age = int(np.floor(max_age * take.rate + 1e-9))
    if age < 1:
        raise RecordError(f"swap max_age {max_age:g} s is under one frame at {take.rate:g} Hz, so no marker could be "
                          f"predicted; give at least {1 / take.rate:.3g} s")
    perm = np.broadcast_to(np.arange(m), (F, m)).copy()
    rows = np.arange(F)
    rounds, found = 0, [()]
    while found and rounds < MAX_ROUNDS:
        pos = np.take_along_axis(take.positions, perm[..., None], axis=1)
        found = _resolve(*_candidates(pos, tolerance, ratio, age, rows))
        rounds += 1
        # The round's pairs name the columns of ``pos``; a swap already taken in this round has
        # moved those columns' markers (from its frame on, so at every later frame): where[c] is
        # the column that now holds the marker pos's column c holds.
        where = np.arange(m)
        for t, i, j in found:
            a, b = where[i], where[j]
            perm[t:, [a, b]] = perm[t:, [b, a]]
            where[i], where[j] = b, a
        starts = np.unique([t for t, _, _ in found]).astype(np.int64)
        rows = np.unique((starts[:, None] + np.arange(age + 2)).ravel())
        rows = rows[rows < F]
    # The labelling most frames hold is the right one, for each group of labels that exchange
    # markers with one another (swaps of other markers at other frames do not split its count):
    # compose every row with its inverse.
    ref = np.arange(m)
    out = perm != ref
    graph = coo_matrix((np.ones(int(out.sum())), (np.broadcast_to(ref, (F, m))[out], perm[out])), shape=(m, m))
    _, group = connected_components(graph, directed=False)
    for g in np.unique(group[np.any(out, axis=0)]):
        cols = np.flatnonzero(group == g)
        states, inverse, counts = np.unique(perm[:, cols], axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        first_row = {int(s): int(np.argmax(inverse == s)) for s in np.flatnonzero(counts == counts.max())}
        ref[cols] = states[min(first_row, key=first_row.get)]
    return perm[:, np.argsort(ref)], rounds, not found


def _cycles(row: np.ndarray) -> list[tuple[int, ...]]:
    """Cycles (length >= 2) of one frame's map, each starting at its lowest column."""
    seen, out = set(), []
    for k in range(row.size):
        if row[k] == k or k in seen:
            continue
        cyc, c = [], k
        while c not in seen:
            seen.add(c)
            cyc.append(c)
            c = int(row[c])
        out.append(tuple(cyc))
    return out


def _swaps(cols: np.ndarray, labels: tuple[str, ...], first_frame: int) -> tuple[Swap, ...]:
    """The mended relabellings as runs of frames, one per cycle of columns: cycles of the inverse
    map, since input column ``c`` held the marker ``inverse[c]``."""
    F = cols.shape[0]
    cols = np.argsort(cols, axis=1)
    change = np.flatnonzero(np.any(cols[1:] != cols[:-1], axis=1)) + 1
    bounds = np.concatenate([[0], change, [F]])
    open_runs: dict[tuple[int, ...], int] = {}
    spans: list[tuple[int, int, tuple[int, ...]]] = []
    for s, e in zip(bounds[:-1], bounds[1:]):
        now = set(_cycles(cols[s]))
        for cyc in [c for c in open_runs if c not in now]:
            spans.append((open_runs.pop(cyc), int(s), cyc))
        for cyc in now:
            open_runs.setdefault(cyc, int(s))
    spans += [(s, F, cyc) for cyc, s in open_runs.items()]
    spans.sort(key=lambda x: (x[0], x[2]))
    return tuple(Swap(tuple(labels[c] for c in cyc), first_frame + s, e - s) for s, e, cyc in spans)


def fix_swaps_report(take: Take, *, tolerance: float = DEFAULT_SWAP_TOLERANCE, ratio: float = DEFAULT_SWAP_RATIO,
                     max_age: float = DEFAULT_SWAP_MAX_AGE) -> tuple[Take, SwapReport]:
    """Find label swaps and undo them (module docstring).

    Parameters
    ----------
    take : Take
    tolerance : float, mm
        A swap must gain more than two markers each this far off their predictions (default 3).
    ratio : float, > 1
        The exchanged labels' squared error must be this many times smaller than the kept ones'
        (default 1.5; below 2 so that three-way relabellings are found).
    max_age : float, s
        The longest a marker may be unseen and still be tested (default 0.25).

    Returns
    -------
    take : Take
        The same samples with the swapped columns put back; the input take itself when nothing
        was found.
    report : SwapReport
    """
    cols, rounds, converged = label_map(take, tolerance=tolerance, ratio=ratio, max_age=max_age)
    tolerance, ratio, max_age = _check_swap_options(tolerance, ratio, max_age)
    swaps = _swaps(cols, take.labels, take.first_frame)
    rep = SwapReport(swaps, rounds, tolerance, ratio, max_age, converged)
    if not swaps:
        return take, rep
    pos = np.take_along_axis(take.positions, cols[..., None], axis=1)
    res = None if take.residuals is None else np.take_along_axis(take.residuals, cols, axis=1)
    return take.replace(positions=pos, residuals=res), rep


def fix_swaps(take: Take, **options) -> Take:
    """:func:`fix_swaps_report` without the report."""
    return fix_swaps_report(take, **options)[0]


def find_swaps(take: Take, **options) -> tuple[Swap, ...]:
    """The label swaps :func:`fix_swaps_report` would mend, without changing the take."""
    cols, _, _ = label_map(take, **options)
    return _swaps(cols, take.labels, take.first_frame)
