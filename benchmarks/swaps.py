"""Label-swap benchmark (docs/cleanup.md, "Label swaps"): mimika's pair test against a
frame-by-frame assignment tracker, on swaps put into the four real AnimFace takes.

Procedure: the AnimFace takes hold no swaps (tests/engine/test_cleanup_swaps.py). Each trial takes
one of them, knocks out 0-5 short gaps (1-11 frames) and on every other trial adds 0.3 mm of
Gaussian noise per axis (the truth), then relabels 1-4 random sets of markers over random frame
ranges (two-thirds pairs, one-third three-way cycles; each shorter than a quarter of the take and
starting after its first frame, so both methods can take the first labelling as right). A trial
is *mended* when the result equals the truth sample for sample; "wrong samples" counts the
marker x frame samples left with another marker's data. False swaps: each clean take (no noise,
and with 1 mm noise per axis) run through both.

The peer is the textbook tracker: frame by frame, each label's position is predicted from the
*mended* previous frames (constant velocity, as mimika predicts) and the visible points are
given to the predicted labels by the minimum-cost assignment (``scipy.optimize.linear_sum_assignment``
on squared distances), one call per frame. Run: ``python benchmarks/swaps.py`` (about a minute).
"""

from __future__ import annotations

import time

import numpy as np
from _common import SAMPLES, machine_info, markdown_table
from scipy.optimize import linear_sum_assignment

from mimika.engine import fix_swaps_report
from mimika.engine.swaps import DEFAULT_SWAP_MAX_AGE
from mimika.io import read_take

TAKES = ("Cheeks", "Eyebrows", "Jaw", "Nose")
TRIALS = 40  # per take
OCCLUSIONS = 60  # per take


def assignment_peer(pos: np.ndarray, rate: float, max_age: float = DEFAULT_SWAP_MAX_AGE) -> np.ndarray:
    """(F, m, 3) positions relabelled frame by frame by the minimum-cost assignment."""
    F, m, _ = pos.shape
    out = np.array(pos)
    age_max = int(np.floor(max_age * rate + 1e-9))
    last = np.full(m, -1)
    last2 = np.full(m, -1)
    for t in range(F):
        seen = ~np.isnan(out[t, :, 0])
        have = (last >= 0) & (t - last <= age_max)
        if t == 0 or not have.any():
            labels = np.flatnonzero(seen)
        else:
            p1 = out[np.maximum(last, 0), np.arange(m)]
            p2 = out[np.maximum(last2, 0), np.arange(m)]
            moving = have & (last2 == last - 1)
            pred = p1 + np.where(moving[:, None], p1 - p2, 0.0) * (t - last)[:, None]
            rows = np.flatnonzero(have & seen)  # labels predicted and seen: their points are shared out
            if rows.size > 1:
                pts = out[t, rows]
                cost = ((pred[rows, None, :] - pts[None, :, :]) ** 2).sum(-1)
                r, c = linear_sum_assignment(cost)
                out[t, rows[r]] = pts[c]
            labels = np.flatnonzero(seen)
        last2[labels] = last[labels]
        last[labels] = t
    return out


