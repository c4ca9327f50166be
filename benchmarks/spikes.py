"""Spike benchmark (docs/cleanup.md, "Spikes"): mimika's cubic test against a Hampel filter, on
spikes put into the four real AnimFace takes.

Procedure: the AnimFace takes hold no spikes (tests/engine/test_cleanup_spikes.py). Each trial
takes one of them, adds 0.3 mm of Gaussian noise per axis on every other trial, and puts in 1-8
spikes: runs of 1-3 frames of random markers offset 6-40 mm in a random direction, at least
6 frames from the take's ends and from each other on one marker; in the second table each sample
of a spike has its own offset (6-40 mm) and direction, as real dropouts and reflections give. A
method *finds* a spike's
sample when it marks it; *false* marks are samples marked that were not put in. After each method
the marked samples are gap-filled (``fill_gaps``) and the error to the truth is measured over
the spikes' samples.

The peer is the Hampel filter, the usual outlier filter for a time series: a sample is marked
when it is more than ``threshold`` mm (the same 5 mm as mimika's) from the per-axis running
median of a centred 7-frame window (``scipy.ndimage.median_filter``), one pass, all frames at
once. Run: ``python benchmarks/spikes.py`` (about 30 s).
"""

from __future__ import annotations

import time

import numpy as np
from _common import SAMPLES, machine_info, markdown_table
from scipy.ndimage import median_filter

from mimika.engine import fill_gaps, remove_spikes_report
from mimika.engine.spikes import DEFAULT_SPIKE_THRESHOLD
from mimika.io import read_take

TAKES = ("Cheeks", "Eyebrows", "Jaw", "Nose")
TRIALS = 40  # per take
WINDOW = 7


def hampel(pos: np.ndarray, threshold: float = DEFAULT_SPIKE_THRESHOLD, window: int = WINDOW) -> np.ndarray:
    """(F, m) bool: samples further than ``threshold`` mm from the running per-axis median."""
    med = median_filter(pos, size=(window, 1, 1), mode="nearest")
    return np.linalg.norm(pos - med, axis=-1) > threshold


def _spikes(truth: np.ndarray, rng: np.random.Generator, varied: bool = False) -> tuple[np.ndarray, np.ndarray]:
    F, m, _ = truth.shape
    pos, mask = np.array(truth), np.zeros((F, m), bool)
    for _ in range(rng.integers(1, 9)):
        c, k = int(rng.integers(m)), int(rng.integers(1, 4))
        r = int(rng.integers(6, F - k - 6))
        if mask[r - 6 - k:r + k + 6, c].any():
            continue
        if varied:  # each sample its own offset and direction
            d = rng.normal(size=(k, 3))
            pos[r:r + k, c] += d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(6.0, 40.0, (k, 1))
        else:
            d = rng.normal(size=3)
            pos[r:r + k, c] += d / np.linalg.norm(d) * rng.uniform(6.0, 40.0)
        mask[r:r + k, c] = True
    return pos, mask


def main() -> None:
    takes = [read_take(SAMPLES / "animface" / f"{n}.c3d") for n in TAKES]
    print("## Spikes\n")
    print(machine_info() + "\n")
    for seed, varied, what in ((13, False, "one offset per spike"), (14, True, "each sample its own offset and direction")):
        print(f"### Spikes put into the AnimFace takes: {what} ({TRIALS} trials per take; seed {seed})\n")
        spike_table(takes, np.random.default_rng(seed), varied)
    rng = np.random.default_rng(13)
    print("### False marks on the clean takes\n")
    rows = []
    for name, take in zip(TAKES, takes):
        for sd in (0.0, 0.5, 1.0):
            pos = take.positions + (rng.normal(scale=sd, size=take.positions.shape) if sd else 0.0)
            m_false = int(remove_spikes_report(take.replace(positions=pos, residuals=None))[0].missing.sum())
            rows.append([name, take.n_frames, f"{sd:g}", m_false, int(hampel(pos).sum())])
    print(markdown_table(["take", "frames", "noise mm", "mimika false marks", "Hampel false marks"], rows))


def spike_table(takes, rng: np.random.Generator, varied: bool) -> None:
    keys = ("mimika", "Hampel")
    st = {k: {"found": 0, "false": 0, "s": 0.0, "err": []} for k in keys}
    put = 0
    for take in takes:
        for trial in range(TRIALS):
            truth = take.positions + (rng.normal(scale=0.3, size=take.positions.shape) if trial % 2 else 0.0)
            pos, mask = _spikes(truth, rng, varied)
            put += int(mask.sum())
            t0 = time.perf_counter()
            marked_m = remove_spikes_report(take.replace(positions=pos, residuals=None))[0].missing
            t1 = time.perf_counter()
            marked_h = hampel(pos)
            t2 = time.perf_counter()
            for key, marked, secs in (("mimika", marked_m, t1 - t0), ("Hampel", marked_h, t2 - t1)):
                st[key]["found"] += int((marked & mask).sum())
                st[key]["false"] += int((marked & ~mask).sum())
                st[key]["s"] += secs
                holed = np.where(marked[..., None], np.nan, pos)
                filled = fill_gaps(take.replace(positions=holed, residuals=None)).positions
                st[key]["err"].append(np.linalg.norm(filled[mask] - truth[mask], axis=-1))
    rows = []
    for k in keys:
        e = np.concatenate(st[k]["err"])
        e = e[np.isfinite(e)]
        rows.append([k, put, f"{st[k]['found']} ({100 * st[k]['found'] / put:.1f} %)", st[k]["false"],
                     float(np.sqrt(np.mean(e ** 2))), float(np.percentile(e, 95)), 1e3 * st[k]["s"] / (TRIALS * len(takes))])
    print(markdown_table(["method", "spike samples", "found", "false marks", "RMS mm after fill", "p95 mm after fill",
                          "ms per take"], rows))
    print(f"\nTime ratio Hampel / mimika: {st['Hampel']['s'] / st['mimika']['s']:.2f}x. The error after the fill is over "
          "the spikes' samples: a missed spike keeps its offset, a found one the gap fill's error.\n")


if __name__ == "__main__":
    main()
