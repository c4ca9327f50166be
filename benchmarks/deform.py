"""Eq. 8 speed: frames per second of mimika's deform against UsdSkel's C++ skinning, a numpy
gather and the memory floor; and rig computation time on real meshes.

Synthetic rigs (random valid six-weight rows, 64 markers, float32) at 10k, 100k and 1M
vertices. Per frame, Eq. 8 ``p = p0 + sum_k w_k (m_k - m_k0)``:

- mimika: ``mimika.engine.deform(rig, positions (F, m, 3), dtype=float32)``: CSR products over
  16-frame and cache-sized row blocks, threads over row blocks for large problems; also timed
  on one thread, and the previous implementation (``previous_deform``);
- UsdSkel: ``UsdSkel.SkinPointsLBS`` with one joint per marker translated by its displacement
  (identity rotation: LBS then equals Eq. 8 because the weights sum to 1), 6 influences per
  point, serial and threaded; each frame starts from a copy of the rest points (in place);
- numpy gather: ``p0 + (w[..., None] * d[infl]).sum(1)`` per frame;
- memory floor: the bytes Eq. 8 must move per frame (influences, weights, rest points in, points
  out: 72 bytes a vertex in float32/int32) over this machine's measured copy bandwidth.

Run: ``python benchmarks/deform.py`` (about 1-2 minutes on 2 cores; ``--quick`` skips the 1M
rig and the rig build timings).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time

import json

import numpy as np
import trimesh
from _common import SAMPLES, best_time, copy_bandwidth, machine_info, markdown_table
from fidelity import MARKERS_CSV, ict_face, read_markers
from pxr import Gf, UsdSkel, Vt
from scipy.interpolate import RBFInterpolator
from scipy.spatial import cKDTree

from mimika.engine import N_INFLUENCES, Rig, deform
from mimika.engine.build import build_rig
from mimika.engine.records import ExampleShapes
from mimika.engine.train import train_rig
from mimika.engine.rigid import umeyama
from mimika.io import read_layout, read_mesh, read_take

M = 64
SIZES = (10_000, 100_000, 1_000_000)
FRAMES = {10_000: 64, 100_000: 64, 1_000_000: 16}  # frames per timed call (fits 2 cores, a few s)


def synthetic_rig(n: int, m: int = M, seed: int = 0) -> Rig:
    """A Rig with n vertices, random distinct influences and positive weights summing to 1."""
    rng = np.random.default_rng(seed)
    infl = np.argsort(rng.random((n, m)), axis=1)[:, :N_INFLUENCES].astype(np.int32)  # (n, 6) distinct
    w = rng.random((n, N_INFLUENCES)) ** 2
    w /= w.sum(axis=1, keepdims=True)
    order = np.argsort(-w, axis=1)
    w = np.take_along_axis(w, order, axis=1)
    infl = np.take_along_axis(infl, order, axis=1)
    w32 = w.astype(np.float32)
    w32[:, 0] += (1.0 - w32.astype(np.float64).sum(axis=1)).astype(np.float32)  # exact-ish float32 sums
    return Rig(
        labels=tuple(f"M{i}" for i in range(m)),
        rest_markers=rng.normal(scale=50.0, size=(m, 3)),
        vertices=rng.normal(scale=50.0, size=(n, 3)),
        faces=np.zeros((0, 3), dtype=np.int64),
        triangles=np.array([[0, 1, 2]], dtype=np.int32),
        owner=np.zeros(n, dtype=np.int32),
        influences=infl,
        weights=w32,
        static=np.zeros(n, dtype=bool),
        provenance={"layout": "synthetic"},
    )


def usd_skinner(rig: Rig, *, serial: bool):
    p0 = Vt.Vec3fArray.FromNumpy(rig.vertices.astype(np.float32))
    idx = Vt.IntArray.FromNumpy(np.ascontiguousarray(rig.influences).ravel())
    wts = Vt.FloatArray.FromNumpy(np.ascontiguousarray(rig.weights).ravel())
    bind = Gf.Matrix4d(1.0)
    eye = np.tile(np.eye(4), (rig.n_markers, 1, 1))

    def skin(positions):  # (F, m, 3) -> list of Vt arrays
        out = []
        for f in range(positions.shape[0]):  # UsdSkel skins one frame per call
            X = eye.copy()
            X[:, 3, :3] = positions[f] - rig.rest_markers  # Gf row-vector convention: translation row
            pts = Vt.Vec3fArray(p0)
            UsdSkel.SkinPointsLBS(bind, Vt.Matrix4dArray.FromNumpy(X), idx, wts, N_INFLUENCES, pts, serial)
            out.append(pts)
        return out

    return skin


def previous_deform(rig: Rig, chunk: int = 256):
    """The previous mimika deform (before the xyz-triple copy and the threads): products over
    blocks of 16 frames and cache-sized row blocks, each result moved into the output by one
    transposing add (a 3-wide inner loop), row blocks sliced on every call, one thread."""
    W = rig.weight_matrix32
    p0 = rig.vertices.astype(np.float32)
    n = rig.n_vertices

    def run(positions):
        d = (positions - rig.rest_markers).astype(np.float32)
        F, m, _ = d.shape
        out = np.empty((F, n, 3), dtype=np.float32)
        c_max = 16
        rows = max(256, 512 * 1024 // (3 * c_max * 4))
        blocks = [(r0, min(r0 + rows, n)) for r0 in range(0, n, rows)]
        Wb = [W[r0:r1] for r0, r1 in blocks]
        for f0 in range(0, F, c_max):
            dc = d[f0 : f0 + c_max]
            c = dc.shape[0]
            D = np.ascontiguousarray(dc.transpose(1, 0, 2)).reshape(m, c * 3)
            o = out[f0 : f0 + c]
            for (r0, r1), Wr in zip(blocks, Wb):
                P = np.asarray(Wr @ D).reshape(r1 - r0, c, 3)
                np.add(P.transpose(1, 0, 2), p0[r0:r1], out=o[:, r0:r1])
        return out

    return run


def one_thread(fn):
    """Run ``fn`` with mimika's deform limited to the calling thread."""
    mod = importlib.import_module("mimika.engine.deform")

    def run():
        saved, mod.THREADS = mod.THREADS, 1
        try:
            return fn()
        finally:
            mod.THREADS = saved

    return run


