"""Gap filling of marker takes (METHOD.md §10).

A gap is a run of NaN frames of one marker. A gap no longer than ``max_gap`` is filled

1. from the marker's visible neighbours (``method="neighbours"``): the k markers nearest to it
   in the take's median pose (the markers sharing a layout triangle first, when the layout has
   a hand-made triangulation), keeping the first k that are visible over the whole gap and its
   two bracketing frames. For every frame in and around the gap a rigid fit (Kabsch, no scale)
   maps the neighbours' pose at the last good frame before the gap onto that frame. The marker
   is written in that moving local frame at up to ``context`` good frames on each side, its
   local coordinates are interpolated across the gap by a cubic spline (not-a-knot), and each
   gap frame's fit carries them back, so both ends join the data exactly. With one good frame on
   each side this is METHOD's linear blend of the two one-sided rigid carries; with more it also
   follows the skin's own motion relative to the neighbours (docs/cleanup.md). A gap at the start
   or end of the take has one side only and is carried rigidly from it.
2. else by a cubic spline across the gap (``scipy.interpolate.CubicSpline``, not-a-knot) through
   the marker's own valid samples around it: up to ``context`` contiguous valid frames on each
   side. A gap at the start or end of the take is never extrapolated by a spline.

Longer gaps, and gaps that neither method can fill, stay NaN and are reported. Filling uses the
original samples only (a filled marker never serves as another's neighbour), so the result does
not depend on the order of the markers.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.interpolate import CubicSpline

from mimika.engine._checks import is_number, is_whole
from mimika.engine.cleanup import Gap, GapReport, runs
from mimika.engine.records import MarkerLayout, Take
from mimika.engine.rigid import kabsch
from mimika.errors import RecordError

__all__ = ["fill_gaps", "fill_gaps_report", "neighbour_table", "knock_out", "DEFAULT_MAX_GAP", "DEFAULT_NEIGHBOURS",
           "FILL_METHODS", "DEFAULT_FILL_METHOD"]

#: Longest gap filled by default, seconds (METHOD.md §10).
DEFAULT_MAX_GAP = 0.25
#: Neighbours used for the rigid carry.
DEFAULT_NEIGHBOURS = 6
#: The gap fill methods (``method=``, ``mimika clean --fill``, a job's ``cleanup.fill``), the default first.
FILL_METHODS = ("auto", "neighbours", "spline")
DEFAULT_FILL_METHOD = FILL_METHODS[0]


def _median_pose(pos: np.ndarray) -> np.ndarray:
    """(m, 3) per-marker median over the valid frames; NaN for a marker never seen."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns give NaN, as wanted
        return np.nanmedian(pos, axis=0)


def neighbour_table(take: Take, layout: MarkerLayout | None = None) -> np.ndarray:
    """Candidate neighbours of every marker, best first.

    Parameters
    ----------
    take : Take
    layout : MarkerLayout, optional
        When it has ``triangles``, the markers sharing a triangle with a marker come first
        (nearest first among them), then the others by distance.

    Returns
    -------
    (m, m - 1) int64
        Row j lists the other markers' columns, ordered by preference: mesh neighbours, then
        distance in the take's median pose (markers never seen last).
    """
    med = _median_pose(take.positions)  # (m, 3)
    m = take.n_markers
    diff = med[:, None, :] - med[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))  # (m, m), NaN where unseen
    dist = np.where(np.isnan(dist), np.inf, dist)
    key = dist.copy()
    if layout is not None and layout.triangles:
        col = {lab: i for i, lab in enumerate(take.labels)}
        tri = np.array([[col[l] for l in t] for t in layout.triangles if all(l in col for l in t)], dtype=np.int64)
        if tri.size:
            adj = np.zeros((m, m), dtype=bool)
            for a, b in ((0, 1), (1, 2), (2, 0)):
                adj[tri[:, a], tri[:, b]] = True
                adj[tri[:, b], tri[:, a]] = True
            key = np.where(adj, key - 1e12, key)  # mesh neighbours first, nearest first among them
    np.fill_diagonal(key, np.inf)
    order = np.argsort(key, axis=1, kind="stable")  # (m, m)
    keep = order != np.arange(m)[:, None]  # drop each marker from its own row
    out = order[keep].reshape(m, m - 1)
    return out


