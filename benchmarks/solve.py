"""Shape solve (``solve_shapes``) on the ICT face: speed, defaults, Eq. 8, a real take.

Speed and exactness against scipy, the choice of its defaults, the comparison with Eq. 8 where
the expression lies in the shapes, and the real AnimFace Jaw take retargeted onto the ICT face.

Scene: the ICT face region (9,409 vertices, 53 expression shapes, mm) with the 41 AnimFace markers
of samples/ict-facekit/ict41.markers.csv and the default ``build_rig`` (as benchmarks/fidelity.py).

Tables:

1. speed and exactness: synthetic smooth weight curves (Gaussian bumps, most shapes off at a
   time, some weights past the upper bound 1) plus 0.3 mm marker noise, 1,590 and 10,000 frames;
   ``solve_shapes`` (smooth 0 and 1) against ``scipy.optimize.lsq_linear(method="bvls")`` frame by
   frame on the same stacked problem.
2. the defaults: a sweep of ridge x smooth at 0.1, 0.3 and 0.6 mm marker noise (1,590 frames),
   weight, vertex and marker errors against the true curves.
3. against Eq. 8 (``deform``) on ICT's 53 shapes and fidelity.py's 40 random mixes, where the
   truth lies in the span of the shapes (the solve's best case).
4. the AnimFace Jaw take retargeted onto the ICT face (``mimika retarget``), solved onto ICT's
   shapes: residuals, active shapes, jawOpen against the chin's drop (no ground truth).
5. exclusive groups (``exclusive=``, six antagonistic pairs of ICT's shapes): on curves whose truth
   never mixes a pair, under marker noise, the weight and vertex errors with and without them; on
   the Jaw take of table 4, how often the plain solve mixes a pair, and what holding the smaller
   at 0 costs in residual and time.
6. neutral calibration (``neutral=``): table 1's curves with a neutral hold at the start and every
   marker off the rig's rest by a constant offset (markers put on again), under marker noise;
   solved from the rig's rest, calibrated on one frame and on the hold's mean, against the true
   zero.

Run: ``python benchmarks/solve.py`` (about 4 minutes on 2 shared cores; ``--quick``: 1,590 frames
only in table 1, one noise level in the sweep, about 2 minutes). ``solve_shapes`` runs its solve
on one BLAS thread (threadpoolctl): OpenBLAS's threads made the banded Cholesky of smooth > 0 up
to 100x slower on a busy machine.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from _common import SAMPLES, machine_info, markdown_table
from fidelity import MARKERS_CSV, N_MIXES, ict_face, read_markers
from scipy.optimize import lsq_linear

from mimika.engine import ExampleShapes, Rig, apply_transforms, build_rig, deform, invert_transforms
from mimika.engine.solve import DEFAULT_SOLVE_RIDGE, DEFAULT_SOLVE_SMOOTH, marker_basis, shape_points, solve_shapes
from mimika.io import read_layout, read_shapes, read_take

LAYOUT = SAMPLES / "animface" / "animface41.layout.toml"
JAW = SAMPLES / "animface" / "Jaw.c3d"
JAW_FRAMES = 1590
RIDGES = (1e-5, 1e-4, 1e-3, 1e-2)
SMOOTHS = (0.0, 0.1, 1.0, 10.0)
NOISES = (0.1, 0.3, 0.6)
BVLS_SUBSET = 2000  # frames of the 10,000-frame take BVLS is timed on (then scaled)
#: The defaults, and the reference every sweep ratio is taken against: each frame solved alone.
DEFAULTS = (DEFAULT_SOLVE_RIDGE, DEFAULT_SOLVE_SMOOTH)
BASE = (1e-3, 0.0)
#: Antagonistic pairs of ICT's shapes (table 5): a face cannot do both at once.
PAIRS = [("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"), ("eyeLookIn_L", "eyeLookOut_L"),
         ("eyeLookIn_R", "eyeLookOut_R"), ("eyeLookUp_L", "eyeLookDown_L"), ("eyeLookUp_R", "eyeLookDown_R")]


def curves(n_frames: int, n_shapes: int, seed: int, *, peak: float = 1.3) -> np.ndarray:
    """(F, S) smooth weight curves: Gaussian bumps (3 per shape per 1,590 frames, each shape on
    with probability 0.3 per round, widths 5..30 frames, heights 0.2..1), clipped to [0, 1] and
    scaled by ``peak`` (1.3: tops past the upper bound 1, as tests/engine/test_solve.py does)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None]
    W = np.zeros((n_frames, n_shapes))
    for _ in range(max(3, round(3 * n_frames / JAW_FRAMES))):
        on = rng.random(n_shapes) < 0.3
        c, w, h = rng.uniform(0, n_frames, n_shapes), rng.uniform(5, 30, n_shapes), rng.uniform(0.2, 1, n_shapes)
        W += on * h * np.exp(-np.minimum(0.5 * ((t - c) / w) ** 2, 30.0))
    W[W < 1e-12] = 0.0
    return np.clip(W, 0.0, 1.0) * peak