def gather(rig: Rig):
    w = rig.weights  # (n, 6) float32
    infl = rig.influences
    p0 = rig.vertices.astype(np.float32)
    rest = rig.rest_markers.astype(np.float32)

    def run(positions):
        out = np.empty((positions.shape[0], rig.n_vertices, 3), dtype=np.float32)
        for f in range(positions.shape[0]):
            d = positions[f].astype(np.float32) - rest  # (m, 3)
            out[f] = p0 + (w[..., None] * d[infl]).sum(1)  # (n, 6, 3) gather -> (n, 3)
        return out

    return run


def speed_table(sizes) -> str:
    bw = copy_bandwidth()
    rows = []
    for n in sizes:
        rig = synthetic_rig(n)
        F = FRAMES[n]
        rng = np.random.default_rng(1)
        pos = rig.rest_markers + rng.normal(scale=2.0, size=(F, M, 3))
        ref = deform(rig, pos, dtype=np.float64)
        got = deform(rig, pos, dtype=np.float32)
        usd = np.array(usd_skinner(rig, serial=True)(pos[:1])[0])
        err_usd = float(np.abs(usd - ref[0]).max())
        err_np = float(np.abs(gather(rig)(pos[:1])[0] - ref[0]).max())
        err_mk = float(np.abs(got - ref).max())
        err_mk = max(err_mk, float(np.abs(previous_deform(rig)(pos) - ref).max()))
        budget = 8.0 if n < 1_000_000 else 15.0
        t_mk = best_time(lambda: deform(rig, pos, dtype=np.float32), repeat=5, budget_s=budget) / F
        t_old = best_time(lambda: previous_deform(rig)(pos), repeat=5, budget_s=budget) / F
        t_one = best_time(one_thread(lambda: deform(rig, pos, dtype=np.float32)), repeat=5, budget_s=budget) / F
        t_us = best_time(lambda: usd_skinner(rig, serial=True)(pos), repeat=3, budget_s=budget) / F
        t_up = best_time(lambda: usd_skinner(rig, serial=False)(pos), repeat=3, budget_s=budget) / F
        t_np = best_time(lambda: gather(rig)(pos), repeat=3, budget_s=budget) / F
        t_floor = 72.0 * n / bw
        rows.append([n, F, 1 / t_mk, 1 / t_one, 1 / t_old, t_old / t_mk, 1 / t_us, 1 / t_up, 1 / t_np, 1 / t_floor,
                     t_us / t_mk, t_up / t_mk, t_np / t_mk, t_mk / t_floor, max(err_mk, err_usd, err_np)])
    head = ["vertices", "frames/call", "mimika fps", "mimika 1 thread fps", "previous mimika fps", "speed-up vs previous", "UsdSkel serial fps", "UsdSkel threaded fps", "numpy gather fps",
            "memory floor fps", "speed-up vs UsdSkel serial", "speed-up vs UsdSkel threaded", "speed-up vs gather",
            "mimika time / floor", "max diff vs float64 mm"]
    return (f"Copy bandwidth (np.copyto, read + write): {bw / 1e9:.1f} GB/s; 64 markers, float32.\n\n"
            + markdown_table(head, rows))


