"""Take clean-up benchmark (METHOD.md §10): gap fill error per gap length, neighbour vs spline,
and the head-stabilisation residual of the four AnimFace takes.

Procedure (the same as tests/engine/test_cleanup_gaps.py): the AnimFace takes have no gaps, so
runs of ``L`` frames are knocked out of real markers (4 rounds; in each round and take, one gap
in each of several markers, at disjoint times, 20 frames from any other gap; seed 7), filled,
and compared with the real samples. Run: ``python benchmarks/cleanup.py`` (about 10 s).
"""

from __future__ import annotations

import time

import numpy as np
from _common import SAMPLES, machine_info, markdown_table

from mimika.engine import fill_gaps_report, stabilize_report
from mimika.engine.gaps import knock_out
from mimika.io import read_layout, read_take

TAKES = ("Cheeks", "Eyebrows", "Jaw", "Nose")
LENGTHS = (5, 10, 20, 30, 45, 60)


def main() -> None:
    takes = [read_take(SAMPLES / "animface" / f"{n}.csv") for n in TAKES]
    layout = read_layout(SAMPLES / "animface" / "animface41.layout.toml")
    print("## Take clean-up\n")
    print(machine_info() + "\n")
    print("### Gap filling on AnimFace (knocked-out runs of real markers, all four takes)\n")
    rows = []
    for L in LENGTHS:
        rng = np.random.default_rng(7)
        err = {"neighbours": [], "spline": []}
        secs = {"neighbours": 0.0, "spline": 0.0}
        gaps = 0
        for _ in range(4):
            for take in takes:
                gappy = take.replace(positions=knock_out(take, L, rng))
                hole = gappy.missing
                for method in err:
                    t0 = time.perf_counter()
                    out, rep = fill_gaps_report(gappy, max_gap_frames=max(LENGTHS), method=method)
                    secs[method] += time.perf_counter() - t0
                    err[method].append(np.linalg.norm(out.positions[hole] - take.positions[hole], axis=-1))
                gaps += len(rep.filled)
        e = {k: np.concatenate(v) for k, v in err.items()}
        rms = {k: float(np.sqrt((v**2).mean())) for k, v in e.items()}
        p95 = {k: float(np.percentile(v, 95)) for k, v in e.items()}
        rows.append([L, f"{L / 60:.3g}", gaps, rms["neighbours"], rms["spline"], rms["neighbours"] / rms["spline"],
                     p95["neighbours"], p95["spline"], 1e3 * secs["neighbours"] / gaps, 1e3 * secs["spline"] / gaps])
    print(markdown_table(
        ["gap (frames)", "gap (s)", "gaps", "neighbours RMS mm", "spline RMS mm", "ratio nb/spline",
         "neighbours p95 mm", "spline p95 mm", "neighbours ms/gap", "spline ms/gap"], rows))
    print("\n### Head stabilisation residual (rigid markers: "
          + ", ".join(layout.rigid) + "), mm RMS per frame\n")
    rows = []
    for name, take in zip(TAKES, takes):
        t0 = time.perf_counter()
        head, T, rep = stabilize_report(take, layout)
        dt = time.perf_counter() - t0
        r = rep.residual
        fh = ["ForeHead_M", "ForeHead_L", "ForeHead_R"]
        raw = np.linalg.norm(take.select(fh) - take.select(fh)[0], axis=-1).max()
        still = np.linalg.norm(head.select(fh) - head.select(fh)[0], axis=-1).max()
        rows.append([name, take.n_frames, np.median(r), np.percentile(r, 95), r.max(), raw, still, 1e3 * dt])
    print(markdown_table(["take", "frames", "median", "p95", "max", "forehead travel raw mm",
                          "forehead travel stabilised mm", "time ms"], rows))
    print()


if __name__ == "__main__":
    main()