def markers_of(rig, A, W, noise: float, seed: int) -> np.ndarray:
    """(F, m, 3) marker positions the weights put on the rig's rest markers, plus Gaussian noise
    (mm per coordinate; the same unit draw for every noise level of one seed)."""
    m = len(rig.labels)
    P = rig.rest_markers + (W @ A.T).reshape(len(W), m, 3)
    return P + noise * np.random.default_rng(seed).standard_normal(P.shape)


def timed(fn, repeat: int):
    """(best seconds, last result) over ``repeat`` calls, no warm-up (for the slow peer)."""
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def bvls(A, B, ridge):
    """scipy's BVLS frame by frame on the stacked problem of tests/engine/test_solve.py: data rows
    plus ``sqrt(ridge sigma^2) I`` ridge rows, bounds [0, 1]."""
    S = A.shape[1]
    sigma2 = np.sum(A * A) / S
    Aa = np.vstack([A, np.sqrt(ridge * sigma2) * np.eye(S)])
    z = np.zeros(S)
    return np.array([lsq_linear(Aa, np.r_[b, z], bounds=(0, 1), method="bvls", tol=1e-12).x for b in B])


def kkt_violation(A, X, B, ridge, smooth, lo=0.0, hi=1.0) -> float:
    """Largest violation of the bounded problem's optimality conditions (all markers visible),
    relative to the largest gradient entry: 0 at the exact optimum."""
    S = A.shape[1]
    sigma2 = np.sum(A * A) / S
    g = X @ (A.T @ A) - B @ A + sigma2 * ridge * X
    if smooth and len(X) > 1:
        d = np.diff(X, axis=0) * sigma2 * smooth
        g[:-1] -= d
        g[1:] += d
    free = (X > lo) & (X < hi)
    v = np.concatenate([np.abs(g[free]), np.maximum(-g[X <= lo], 0), np.maximum(g[X >= hi], 0)])
    return float(v.max(initial=0.0) / (np.abs(B @ A).max() + sigma2))


class Scene:
    def __init__(self):
        layout = read_layout(LAYOUT)
        neutral, faces, deltas, names, _ = ict_face()
        vertex_of = read_markers(MARKERS_CSV)
        labels = tuple(lab for lab in layout.labels if lab in vertex_of)
        mesh = trimesh.Trimesh(neutral, faces, process=False)
        self.rig = build_rig(mesh, {lab: neutral[vertex_of[lab]] for lab in labels}, layout)
        self.mv = np.array([vertex_of[lab] for lab in self.rig.labels])
        self.shapes = ExampleShapes(neutral, deltas, tuple(names))
        self.A = marker_basis(self.rig, self.shapes)
        D = deltas.reshape(len(names), -1)
        self.gram = D @ D.T  # (S, S): vertex error of a weight error e is e' G e over the face
        self.n = len(neutral)

    def vertex_rms(self, X, W) -> float:
        """RMS vertex error (mm, over the face's 9,409 vertices and all frames) of
        ``shape_points(shapes, X)`` against ``shape_points(shapes, W)``, through the shapes' Gram."""
        E = X - W
        return float(np.sqrt(np.einsum("fs,st,ft->", E, self.gram, E) / (len(E) * self.n)))


