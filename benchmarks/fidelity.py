"""Rig fidelity on the ICT face model: marker-driven deformation against the true expressions.

The 41 AnimFace markers sit at ICT face vertices (samples/ict-facekit/ict41.markers.csv, made by
``python benchmarks/fidelity.py --make-markers``; procedure in docs/benchmarks-rig.md). Every one
of the 53 expression shapes (neutral + delta, cm -> mm) and seeded random mixes of them moves
the marker vertices; each method turns those marker positions into the whole face, compared
with the true expression over the expressive region (the default rig's non-static vertices).

Methods: mimika's rig (defaults), no motion, linear barycentric (``weights="linear"``, same
marker triangles), thin-plate RBF on marker displacements, geodesic-distance RBF. Also per
region, the rig trained on example shapes (``train_rig``; leave-one-out over the 53 expressions
and mixes of held-out ones, never scored on what it saw), where the Bezier correction helps and
hurts one marker edge at a time, and sweeps of build_rig's regularisation and of the training ridge. Run: ``python benchmarks/fidelity.py``
(about 65 s on 2 cores, all poses; ``--quick`` skips the sweeps, about 25 s).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import scipy.sparse as sp
import trimesh
from _common import ROOT, SAMPLES, machine_info, markdown_table
from scipy.interpolate import RBFInterpolator
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from mimika.engine import ExampleShapes, deform, train_rig
from mimika.engine.build import build_rig
from mimika.engine.train import DEFAULT_TRAIN_RIDGE
from mimika.engine.rigid import umeyama
from mimika.engine.marker_mesh import MarkerMesh
from mimika.engine.weights import (
    edge_expressions,
    linear_weights,
    project_barycentric,
    separation_matrix,
    six_weights,
    weight_jumps,
)
from mimika.io import read_layout, read_take

ICT = SAMPLES / "ict-facekit"
MARKERS_CSV = ICT / "ict41.markers.csv"
N_FACE = 9409  # ICT face region: vertices 0..9408
#: AnimFace marker -> ICT Multi-PIE 68 landmark (0-based; 36/39 the subject's right eye).
CORRESPONDENCE = {
    "Reye_Outside": 36, "Reye_Inside": 39, "Leye_Inside": 42, "Leye_Outside": 45,
    "NoseTop": 27, "NoseHead": 30, "NoseHead_R": 31, "NoseHead_L": 35,
    "Mouth_Rend": 48, "Mouth_Lend": 54, "Mouth_Up": 51, "Mouth_Down": 57, "Chin": 8,
    "Reyebrow_Outside": 17, "Reyebrow_M": 19, "Reyebrow_Inside": 21,
    "Leyebrow_Inside": 22, "Leyebrow_M": 24, "Leyebrow_Outside": 26,
}
REGIONS = {  # region -> layout groups; a vertex is in a region when >= 2 of its triangle's markers are
    "lips": ("mouth",), "eyelids": ("eyes",), "cheeks": ("cheeks",), "brows": ("brows", "forehead"),
    "jaw": ("jaw",), "nose": ("nose",),
}
N_MIXES = 40
N_SPLITS = 4  # held-out splits for the trained rig on mixes


def ict_face():
    """(neutral (n, 3) mm, faces (f, 3), deltas (53, n, 3) mm, names, landmarks (68,)) of the face region."""
    with np.load(ICT / "ict_expressions_53.npz", allow_pickle=False) as z:
        neutral = z["neutral"].astype(np.float64)[:N_FACE] * 10.0
        deltas = z["expression_deltas"][:, :N_FACE].astype(np.float64) * 10.0
        quads = z["faces_quad"].astype(np.int64)
        names = [str(s) for s in z["expression_names"]]
        lm = z["landmarks_multipie68"].astype(np.int64)
    tri = quads[quads[:, 3] < 0, :3]
    q = quads[quads[:, 3] >= 0]
    faces = np.concatenate([tri, q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    faces = faces[(faces < N_FACE).all(axis=1)]
    return neutral, faces, deltas, names, lm


def make_markers(neutral, lm, layout) -> dict[str, int]:
    """Place the AnimFace markers on ICT face vertices (see docs/benchmarks-rig.md)."""
    take = read_take(SAMPLES / "animface" / "Jaw.csv")
    P = take.positions[0]  # (41, 3) neutral frame, capture space
    keys = list(CORRESPONDENCE)
    src = P[[take.index(k) for k in keys]]
    dst = neutral[lm[[CORRESPONDENCE[k] for k in keys]]]
    T = umeyama(src, dst)  # similarity AnimFace -> ICT on the landmark markers
    A = P @ T[:3, :3].T + T[:3, 3]
    warp = RBFInterpolator(A[[take.index(k) for k in keys]], dst, kernel="thin_plate_spline", degree=1)
    _, idx = cKDTree(neutral).query(warp(A))
    out = {lab: int(idx[take.index(lab)]) for lab in layout.labels}
    if len(set(out.values())) != len(out):
        raise SystemExit("two markers landed on one vertex; the placement needs another look")
    return out


def write_markers(path, vertex_of: dict[str, int]) -> None:
    text = "label,vertex\n" + "".join(f"{lab},{v}\n" for lab, v in vertex_of.items())
    path.write_text(text)


def read_markers(path) -> dict[str, int]:
    rows = [line.split(",") for line in path.read_text().splitlines()[1:] if line.strip()]
    return {lab: int(v) for lab, v in rows}


def plot_markers(neutral, vertex_of, path) -> None:
    import matplotlib  # noqa: PLC0415  (only for --make-markers)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    idx = np.array(list(vertex_of.values()))
    fig, ax = plt.subplots(1, 2, figsize=(11, 7))
    for a, (i, j), title in zip(ax, [(0, 1), (2, 1)], ["front (X right = subject's left)", "side (Z toward the face)"]):
        a.scatter(neutral[:, i], neutral[:, j], s=0.2, c="0.7")
        a.scatter(neutral[idx, i], neutral[idx, j], s=14, c="r")
        if i == 0:
            for lab, k in vertex_of.items():
                a.annotate(lab, (neutral[k, i], neutral[k, j]), fontsize=6)
        a.set_aspect("equal")
        a.set_title(title)
    fig.suptitle("AnimFace 41 markers on the ICT neutral face (mm)")
    fig.savefig(path, dpi=100)


# ----------------------------------------------------------------------------- peers
def tps_operator(rest, vertices) -> np.ndarray:
    """(n, m) matrix: thin-plate RBF (degree 1) of marker displacements, evaluated at vertices."""
    m = len(rest)
    return RBFInterpolator(rest, np.eye(m), kernel="thin_plate_spline", degree=1)(vertices)


def geodesic_operator(vertices, faces, marker_vertices, rest, *, kernel: str = "linear") -> np.ndarray:
    """(n, m) matrix: RBF in geodesic distance on the mesh graph, with an affine term in space.

    Geodesic distances from each marker vertex by Dijkstra on the mesh edges (edge lengths);
    kernel phi(r) = r (polyharmonic, 'linear') or a Gaussian of width the median nearest-marker
    distance; the system [Phi P; P^T 0] is solved on the marker set.
    """
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    n = len(vertices)
    G = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    D = dijkstra(G, directed=False, indices=marker_vertices).T  # (n, m)
    D = np.where(np.isfinite(D), D, D[np.isfinite(D)].max())
    Dm = D[marker_vertices]  # (m, m)
    Dm = 0.5 * (Dm + Dm.T)
    if kernel == "gaussian":
        s = np.median(np.sort(Dm, axis=1)[:, 1])
        phi = lambda r: np.exp(-((r / (2 * s)) ** 2))  # noqa: E731
    else:
        phi = lambda r: r  # noqa: E731
    m = len(marker_vertices)
    P = np.hstack([np.ones((m, 1)), rest])  # (m, 4)
    A = np.zeros((m + 4, m + 4))
    A[:m, :m] = phi(Dm)
    A[:m, m:] = P
    A[m:, :m] = P.T
    inv = np.linalg.solve(A, np.vstack([np.eye(m), np.zeros((4, m))]))  # (m+4, m)
    return np.hstack([phi(D), np.ones((n, 1)), vertices]) @ inv


# ----------------------------------------------------------------------------- trained rigs
def loo_predictions(rig, shapes: ExampleShapes, mv, *, ridge, nonnegative=False) -> np.ndarray:
    """(53, n, 3): each expression as predicted by the rig trained on the other 52."""
    out = np.empty((shapes.n_shapes,) + shapes.neutral.shape)
    for s in range(shapes.n_shapes):
        tr = train_rig(rig, shapes.subset(np.arange(shapes.n_shapes) != s), ridge=ridge, nonnegative=nonnegative)
        out[s] = deform(tr, tr.rest_markers + shapes.deltas[s][mv])
    return out


def split_mixes(rig, shapes: ExampleShapes, mv, region, others, *, ridge, nonnegative=False, seed=20261215):
    """Train on a random half of the expressions, test on mixes of the other half; N_SPLITS times.

    Returns {method: [RMS mm per split]} for the trained rig and each untrained operator in
    ``others`` (name -> function of marker displacements (k, m, 3) -> (k, n, 3) positions).
    """
    rng = np.random.default_rng(seed)
    S = shapes.n_shapes
    res = {"trained": []} | {k: [] for k in others}
    for _ in range(N_SPLITS):
        perm = rng.permutation(S)
        train, test = np.sort(perm[: S // 2]), np.sort(perm[S // 2 :])
        tr = train_rig(rig, shapes.subset(train), ridge=ridge, nonnegative=nonnegative)
        mw = rng.uniform(0, 1, (N_MIXES, len(test))) * (rng.uniform(size=(N_MIXES, len(test))) < 0.3)
        mix = np.einsum("ke,eni->kni", mw, shapes.deltas[test])
        target = shapes.neutral + mix
        res["trained"].append(stats(errors(np.stack([deform(tr, tr.rest_markers + d) for d in mix[:, mv]]), target, region))[0])
        for k, op in others.items():
            res[k].append(stats(errors(op(mix[:, mv]), target, region))[0])
    return res


def errors(pred, target, region) -> np.ndarray:
    """(k * r,) vertex errors (mm) over the region for a batch of poses."""
    return np.linalg.norm(pred[:, region] - target[:, region], axis=-1).ravel()


def stats(e) -> tuple[float, float, float]:
    return float(np.sqrt((e**2).mean())), float(np.percentile(e, 95)), float(e.max())


def _weight_matrix(influences, weights, m) -> sp.csr_matrix:
    n, k = influences.shape
    return sp.csr_matrix((weights.reshape(-1).astype(np.float64), (np.repeat(np.arange(n), k), influences.reshape(-1))), shape=(n, m))


def edge_attribution(rig, layout, neutral, deltas, mv, region) -> None:
    """Print where METHOD §8's Bezier correction helps and hurts, one marker edge at a time.

    The six weights are linear in the edge coefficients, so the correction is a sum over edges:
    edge e alone uses its coefficients from the rest-shape fit, every other edge the midpoint
    ``(1/2, 1/2, 0, 0)`` (the linear weights). Weights before the smoothing and the band, so that
    this sum is exact; 53 shapes.
    """
    mm = MarkerMesh(rig.rest_markers, rig.triangles)
    owner = rig.owner.astype(np.int64)
    prm = rig.provenance["parameters"]
    proj = project_barycentric(mm, neutral, owner)
    em, ec = edge_expressions(mm, neutral, owner, proj, lam_fit=prm["lam_fit"], lam_affine=prm["lam_affine"],
                              separated=separation_matrix(rig.labels, layout))
    mid = np.where(em >= 0, np.array([0.5, 0.5, 0.0, 0.0]), 0.0)
    m = len(rig.labels)
    disp = deltas[:, mv].transpose(1, 0, 2).reshape(m, -1)  # (m, 3 * shapes)
    target = deltas[:, region].transpose(1, 0, 2).reshape(int(region.sum()), -1)

    def field(coeffs):
        return (_weight_matrix(*six_weights(mm, owner, proj.barycentric, em, coeffs), m) @ disp)[region]

    r_lin = (_weight_matrix(*linear_weights(mm, owner, proj.barycentric), m) @ disp)[region] - target
    e_lin = float(np.sum(r_lin**2))

    def ratio(g) -> float:  # RMS with correction field g over linear's
        return float(np.sqrt(np.sum((r_lin + g) ** 2) / e_lin))

    lin = r_lin + target
    g_all = field(ec) - lin
    change = np.empty(len(em))
    for e in range(len(em)):  # one edge at a time (E ~ 100 edges, each a vectorised Eq. 7)
        c = mid.copy()
        c[e] = ec[e]
        change[e] = ratio(field(c) - lin) - 1.0
    s_best = -float(np.sum(r_lin * g_all)) / float(np.sum(g_all**2))
    helps = change < 0
    four = (em >= 0).sum(axis=1) == 4
    name = lambda i: rig.labels[i] if i >= 0 else "-"  # noqa: E731
    print("### Where the Bézier correction helps and hurts (per marker edge, 53 shapes, weights before smoothing and the band)\n")
    print(f"Six-weight / linear before smoothing: {ratio(g_all):.4f}. Each edge's correction alone (the others linear): "
          f"{int(helps.sum())} of {len(em)} edges help (together {100 * change[helps].sum():+.3f} %), "
          f"{int((~helps).sum())} hurt ({100 * change[~helps].sum():+.3f} %). Four-marker edges: "
          f"{100 * change[four].sum():+.3f} % over {int(four.sum())}; three-marker edges (the face's border, or a side "
          f"dropped by the lips/eyelids rule): {100 * change[~four].sum():+.3f} % over {int((~four).sum())}.\n")
    order = np.argsort(change)
    rows = [[f"{name(em[e, 0])} – {name(em[e, 1])}", f"{name(em[e, 2])}, {name(em[e, 3])}",
             " ".join(f"{x:+.3f}" for x in ec[e] - mid[e]), f"{100 * change[e]:+.3f}"]
            for e in (*order[:5], *order[-5:][::-1])]
    print(markdown_table(["edge (5 that help most, then 5 that hurt most)", "opposite markers", "coefficients − midpoint (A B C D)",
                          "RMS change %"], rows))
    c_keep = np.where(helps[:, None], ec, mid)
    print(f"\nCeilings, chosen on these same shapes (so upper bounds on any rule of that kind): the correction on only "
          f"the edges that help gives {ratio(field(c_keep) - lin):.4f} of linear's RMS; one strength s for the whole "
          f"correction (weights linear + s (six − linear)) is best at s = {s_best:.1f}, {ratio(s_best * g_all):.4f} of "
          f"linear's RMS: the opposite sign of METHOD's (s = 1), so on ICT the rest-shape correction points against how "
          f"the skin moves, and even turned round it gains little.\n")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--make-markers", action="store_true", help="(re)place the markers, write the CSV and a plot")
    ap.add_argument("--quick", action="store_true", help="skip the regularisation and ridge sweeps")
    args = ap.parse_args(argv)
    layout = read_layout(SAMPLES / "animface" / "animface41.layout.toml")
    neutral, faces, deltas, names, lm = ict_face()
    if args.make_markers:
        vertex_of = make_markers(neutral, lm, layout)
        write_markers(MARKERS_CSV, vertex_of)
        plot_markers(neutral, vertex_of, ROOT / "docs" / "img" / "ict41-markers.png")
        print(f"wrote {MARKERS_CSV} and docs/img/ict41-markers.png")
        return
    vertex_of = read_markers(MARKERS_CSV)
    labels = tuple(lab for lab in layout.labels if lab in vertex_of)
    mv = np.array([vertex_of[lab] for lab in labels])
    mesh = trimesh.Trimesh(neutral, faces, process=False)
    markers = {lab: neutral[vertex_of[lab]] for lab in labels}

    t0 = time.perf_counter()
    rig = build_rig(mesh, markers, layout)
    t_rig = time.perf_counter() - t0
    lin = build_rig(mesh, markers, layout, weights="linear")
    region = rig.expressive.copy()  # expressive vertices of the default rig (not the falloff band)
    outside = ~region  # the rest of the face region: band and static vertices
    rng = np.random.default_rng(20261214)
    mix_w = rng.uniform(0, 1, size=(N_MIXES, len(names))) * (rng.uniform(size=(N_MIXES, len(names))) < 0.15)
    poses = {"53 shapes": deltas, f"{N_MIXES} random mixes": np.einsum("ke,eni->kni", mix_w, deltas)}

    print("## Rig fidelity on the ICT face model\n")
    print(machine_info() + "\n")
    c = rig.provenance["counts"]
    print(f"ICT face region: {len(neutral)} vertices, {len(faces)} triangles; 41 AnimFace markers at "
          f"ict41.markers.csv; default rig (lam_fit {rig.provenance['parameters']['lam_fit']}, lam_affine "
          f"{rig.provenance['parameters']['lam_affine']}): {c['triangles']} marker triangles, {c['expressive']} "
          f"expressive vertices (the error region), {c['negative_weights']} negative weights (min "
          f"{c['min_weight']:.3f}); built in {t_rig:.2f} s. Mixes: {N_MIXES}, each expression on with "
          f"probability 0.15 at a uniform(0, 1) weight, seed 20261214.\n")
    rest = rig.rest_markers
    ops = {
        "mimika six-weight (defaults)": lambda disp: np.stack([deform(rig, rest + d) for d in disp]),
        "linear barycentric": lambda disp: np.stack([deform(lin, rest + d) for d in disp]),
        "no motion": lambda disp: np.broadcast_to(neutral, (len(disp),) + neutral.shape),
    }
    W_tps = tps_operator(rest, neutral)
    W_geo = geodesic_operator(neutral, faces, mv, rest, kernel="linear")
    ops["thin-plate RBF"] = lambda disp: neutral + np.einsum("nm,kmi->kni", W_tps, disp)
    ops["geodesic RBF (phi = r)"] = lambda disp: neutral + np.einsum("nm,kmi->kni", W_geo, disp)

    results = {}
    for pname, d in poses.items():
        disp = d[:, mv]  # (k, m, 3) marker displacements
        for oname, op in ops.items():  # one batch of poses per method
            results[pname, oname] = op(disp)
    st = {(p, o): stats(errors(results[p, o], neutral + d, region)) for p, d in poses.items() for o in ops}
    peers = ["linear barycentric", "thin-plate RBF", "geodesic RBF (phi = r)"]
    rows = []
    for oname in ops:
        row = [oname]
        for pname in poses:
            r = st[pname, oname]
            row += [r[0], r[1]] + [r[0] / st[pname, p][0] for p in peers]
        rows.append(row)
    header = ["method"]
    for pname in poses:
        header += [f"{pname}: RMS mm", "p95 mm", "/ linear", "/ thin-plate", "/ geodesic"]
    print("### All expressive vertices (ratios: RMS over each peer's RMS, same run)\n")
    print(markdown_table(header, rows))
    jr, jl = (weight_jumps(r.weight_matrix, faces, rig.owner) for r in (rig, lin))
    print(f"\nSeam metric (largest weight jump across marker-triangle edges, max / p99): six-weight "
          f"{jr['across_max']:.3f} / {jr['across_p99']:.3f}, linear {jl['across_max']:.3f} / {jl['across_p99']:.3f}; "
          f"inside triangles: six-weight {jr['inside_max']:.3f}, linear {jl['inside_max']:.3f}. Clamped vertices "
          f"(projection outside the owner triangle): {c['clamped']}.\n")
    # affine marker motion (METHOD §8 property 5): every vertex's true position is the same affine map
    ang = np.radians(4.0)
    G = 1.03 * np.array([[1, 0, 0], [0, np.cos(ang), -np.sin(ang)], [0, np.sin(ang), np.cos(ang)]])
    ctr = rest.mean(axis=0)
    aff = (neutral - ctr) @ G.T + ctr - neutral  # (n, 3) true displacement
    rows = []
    for oname, op in ops.items():
        e = errors(op(aff[mv][None]), neutral + aff[None], region)
        rows.append([oname, *stats(e)])
    print("### Affine marker motion (3 % scale and a 4 degree rotation about X, about the markers' centroid)\n")
    print(markdown_table(["method", "RMS mm", "p95 mm", "max mm"], rows))
    print()

    # per region, by the owning triangle's marker groups
    tri_groups = []
    for t in rig.triangles:
        g = [set(layout.group_of(rig.labels[k])) for k in t]
        tri_groups.append(g)
    reg_mask = {}
    for rname, groups in REGIONS.items():
        tri_in = np.array([sum(bool(gs & set(groups)) for gs in g) >= 2 for g in tri_groups])
        reg_mask[rname] = region & (rig.owner >= 0) & tri_in[np.maximum(rig.owner, 0)]
    print("\n### Per region (53 shapes and mixes pooled; RMS mm / p95 mm)\n")
    rows = []
    for oname in ops:
        row = [oname]
        for rname, msk in reg_mask.items():
            e = np.concatenate([errors(results[p, oname], neutral + d, msk) for p, d in poses.items()])
            rm, p95, _ = stats(e)
            row.append(f"{rm:.2f} / {p95:.2f}")
        rows.append(row)
    ratio = ["six-weight / linear"]
    for rname, msk in reg_mask.items():
        e6, el = (np.concatenate([errors(results[p, o], neutral + d, msk) for p, d in poses.items()])
                  for o in ("mimika six-weight (defaults)", "linear barycentric"))
        ratio.append(f"{stats(e6)[0] / stats(el)[0]:.3f}")
    rows.append(ratio)
    print(markdown_table(["method"] + [f"{r} ({int(m.sum())} v)" for r, m in reg_mask.items()], rows))

    # worst expressions for the default rig
    e_rig = np.array([stats(errors(results["53 shapes", "mimika six-weight (defaults)"][i : i + 1], neutral + deltas[i : i + 1], region))[0] for i in range(len(names))])
    e_lin = np.array([stats(errors(results["53 shapes", "linear barycentric"][i : i + 1], neutral + deltas[i : i + 1], region))[0] for i in range(len(names))])
    e_tps = np.array([stats(errors(results["53 shapes", "thin-plate RBF"][i : i + 1], neutral + deltas[i : i + 1], region))[0] for i in range(len(names))])
    order = np.argsort(-e_rig)[:12]
    print("\n### The 12 expressions with the largest error of the default rig (RMS mm)\n")
    print(markdown_table(["expression", "six-weight", "linear", "thin-plate RBF", "six / linear"],
                         [[names[i], e_rig[i], e_lin[i], e_tps[i], e_rig[i] / e_lin[i]] for i in order]))
    better = int((e_rig < e_lin).sum())
    print(f"\nSix-weight better than linear on {better} of {len(names)} shapes.\n")
    edge_attribution(rig, layout, neutral, deltas, mv, region)

    # continuity steps beyond METHOD (docs/rig.md): smoothing and the falloff band
    print("### Falloff band and weight smoothing (RMS mm over the expressive region and over the rest of the face region; seam as above)\n")
    rows = []
    for fo, sm in ((0.0, 0), (0.0, 2), (0.0, 5), (0.0, 10), (0.0, 20), (None, 0), (None, 5)):
        r = build_rig(mesh, markers, layout, falloff=fo, smooth_iterations=sm)
        pred = np.stack([deform(r, rest + x) for x in deltas[:, mv]])
        e_in = stats(errors(pred, neutral + deltas, region))[0]
        e_out = stats(errors(pred, neutral + deltas, outside))[0]
        j = weight_jumps(r.weight_matrix, faces, r.owner)
        rows.append([f"{r.provenance['parameters']['falloff']:.1f}", sm, int(r.band.sum()), e_in, e_out,
                     j["across_max"], j["across_p99"], j["inside_max"], j["inside_p99"]])
    print(markdown_table(["falloff mm", "smooth", "band", "RMS mm", "outside RMS mm", "seam max", "seam p99", "inside max", "inside p99"], rows))
    print()


    # trained on example shapes (mimika.engine.train_rig), always cross-validated
    shapes = ExampleShapes(neutral, deltas, tuple(names))
    print("### Trained on example shapes (`train_rig`, beyond the paper): cross-validated\n")
    print("The trained rig never sees the expression it is scored on. **Leave-one-out**: each of the 53 "
          "expressions is predicted by the default rig trained on the other 52. **Held-out mixes**: "
          f"{N_SPLITS} seeded splits; train on 26 expressions, score {N_MIXES} random mixes (each of the other 27 "
          "on with probability 0.3 at a uniform(0, 1) weight). Untrained methods are scored on the same poses. "
          f"Ridge {DEFAULT_TRAIN_RIDGE} (the default) unless the sweep says otherwise.\n")
    t0 = time.perf_counter()
    NN = "mimika six-weight, trained, non-negative"
    loo = {"mimika six-weight, trained": loo_predictions(rig, shapes, mv, ridge=DEFAULT_TRAIN_RIDGE),
           NN: loo_predictions(rig, shapes, mv, ridge=DEFAULT_TRAIN_RIDGE, nonnegative=True),
           "linear barycentric, trained": loo_predictions(lin, shapes, mv, ridge=DEFAULT_TRAIN_RIDGE)}
    t_loo = (time.perf_counter() - t0) / (3 * len(names))
    untrained = {k: ops[k] for k in ("mimika six-weight (defaults)", "linear barycentric", "thin-plate RBF")}
    held = {k: split_mixes(r, shapes, mv, region, untrained if k == "mimika six-weight, trained" else {},
                           ridge=DEFAULT_TRAIN_RIDGE, nonnegative=k == NN)
            for k, r in (("mimika six-weight, trained", rig), (NN, rig), ("linear barycentric, trained", lin))}
    held_rms = {k: float(np.sqrt(np.mean(np.square(v["trained"])))) for k, v in held.items()}
    held_rms |= {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in held["mimika six-weight, trained"].items() if k != "trained"}
    loo_rms = {k: stats(errors(p, neutral + deltas, region)) for k, p in loo.items()}
    loo_rms |= {k: st["53 shapes", k] for k in untrained}
    lin_l, lin_h = loo_rms["linear barycentric"][0], held_rms["linear barycentric"]
    rows = [[k, loo_rms[k][0], loo_rms[k][1], loo_rms[k][0] / lin_l, held_rms[k], held_rms[k] / lin_h]
            for k in ("mimika six-weight, trained", NN, "linear barycentric, trained", *untrained)]
    print(markdown_table(["method", "leave-one-out RMS mm", "p95 mm", "/ linear", "held-out mixes RMS mm", "/ linear"], rows))
    per_split = np.array(held["mimika six-weight, trained"]["trained"]) / np.array(held["mimika six-weight, trained"]["linear barycentric"])
    print(f"\nHeld-out mixes, trained six-weight / linear per split: {', '.join(f'{x:.3f}' for x in per_split)}. "
          f"One training and its Eq. 8 evaluation take {t_loo:.2f} s here (9,409 vertices, 52 shapes).\n")
    rows = []
    for rname, msk in reg_mask.items():
        et = errors(loo["mimika six-weight, trained"], neutral + deltas, msk)
        el = errors(results["53 shapes", "linear barycentric"], neutral + deltas, msk)
        rows.append([rname, int(msk.sum()), stats(el)[0], stats(et)[0], stats(et)[0] / stats(el)[0]])
    print("Per region, leave-one-out over the 53 shapes (RMS mm):\n")
    print(markdown_table(["region", "vertices", "linear", "six-weight trained", "/ linear"], rows))
    print()
    if not args.quick:
        print("Ridge sweep for the trained six-weight rig (ratios to untrained linear in the same poses):\n")
        rows = []
        for ridge in (1e-4, 0.01, 0.03, 0.1, 0.3, 1.0):
            lo = stats(errors(loo_predictions(rig, shapes, mv, ridge=ridge), neutral + deltas, region))[0]
            h = split_mixes(rig, shapes, mv, region, {"linear barycentric": ops["linear barycentric"]}, ridge=ridge)
            hr = float(np.sqrt(np.mean(np.square(h["trained"])))) / float(np.sqrt(np.mean(np.square(h["linear barycentric"]))))
            rows.append([ridge, lo, lo / lin_l, hr])
        print(markdown_table(["ridge", "leave-one-out RMS mm", "/ linear", "held-out mixes / linear"], rows, digits=4))
        print()
    if args.quick:
        return
    print("### Regularisation sweep (log grid; RMS mm over the default rig's expressive region; seam = weight jump across marker-triangle edges)\n")
    rows = []
    base_sw = {p: stats(errors(results[p, "linear barycentric"], neutral + d, region))[0] for p, d in poses.items()}
    for lf in (0.1, 1.0, 10.0):
        for la in (0.1, 0.3, 1.0, 3.0, 10.0):
            t0 = time.perf_counter()
            r = build_rig(mesh, markers, layout, lam_fit=lf, lam_affine=la)
            dt = time.perf_counter() - t0
            row = [lf, la]
            for p, d in poses.items():
                rm = stats(errors(np.stack([deform(r, rest + x) for x in d[:, mv]]), neutral + d, region))[0]
                row += [rm, rm / base_sw[p]]
            j = weight_jumps(r.weight_matrix, faces, r.owner)
            cc = r.provenance["counts"]
            rows.append(row + [cc["min_weight"], j["across_max"], j["across_p99"], dt])
    rows.append(["linear", "linear", base_sw["53 shapes"], 1.0, base_sw[f"{N_MIXES} random mixes"], 1.0, 0.0,
                 jl["across_max"], jl["across_p99"], "-"])
    print(markdown_table(["lam_fit", "lam_affine", "53 shapes RMS mm", "/ linear", f"{N_MIXES} mixes RMS mm", "/ linear",
                          "min weight", "seam max", "seam p99", "build s"], rows, digits=4))
    print()

if __name__ == "__main__":
    main(sys.argv[1:])