def _context(valid: np.ndarray, s: int, e: int, context: int) -> np.ndarray:
    """(c,) rows of up to ``context`` contiguous True rows of ``valid (F,)`` just before ``s`` and after ``e``."""
    F = valid.shape[0]
    b0 = s
    while b0 > 0 and valid[b0 - 1] and s - b0 < context:  # walks at most `context` rows
        b0 -= 1
    a1 = e
    while a1 < F and valid[a1] and a1 - e < context:
        a1 += 1
    return np.concatenate([np.arange(b0, s), np.arange(e, a1)])


def _fill_neighbours(pos, j, s, e, cands, k, context) -> tuple[np.ndarray | None, tuple[int, ...]]:
    F = pos.shape[0]
    lo, hi = max(s - 1, 0), min(e, F - 1)  # rows lo..hi inclusive must see the neighbours
    vis = ~np.isnan(pos[lo : hi + 1, cands, 0]).any(axis=0)  # (m-1,)
    nb = cands[vis][:k]
    names = tuple(int(x) for x in nb)
    if nb.size < 3:
        return None, names
    # context rows: the marker and all chosen neighbours visible, tested only over the rows
    # the context can reach (``context`` either side), not the whole take: one gap's work does
    # not grow with the take
    w0, w1 = max(s - context, 0), min(e + context, F)
    ok = ~np.isnan(pos[w0:w1, j, 0]) & ~np.isnan(pos[w0:w1, nb, 0]).any(axis=1)  # (w1 - w0,)
    ctx = _context(ok, s - w0, e - w0, context) + w0  # (c,)
    rows = np.concatenate([ctx, np.arange(s, e)])
    ref = pos[s - 1 if s > 0 else e, nb]  # (k, 3) neighbours at an anchor define the local frame
    T = kabsch(np.broadcast_to(ref, (len(rows), len(nb), 3)), pos[rows][:, nb])  # (r, 4, 4) local -> capture
    R, t = T[:, :3, :3], T[:, :3, 3]
    c = len(ctx)
    # the marker in the neighbours' local frame at the context rows: q = R^T (p - t)
    q = np.einsum("rji,rj->ri", R[:c], pos[ctx, j] - t[:c])  # (c, 3)
    if s == 0 or e == F or c < 2:
        q_gap = np.broadcast_to(q[np.argmin(np.abs(ctx - (s - 0.5 if s > 0 else e)))], (e - s, 3))
    else:
        q_gap = CubicSpline(ctx.astype(np.float64), q, axis=0)(np.arange(s, e, dtype=np.float64))
    return np.einsum("rij,rj->ri", R[c:], q_gap) + t[c:], names


def _fill_spline(pos, j, s, e, context) -> np.ndarray | None:
    F = pos.shape[0]
    if s == 0 or e == F:
        return None
    w0, w1 = max(s - context, 0), min(e + context, F)  # the rows the context can reach
    t = _context(~np.isnan(pos[w0:w1, j, 0]), s - w0, e - w0, context) + w0  # (c,) rows, >= 1 on each side
    spl = CubicSpline(t.astype(np.float64), pos[t, j], axis=0)
    return spl(np.arange(s, e, dtype=np.float64))