def speed_table(sc: Scene, quick: bool) -> None:
    rig, shapes, A = sc.rig, sc.shapes, sc.A
    S = A.shape[1]
    print("## 1. Speed and exactness against scipy\n")
    print(f"Synthetic weight curves on ICT's {S} shapes (Gaussian bumps, about 3 per shape per 1,590 frames, most "
          "shapes off at a time, tops at 1.3: past the upper bound 1, so both bounds are active), plus 0.3 mm marker "
          f"noise; ridge {DEFAULT_SOLVE_RIDGE:g}, bounds [0, 1]. mimika: `solve_shapes`, best of 3 (2 at 10,000 frames; smooth 1 "
          "there: one run). Peer: "
          "`scipy.optimize.lsq_linear(method='bvls', tol=1e-12)` frame by frame on the same stacked problem (data "
          "rows plus `sqrt(ridge sigma2) I`, `sigma2 = sum(A**2)/S`), best of 2 (one Python call per frame, what a "
          "user of scipy would write). Smooth 1 couples the frames into one problem that no scipy solver takes as "
          "it is, so it has no peer here; its exactness is its KKT violation (0 at the optimum, relative to the "
          "largest gradient entry).\n")
    rows = []
    for F in ((JAW_FRAMES,) if quick else (JAW_FRAMES, 10_000)):
        W = curves(F, S, seed=11)
        P = markers_of(rig, A, W, 0.3, seed=12)
        B = (P - rig.rest_markers).reshape(F, -1)
        solve_shapes(rig, shapes, P[:100])  # warm-up
        t0, c = timed(lambda: solve_shapes(rig, shapes, P, smooth=0.0), repeat=3 if F <= JAW_FRAMES else 2)
        sub = F if F <= JAW_FRAMES else BVLS_SUBSET
        tb, ref = timed(lambda: bvls(A, B[:sub], DEFAULT_SOLVE_RIDGE), repeat=2)
        tb *= F / sub
        diff = float(np.abs(c.weights[:sub] - ref).max())
        t1, c1 = timed(lambda: solve_shapes(rig, shapes, P, smooth=1.0), repeat=2 if F <= JAW_FRAMES else 1)
        at = f"{100 * np.mean(c.weights == 0):.0f} % at 0, {100 * np.mean(c.weights == 1):.2f} % at 1"
        note = "" if sub == F else f" (timed on the first {sub:,} frames, x {F / sub:g})"
        rows += [
            [F, "mimika solve_shapes, smooth 0", t0, F / t0, 1.0, f"KKT {kkt_violation(A, c.weights, B, DEFAULT_SOLVE_RIDGE, 0):.1e}; {at}"],
            [F, "scipy lsq_linear bvls, frame by frame" + note, tb, F / tb, tb / t0, f"max abs weight diff {diff:.1e}"],
            [F, "mimika solve_shapes, smooth 1 (no peer)", t1, F / t1, t1 / t0,
             f"KKT {kkt_violation(A, c1.weights, B, DEFAULT_SOLVE_RIDGE, 1.0):.1e}; {c1.solver['active_set_rounds']} rounds"],
        ]
    print(markdown_table(["frames", "method", "seconds", "frames/s", "time / mimika smooth 0", "exactness"], rows))
    print()