def build_times() -> str:
    """build_rig for the scan, ICT and ICT subdivided past 100k vertices; train_rig on the ICT
    cases with their 53 expressions (each expression mesh subdivided the same way)."""
    layout = read_layout(SAMPLES / "animface" / "animface41.layout.toml")
    neutral, faces, deltas, names, _ = ict_face()
    vertex_of = read_markers(MARKERS_CSV)
    markers = {lab: neutral[v] for lab, v in vertex_of.items()}
    rows = []
    ict = trimesh.Trimesh(neutral, faces, process=False)
    posed = [trimesh.Trimesh(neutral + d, faces, process=False) for d in deltas]
    sub = ict
    while len(sub.vertices) < 100_000:
        sub = sub.subdivide()
        posed = [p.subdivide() for p in posed]
    shapes_sub = ExampleShapes(sub.vertices, np.stack([p.vertices for p in posed]) - sub.vertices, tuple(names))
    cases = [("ICT face region", ict, markers, ExampleShapes(neutral, deltas, tuple(names))),
             ("ICT face region, subdivided", sub, markers, shapes_sub)]
    cases.insert(0, (*scanned_head(layout), None))
    for name, mesh, mks, shapes in cases:
        t0 = time.perf_counter()
        rig = build_rig(mesh, mks, layout)
        dt = time.perf_counter() - t0
        tt = "-"
        if shapes is not None:
            t0 = time.perf_counter()
            train_rig(rig, shapes)
            tt = time.perf_counter() - t0
        c = rig.provenance["counts"]
        rows.append([name, len(mesh.vertices), len(mesh.faces), c["markers"], c["expressive"], dt, tt])
    return markdown_table(["mesh", "vertices", "triangles", "markers", "expressive", "build_rig s",
                           "train_rig s (53 shapes)"], rows)


def scanned_head(layout):
    """("scanned head", mesh, markers): the AnimFace neutral (Jaw frame 0) carried onto the scan.

    The same procedure as the ICT placement: a similarity (Umeyama) and a thin-plate warp from
    the layout's fiducial markers to the scan's hand-placed landmarks (landmarks.json), then
    the nearest scan vertex.
    """
    mesh = read_mesh(SAMPLES / "lee-perry-smith-head" / "LeePerrySmith.glb")
    pts = json.loads((SAMPLES / "lee-perry-smith-head" / "landmarks.json").read_text())["points"]
    take = read_take(SAMPLES / "animface" / "Jaw.csv")
    P = take.positions[0]
    pairs = [(lab, name) for lab, name in layout.fiducials.items() if name in pts]
    src = P[[take.index(lab) for lab, _ in pairs]]
    dst = np.array([pts[name] for _, name in pairs], dtype=np.float64)
    T = umeyama(src, dst)
    A = P @ T[:3, :3].T + T[:3, 3]
    warp = RBFInterpolator(A[[take.index(lab) for lab, _ in pairs]], dst, kernel="thin_plate_spline", degree=1)
    v = np.asarray(mesh.vertices)
    _, idx = cKDTree(v).query(warp(A))
    return "scanned head (LeePerrySmith)", mesh, {lab: v[idx[take.index(lab)]] for lab in layout.labels}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    print("## Eq. 8 deformation speed\n")
    print(machine_info() + "\n")
    print(speed_table(SIZES[:2] if args.quick else SIZES))
    print()
    if not args.quick:
        print("### Rig computation time (41 AnimFace markers, defaults)\n")
        print(build_times())
        print()


if __name__ == "__main__":
    main(sys.argv[1:])