def fill_gaps_report(
    take: Take,
    layout: MarkerLayout | None = None,
    *,
    max_gap: float = DEFAULT_MAX_GAP,
    max_gap_frames: int | None = None,
    method: str = DEFAULT_FILL_METHOD,
    neighbours: int = DEFAULT_NEIGHBOURS,
    context: int = 4,
) -> tuple[Take, GapReport]:
    """Fill short gaps of a take; also return a report of every gap (METHOD.md §10).

    Parameters
    ----------
    take : Take
        Positions (F, m, 3) mm with NaN gaps. Not changed.
    layout : MarkerLayout, optional
        Its hand-made ``triangles`` (if any) rank the neighbours; otherwise the k nearest
        markers in the take's median pose are used.
    max_gap : float, seconds
        Longest gap filled (default 0.25 s): ``floor(max_gap * rate)`` frames.
    max_gap_frames : int, optional
        The same limit as a number of frames; overrides ``max_gap``.
    method : {"auto", "neighbours", "spline"}
        ``auto`` uses the neighbours where at least 3 are visible over the gap, else the spline;
        the other two use only the one method (gaps it cannot fill stay NaN).
    neighbours : int
        k, the neighbours used for the rigid carry (at least 3).
    context : int
        Valid frames on each side through which the spline passes.

    Returns
    -------
    take : Take
        A new take with the filled samples; longer gaps stay NaN. Residuals of filled
        samples stay NaN (nothing measured them).
    report : GapReport
    """
    if method not in FILL_METHODS:
        raise RecordError(f"gap fill method must be one of {list(FILL_METHODS)}, got {method!r}")
    if not is_whole(neighbours, 3):
        raise RecordError(f"neighbours must be >= 3 for a rigid fit (a whole number), got {neighbours!r}")
    if not is_whole(context, 1):
        raise RecordError(f"spline context must be >= 1 frame (a whole number), got {context!r}")
    if max_gap_frames is None:
        if not is_number(max_gap) or not np.isfinite(max_gap * take.rate) or max_gap < 0:
            raise RecordError(f"max_gap must be a non-negative number of seconds, got {max_gap!r}")
        limit = int(np.floor(max_gap * take.rate + 1e-9))
    else:
        if not is_whole(max_gap_frames, 0):
            raise RecordError(f"max_gap_frames must be a non-negative integer, got {max_gap_frames!r}")
        limit = int(max_gap_frames)
    pos = take.positions  # read-only original; fills go into a copy
    out = np.array(pos, copy=True)
    cols, starts, stops = runs(take.missing)
    table = neighbour_table(take, layout) if cols.size else None
    filled: list[Gap] = []
    unfilled: list[Gap] = []
    F = take.n_frames
    for j, s, e in zip(cols.tolist(), starts.tolist(), stops.tolist()):  # one iteration per gap
        lab, L, frame = take.labels[j], e - s, take.first_frame + s
        if L == F:
            unfilled.append(Gap(lab, frame, L, reason="marker never seen"))
            continue
        if L > limit:
            unfilled.append(Gap(lab, frame, L, reason=f"longer than max gap ({limit} frames)"))
            continue
        vals, nb = None, ()
        if method in ("auto", "neighbours"):
            vals, nb = _fill_neighbours(pos, j, s, e, table[j], int(neighbours), int(context))
            used = "neighbours"
        if vals is None and method in ("auto", "spline"):
            vals = _fill_spline(pos, j, s, e, int(context))
            used = "spline"
        if vals is None:
            reasons = [] if method == "spline" else ["fewer than 3 neighbours visible over the gap"]
            if s == 0 or e == F:
                reasons.append("a spline does not extrapolate past the take's " + ("start" if s == 0 else "end"))
            why = ", and ".join(reasons) or "the spline found too little of the marker around the gap"
            unfilled.append(Gap(lab, frame, L, reason=why))
            continue
        out[s:e, j] = vals
        names = tuple(take.labels[i] for i in nb) if used == "neighbours" else ()
        filled.append(Gap(lab, frame, L, method=used, neighbours=names))
    report = GapReport(tuple(filled), tuple(unfilled), limit, take.rate)
    return take.replace(positions=out), report


def fill_gaps(
    take: Take,
    layout: MarkerLayout | None = None,
    *,
    max_gap: float = DEFAULT_MAX_GAP,
    max_gap_frames: int | None = None,
    method: str = DEFAULT_FILL_METHOD,
    neighbours: int = DEFAULT_NEIGHBOURS,
    context: int = 4,
) -> Take:
    """Fill gaps up to ``max_gap`` seconds (METHOD.md §10); see :func:`fill_gaps_report`."""
    return fill_gaps_report(
        take, layout, max_gap=max_gap, max_gap_frames=max_gap_frames, method=method,
        neighbours=neighbours, context=context,
    )[0]


def knock_out(take: Take, length: int, rng: np.random.Generator, *, margin: int = 20) -> np.ndarray:
    """Positions with one gap of ``length`` frames in each of several markers, at disjoint times.

    For measuring gap filling on real takes (benchmarks/cleanup.py, the tests): marker ``j``
    loses frames ``s .. s + length - 1``, with ``margin`` visible frames around every gap and no
    two gaps at the same time. Returns a new (F, m, 3) array; ``take`` is not changed.
    """
    F, m, _ = take.positions.shape
    slot = length + 2 * margin
    n = min(m, F // slot - 1)
    pos = np.array(take.positions)
    for i, j in enumerate(rng.choice(m, n, replace=False)):  # one gap per chosen marker
        s = margin + i * slot
        pos[s : s + length, j] = np.nan
    return pos