def sweep_table(sc: Scene, quick: bool) -> tuple[float, float]:
    rig, shapes, A = sc.rig, sc.shapes, sc.A
    S = A.shape[1]
    F = JAW_FRAMES
    W = np.clip(curves(F, S, seed=21), 0.0, 1.0)
    noises = (0.3,) if quick else NOISES
    print("## 2. Choosing the defaults: ridge x smooth\n")
    print(f"The table 1 setup at {F:,} frames (another seed), with the truth clipped to [0, 1] so that it is feasible "
          "(its plateaus at 1 keep the upper bound active), and the same unit noise draw scaled to each level "
          "(mm per marker coordinate). Weight RMS: against the true curves, over all frames and shapes. Vertex RMS: "
          "`shape_points(shapes, solved)` against `shape_points(shapes, true)` over the face's 9,409 vertices and all "
          "frames (mm). Marker residual: RMS over frames of `ShapeCurves.residual` (mm; the noise alone is about "
          "sqrt(3) x noise). **Bold**: the best vertex RMS at that noise level; *italic*: the best weight RMS. "
          "Seconds: one run each.\n")
    res = {}
    for noise in noises:
        P = markers_of(rig, A, W, noise, seed=22)
        for r in RIDGES:
            for s in SMOOTHS:
                t0 = time.perf_counter()
                c = solve_shapes(rig, shapes, P, ridge=r, smooth=s)
                dt = time.perf_counter() - t0
                res[noise, r, s] = (float(np.sqrt(np.mean((c.weights - W) ** 2))), sc.vertex_rms(c.weights, W),
                                    float(np.sqrt(np.mean(c.residual ** 2))), dt)
        if noise == noises[0]:  # the Gram shortcut against shape_points itself, on 200 frames
            c = solve_shapes(rig, shapes, P[:200])
            direct = float(np.sqrt(np.mean(np.sum((shape_points(shapes, c.weights) - shape_points(shapes, W[:200])) ** 2, axis=2))))
            check = abs(direct - sc.vertex_rms(c.weights, W[:200])) / direct
        best_v = min((k for k in res if k[0] == noise), key=lambda k: res[k][1])
        best_w = min((k for k in res if k[0] == noise), key=lambda k: res[k][0])
        rows = []
        for r in RIDGES:
            for s in SMOOTHS:
                k = (noise, r, s)
                cells = [f"{res[k][0]:.4f}", f"{res[k][1]:.4f}", f"{res[k][2]:.4f}", f"{res[k][3]:.2f}"]
                if k == best_w:
                    cells[0] = f"*{cells[0]}*"
                if k == best_v:
                    cells[1] = f"**{cells[1]}**"
                tag = " (defaults)" if (r, s) == DEFAULTS else " (frames alone)" if (r, s) == BASE else ""
                rows.append([f"{r:g}", f"{s:g}{tag}", *cells])
        print(f"Noise {noise} mm:\n")
        print(markdown_table(["ridge", "smooth", "weight RMS", "vertex RMS mm", "marker residual mm", "seconds"], rows))
        print()
    print(f"(The vertex RMS through the shapes' 53 x 53 Gram matrix equals `shape_points` itself to {check:.0e}, checked on 200 frames.)\n")
    base = BASE
    alt = (1e-4, 1.0)

    def gmean(key, i):  # geometric mean over the noise levels of the ratio to each frame solved alone
        return float(np.exp(np.mean([np.log(res[(n, *key)][i] / res[(n, *base)][i]) for n in noises])))

    settings = [(r, s) for r in RIDGES for s in SMOOTHS]
    best = min(settings, key=lambda k: gmean(k, 1))
    order = sorted(settings, key=lambda k: gmean(k, 1))
    print("Summary: each setting's vertex RMS over that of each frame solved alone (ridge 1e-3, smooth 0) at each noise level, "
          "and the geometric mean over the levels, best first; the same mean for the weight RMS.\n")
    rows = []
    for k in order:
        mark = " (best on average)" if k == best else " (defaults)" if k == DEFAULTS else " (frames alone)" if k == base else ""
        rows.append([f"{k[0]:g}", f"{k[1]:g}{mark}", *[f"{res[(n, *k)][1] / res[(n, *base)][1]:.4f}" for n in noises],
                     f"{gmean(k, 1):.4f}", f"{gmean(k, 0):.4f}"])
    print(markdown_table(["ridge", "smooth", *[f"vertex / frames alone, {n} mm" for n in noises], "vertex, mean", "weight, mean"], rows))
    print()
    gain = 1 - gmean(best, 1)
    over_alt = 1 - gmean(best, 1) / gmean(alt, 1)
    print(f"Best on average (vertex RMS): ridge {best[0]:g}, smooth {best[1]:g}: {100 * gain:.1f} % lower vertex RMS than "
          f"each frame solved alone (weight RMS {100 * (1 - gmean(best, 0)):.1f} % lower) and {100 * over_alt:.1f} % lower "
          f"than (1e-4, 1) (geometric means over the noise levels). Within 1 % of it on vertex RMS: "
          + ", ".join(f"({k[0]:g}, {k[1]:g})" for k in order if k != best and gmean(k, 1) <= 1.01 * gmean(best, 1))
          + f". Best on weight RMS: ({min(settings, key=lambda k: gmean(k, 0))[0]:g}, "
          f"{min(settings, key=lambda k: gmean(k, 0))[1]:g}).\n")
    return best