def _relabel(truth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    F, m, _ = truth.shape
    pos = np.array(truth)
    for _ in range(rng.integers(1, 5)):
        k = int(rng.choice([2, 2, 3]))
        cols = [int(c) for c in rng.choice(m, k, replace=False)]
        s = int(rng.integers(1, F - 1))
        e = min(F, s + int(rng.integers(1, F // 4)))
        pos[s:e, cols] = pos[s:e, cols[1:] + cols[:1]]
    return pos


def _wrong(got: np.ndarray, truth: np.ndarray) -> int:
    same = (got == truth) | (np.isnan(got) & np.isnan(truth))
    return int((~same.all(axis=-1)).sum())


def main() -> None:
    takes = [read_take(SAMPLES / "animface" / f"{n}.c3d") for n in TAKES]
    print("## Label swaps\n")
    print(machine_info() + "\n")
    print(f"### Swaps put into the AnimFace takes ({TRIALS} trials per take; seed 11)\n")
    rng = np.random.default_rng(11)
    stats = {k: {"mended": 0, "wrong": 0, "s": 0.0} for k in ("mimika", "peer")}
    trials = relabelled = rounds = 0
    for take in takes:
        F, m = take.n_frames, take.n_markers
        for trial in range(TRIALS):
            truth = np.array(take.positions)
            for _ in range(rng.integers(0, 6)):
                truth[(s := int(rng.integers(F - 12))):s + int(rng.integers(1, 12)), int(rng.integers(m))] = np.nan
            if trial % 2:
                truth = truth + rng.normal(scale=0.3, size=truth.shape)
            pos = _relabel(truth, rng)
            relabelled += _wrong(pos, truth)
            t0 = time.perf_counter()
            mended, rep = fix_swaps_report(take.replace(positions=pos, residuals=None))
            t1 = time.perf_counter()
            peer = assignment_peer(pos, take.rate)
            t2 = time.perf_counter()
            for key, got, secs in (("mimika", mended.positions, t1 - t0), ("peer", peer, t2 - t1)):
                w = _wrong(got, truth)
                stats[key]["mended"] += w == 0
                stats[key]["wrong"] += w
                stats[key]["s"] += secs
            trials += 1
            rounds = max(rounds, rep.rounds)
    rows = [[k, trials, f"{v['mended']} ({100 * v['mended'] / trials:.0f} %)", v["wrong"],
             f"{100 * v['wrong'] / relabelled:.2f} %", 1e3 * v["s"] / trials] for k, v in stats.items()]
    print(markdown_table(["method", "trials", "mended exactly", "wrong samples", "of relabelled", "ms per take"], rows))
    print(f"\nRelabelled samples over all trials: {relabelled}. mimika's most rounds in a trial: {rounds}. "
          f"Time ratio peer / mimika: {stats['peer']['s'] / stats['mimika']['s']:.1f}x.\n")
    print("### False swaps on the clean takes\n")
    rows = []
    for name, take in zip(TAKES, takes):
        for sd in (0.0, 1.0):
            truth = take.positions + (rng.normal(scale=sd, size=take.positions.shape) if sd else 0.0)
            t0 = time.perf_counter()
            mended, rep = fix_swaps_report(take.replace(positions=truth, residuals=None))
            t1 = time.perf_counter()
            peer = assignment_peer(truth, take.rate)
            t2 = time.perf_counter()
            rows.append([name, take.n_frames, f"{sd:g}", len(rep.swaps), _wrong(mended.positions, truth),
                         _wrong(peer, truth), 1e3 * (t1 - t0), 1e3 * (t2 - t1), (t2 - t1) / (t1 - t0)])
    print(markdown_table(["take", "frames", "noise mm", "mimika swaps", "mimika wrong samples", "peer wrong samples",
                          "mimika ms", "peer ms", "ratio peer/mimika"], rows))
    print(f"\n### False swaps where two neighbours are lost together in fast motion ({OCCLUSIONS} cases per take)\n")
    print("Each case: a pair of markers within 30 mm of each other, lost together at one of the first marker's 3 "
          "fastest frames, the first for 5, 10 or 14 frames and the second for 4 frames longer; no swap put in.\n")
    rows = []
    for name, take in zip(TAKES, takes):
        P = take.positions
        D = np.linalg.norm(P[0][:, None] - P[0][None], axis=-1)
        speed = np.linalg.norm(np.diff(P, axis=0), axis=-1)
        pairs = np.argwhere((D < 30) & (D > 0))
        cases = mimika_false = mimika_wrong = peer_wrong = 0
        for k in rng.choice(len(pairs), OCCLUSIONS, replace=False):
            i, j = (int(c) for c in pairs[k])
            s = int(rng.choice(np.argsort(speed[:, i])[-3:])) + 1
            L = int(rng.choice([5, 10, 14]))
            if s + L + 4 >= take.n_frames:
                continue
            truth = np.array(P)
            truth[s:s + L, i] = np.nan
            truth[s:s + L + 4, j] = np.nan
            mended, rep = fix_swaps_report(take.replace(positions=truth, residuals=None))
            cases += 1
            mimika_false += bool(rep.swaps)
            mimika_wrong += _wrong(mended.positions, truth)
            peer_wrong += _wrong(assignment_peer(truth, take.rate), truth)
        rows.append([name, cases, mimika_false, mimika_wrong, peer_wrong])
    print(markdown_table(["take", "cases", "mimika cases with a false swap", "mimika wrong samples", "peer wrong samples"], rows))


if __name__ == "__main__":
    main()