def eq8_table(sc: Scene, best) -> None:
    rig, shapes = sc.rig, sc.shapes
    neutral, deltas = shapes.neutral, shapes.deltas
    rng = np.random.default_rng(20261214)  # fidelity.py's mixes: same seed, same rule
    S = shapes.n_shapes
    mix_w = rng.uniform(0, 1, size=(N_MIXES, S)) * (rng.uniform(size=(N_MIXES, S)) < 0.15)
    poses = {f"{S} shapes": np.eye(S), f"{N_MIXES} random mixes": mix_w}
    region = rig.expressive
    print("## 3. Against Eq. 8 where the expression is in the shapes\n")
    print(f"ICT's {S} expression shapes (each alone at weight 1) and benchmarks/fidelity.py's {N_MIXES} random mixes (seed "
          "20261214, each shape on with probability 0.15 at a uniform(0, 1) weight); the markers move with the mesh "
          "(plus Gaussian marker noise where said, one seeded draw). RMS vertex error (mm) over the default rig's "
          f"expressive region ({int(region.sum()):,} vertices, as fidelity.py) of (a) the six-weight rig's Eq. 8 "
          "(`deform`) and (b) `solve_shapes` then `shape_points` (smooth 0: the poses are not a sequence). **This is "
          "the solve's best case**: the truth lies in the span of its shapes. It is the setting of a studio that "
          "has the actor's own blendshape rig; with generic shapes on another face (table 4) it does not hold.\n")
    rows = []
    solvers = [("solve_shapes, default ridge, smooth 0", dict(smooth=0.0))]
    if best[0] != DEFAULT_SOLVE_RIDGE:
        solvers.append((f"solve_shapes, ridge {best[0]:g} (table 2's best ridge, smooth 0)", dict(ridge=best[0], smooth=0.0)))
    for pname, Wt in poses.items():
        truth = neutral + np.einsum("ks,sni->kni", Wt, deltas)
        for noise in (0.0, 0.3):
            P = rig.rest_markers + np.einsum("ks,smi->kmi", Wt, deltas[:, sc.mv])
            P = P + noise * np.random.default_rng(31).standard_normal(P.shape)
            e8 = float(np.sqrt(np.mean(np.sum((deform(rig, P)[:, region] - truth[:, region]) ** 2, axis=2))))
            row = [pname, f"{noise:g}", e8]
            for _, kw in solvers:
                c = solve_shapes(rig, shapes, P, **kw)
                es = float(np.sqrt(np.mean(np.sum((shape_points(shapes, c.weights)[:, region] - truth[:, region]) ** 2, axis=2))))
                row += [es, es / e8]
            rows.append(row)
    head = ["poses", "marker noise mm", "Eq. 8 deform RMS mm"]
    for name, _ in solvers:
        head += [f"{name} RMS mm", "/ Eq. 8"]
    print(markdown_table(head, rows, digits=3))
    print()


def _mixed(W: np.ndarray, names) -> int:
    """(frame, pair) cells of PAIRS where both weights are non-zero."""
    return int(sum(((W[:, names.index(a)] != 0) & (W[:, names.index(b)] != 0)).sum() for a, b in PAIRS))


def exclusive_table(sc: Scene, head, rig, shapes, quick: bool) -> None:
    names = sc.shapes.names
    print("## 5. Exclusive groups: contradicting shapes held apart\n")
    print(f"`exclusive=` with ICT's {len(PAIRS)} antagonistic pairs ({', '.join('/'.join(p) for p in PAIRS)}): in a frame "
          "where the fit makes both of a pair non-zero, the smaller is held at 0 and the chunk solved again, until no "
          "frame mixes a pair. (a) Synthetic: table 1's curves (1,590 frames, defaults ridge 0.001, smooth 1), each pair "
          "made exclusive in the truth (the smaller of the two set to 0), plus marker noise; weight RMS over all shapes "
          "and over the pairs' 12, vertex RMS as table 2. (b) The Jaw take of table 4: frames x pairs mixed, residual, "
          "seconds (best of 2). Mixed: (frame, pair) cells with both weights non-zero.\n")
    gi = [[names.index(a), names.index(b)] for a, b in PAIRS]
    pair_cols = np.concatenate(gi)
    rows = []
    for seed in ((1,) if quick else (1, 2, 3)):
        W = curves(JAW_FRAMES, len(names), seed)
        for a, b in gi:
            a_loses = W[:, a] < W[:, b]
            W[a_loses, a] = 0.0
            W[~a_loses, b] = 0.0
        for noise in NOISES:
            P = markers_of(sc.rig, sc.A, W, noise, seed)
            got = [solve_shapes(sc.rig, sc.shapes, P, exclusive=ex) for ex in (None, PAIRS)]
            err = [(np.sqrt(np.mean((c.weights - W) ** 2)), np.sqrt(np.mean((c.weights[:, pair_cols] - W[:, pair_cols]) ** 2)),
                    sc.vertex_rms(c.weights, W)) for c in got]
            rows.append([f"synthetic, seed {seed}", f"{noise:g}", _mixed(got[0].weights, names), _mixed(got[1].weights, names),
                         err[0][0], err[1][0], err[0][1], err[1][1], err[1][1] / err[0][1], err[0][2], err[1][2],
                         err[1][2] / err[0][2]])
    print(markdown_table(["take", "noise mm", "mixed, plain", "mixed, exclusive", "weight RMS plain", "exclusive",
                          "pairs' weight RMS plain", "exclusive", "ratio", "vertex RMS mm plain", "exclusive", "ratio"],
                         rows, digits=4))
    print()
    t = [timed(lambda ex=ex: solve_shapes(rig, shapes, head, exclusive=ex), repeat=2) for ex in (None, PAIRS)]
    (t0, plain), (t1, excl) = t
    res = [float(np.sqrt(np.mean(c.residual ** 2))) for c in (plain, excl)]
    rows = [["plain", t0, _mixed(plain.weights, names), res[0], "-", "-"],
            ["exclusive", t1, _mixed(excl.weights, names), res[1], excl.solver["exclusive_held"], excl.solver["exclusive_rounds"]]]
    print(markdown_table(["Jaw on ICT, defaults", "seconds", "mixed (frame, pair)", "residual RMS mm",
                          "weights held at 0", "rounds after the first"], rows, digits=4))
    print(f"\nThe exclusive solve's residual is {100 * (res[1] / res[0] - 1):.2f} % above the plain one's, in "
          f"{t1 / t0:.2f}x its time (later rounds start from the last round's active sets).\n")


def jaw_table(sc: Scene, best, quick: bool) -> None:
    from mimika.cli import main as cli  # noqa: PLC0415

    print("## 4. A real take: AnimFace Jaw retargeted onto the ICT face, solved onto ICT's shapes\n")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        neutral, faces, deltas, names, _ = ict_face()  # the files of docs/rig.md's recipe
        trimesh.Trimesh(neutral, faces, process=False).export(d / "ict_face.ply")
        np.savez(d / "ict_face.shapes.npz", neutral=neutral, deltas=deltas, names=np.array(names))
        t0 = time.perf_counter()
        rc = cli(["retarget", str(JAW), "--layout", str(LAYOUT), "--target", str(d / "ict_face.ply"), "--units", "mm",
                  "-o", str(d / "rt"), "--quiet"])
        t_rt = time.perf_counter() - t0
        if rc != 0:
            raise SystemExit(f"mimika retarget failed with status {rc}")
        take = read_take(d / "rt" / "Jaw.c3d")
        rig = Rig.load(d / "rt" / "rig.npz", labels=take.labels)
        T = np.load(d / "rt" / "head_transforms.npy")
        shapes = read_shapes(d / "ict_face.shapes.npz")
    head = take.replace(positions=apply_transforms(take.positions, invert_transforms(T)))  # as cli.common.head_motion
    pos = head.positions[:, rig.order_of(head.labels)]
    F = head.n_frames
    still = np.sqrt(np.mean(np.sum((pos - rig.rest_markers) ** 2, axis=2), axis=1))
    chin = rig.labels.index("Chin")
    drop = -(pos[:, chin, 1] - rig.rest_markers[chin, 1])  # ICT is y-up
    jaw = shapes.names.index("jawOpen")
    print(f"docs/rig.md's recipe writes ict_face.ply and ict_face.shapes.npz to a temporary folder; `mimika retarget "
          f"samples/animface/Jaw.c3d --layout ... --target ict_face.ply --units mm` ({t_rt:.1f} s, in process) gives the "
          f"take on the ICT face, its rig and head transforms; the take in head space (the inverse head transforms "
          f"applied, as `mimika.cli.common.head_motion` does) is solved onto the 53 shapes of the shapes file. {F:,} "
          f"frames, {len(rig.labels)} markers; the chin drops up to {drop.max():.1f} mm. Seconds: best of 3 (2 for "
          "smooth > 0). Residual: per-frame RMS over the markers, then RMS and p95 over the frames (mm). Active: "
          "shapes with |w| > 0.001 per frame, mean (max). r: Pearson correlation of the jawOpen curve with the Chin "
          "marker's drop. **No ground truth**: this says how well ICT's generic shapes explain another actor's "
          "markers, not how right the weights are.\n")
    settings = [("defaults", DEFAULT_SOLVE_RIDGE, DEFAULT_SOLVE_SMOOTH)]
    if not quick:
        settings.append(("frames alone", *BASE))
    if (best[0], best[1]) not in {(r, s) for _, r, s in settings}:
        settings.append(("table 2's best", best[0], best[1]))
    rows = [["neutral (no shapes)", "-", "-", "-", float(np.sqrt(np.mean(still ** 2))), float(np.percentile(still, 95)), "0", "-"]]
    for name, r, s in settings:
        t, c = timed(lambda: solve_shapes(rig, shapes, head, ridge=r, smooth=s), repeat=3 if s == 0 else 2)
        act = (np.abs(c.weights) > 1e-3).sum(axis=1)
        rows.append([name, f"{r:g}", f"{s:g}", t, float(np.sqrt(np.mean(c.residual ** 2))), float(np.percentile(c.residual, 95)),
                     f"{act.mean():.1f} ({act.max()})", f"{np.corrcoef(c.weights[:, jaw], drop)[0, 1]:.3f}"])
    print(markdown_table(["solve", "ridge", "smooth", "seconds", "residual RMS mm", "residual p95 mm", "active shapes", "r(jawOpen, chin drop)"], rows))
    print()
    return head, rig, shapes


HOLD = 20  # frames of neutral hold at the start of table 6's take
OFFSETS = (0.5, 1.0, 2.0)  # mm per coordinate: how far table 6's markers sit from the rig's rest


def calibration_table(sc: Scene, quick: bool) -> None:
    print("## 6. Neutral calibration: markers put on again\n")
    print(f"Table 1's curves (1,590 frames, seed 4) with the first {HOLD} frames neutral (every weight 0), every marker "
          "moved by a constant offset (Gaussian, the given mm per coordinate: the markers sit elsewhere on the face "
          "than the rig's rest markers), plus 0.3 mm marker noise; defaults (ridge 0.001, smooth 1). Solved from the rig's "
          f"rest (no calibration), calibrated on the first frame (`neutral=1`), and on the mean of the {HOLD}-frame hold "
          f"(`neutral=(1, {HOLD})`), against the solve from the true zero (rest + offset, no noise). Weight RMS over all "
          "shapes and frames; vertex RMS as table 2.\n")
    W = curves(JAW_FRAMES, sc.shapes.n_shapes, 4)
    W[:HOLD] = 0.0
    rows = []
    for k, sd in enumerate(OFFSETS[1:2] if quick else OFFSETS):
        offset = sd * np.random.default_rng(50 + k).standard_normal(sc.rig.rest_markers.shape)
        P = markers_of(sc.rig, sc.A, W, 0.3, 60 + k) + offset
        off = float(np.sqrt(np.mean(np.sum(offset ** 2, axis=1))))
        got = [(name, solve_shapes(sc.rig, sc.shapes, P, neutral=n)) for name, n in
               (("rig's rest", None), ("frame 1", 1), (f"frames 1:{HOLD}", (1, HOLD)), ("true zero", sc.rig.rest_markers + offset))]
        ref = sc.vertex_rms(got[-1][1].weights, W)
        for name, c in got:
            v = sc.vertex_rms(c.weights, W)
            rows.append([f"{sd:g}", off, name, float(np.sqrt(np.mean((c.weights - W) ** 2))), v, v / ref])
    print(markdown_table(["offset sd mm", "offset RMS mm", "zero", "weight RMS", "vertex RMS mm", "vertex / true zero"],
                         rows, digits=3))
    print()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1,590 frames only in table 1, one noise level in table 2")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    print("# Shape solve on the ICT face\n")
    print(machine_info() + "\n")
    sc = Scene()
    print(f"ICT face region: {sc.n:,} vertices, {sc.shapes.n_shapes} expression shapes, {len(sc.rig.labels)} AnimFace "
          f"markers (ict41.markers.csv), default build_rig; set up in {time.perf_counter() - t0:.1f} s. Timings on a "
          "shared machine are noisy: compare the ratios measured in the same run. `solve_shapes` solves on one BLAS "
          "thread (threadpoolctl).\n")
    speed_table(sc, args.quick)
    best = sweep_table(sc, args.quick)
    eq8_table(sc, best)
    exclusive_table(sc, *jaw_table(sc, best, args.quick), args.quick)
    calibration_table(sc, args.quick)
    print(f"Whole script: {time.perf_counter() - t0:.0f} s.")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
