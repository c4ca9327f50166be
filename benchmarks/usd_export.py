"""USD export speed and size for the 1,590-frame AnimFace Jaw take on the scanned head, and
UsdSkel's skinning of the written file against mimika's Eq. 8.

Scene: ``read_mesh`` of LeePerrySmith.glb (8,844 vertices), the Jaw take stabilised and put on
the scan by a similarity fit of its fiducial markers onto the scan's landmarks, ``build_rig``
(the test scene of tests/io/usd_scene.py), head motion on the root joint.

Tables:

1. export: :func:`mimika.io.usd.write_skel` to .usda / .usdc / .usdz (skeleton) and a .usdc point
   cache, seconds (best of 3) and size; peer in the same run: ``np.save`` of the same point cache
   as (F, n, 3) float32 (the raw bytes floor).
2. skinning 1,590 frames from the file: ``UsdSkel.SkinPointsLBS`` (C++, threaded, with the
   skinning transforms of every frame already computed) and the whole UsdSkel path
   (``UsdSkel.Cache`` + ``ComputeSkinningTransforms`` + ``ComputeSkinnedPoints`` per frame)
   against ``mimika.engine.deform`` + ``apply_transforms`` (float32 and float64) on all frames.

Run: ``python benchmarks/usd_export.py`` (about a minute on 2 cores).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import best_time, machine_info, markdown_table
from pxr import Usd, UsdGeom, UsdSkel, Vt

from mimika.engine.deform import apply_transforms, deform
from mimika.io.usd import read_skel, skinned_points, write_skel

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "io"))
from usd_scene import built_rig, head_mesh, placed_take  # noqa: E402  the test scene, not re-written here


def lbs_peer(path: Path):
    """SkinPointsLBS over every frame of the file, transforms computed beforehand."""
    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/Face")), Usd.PrimDefaultPredicate)
    skq = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Face/Skeleton")))
    prim = stage.GetPrimAtPath("/Face/Head")
    c = read_skel(path)
    xforms = [skq.ComputeSkinningTransforms(Usd.TimeCode(float(t))) for t in c.time_codes]
    rest = UsdGeom.Mesh(prim).GetPointsAttr().Get()
    idx = Vt.IntArray.FromNumpy(c.joint_indices.reshape(-1))
    wts = Vt.FloatArray.FromNumpy(c.joint_weights.reshape(-1))
    k = c.joint_indices.shape[1]
    from pxr import Gf

    geom = Gf.Matrix4d(1.0)

    def run():
        out = None
        for xf in xforms:  # one C++ call per frame
            out = Vt.Vec3fArray(rest)
            UsdSkel.SkinPointsLBS(geom, xf, idx, wts, k, out, False)
        return out

    return run


def main() -> int:
    print("# USD export: AnimFace Jaw (1,590 frames, 60 Hz) on the scanned head\n")
    print(machine_info() + "\n")
    t0 = time.perf_counter()
    mot = placed_take("Jaw")
    rig = built_rig("Jaw")
    mesh = head_mesh()
    F = mot.positions.shape[0]
    print(f"scene: {rig.n_vertices} vertices, {rig.n_markers} markers, {F} frames, "
          f"{int((rig.weights < 0).sum())} negative weights ({time.perf_counter() - t0:.1f} s to set up)\n")
    pos, H = mot.positions, mot.head_transforms
    rows = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for name, kw in [("skel .usda", {"sfx": ".usda"}), ("skel .usdc", {"sfx": ".usdc"}),
                         ("skel .usdz (texture inside)", {"sfx": ".usdz"}), ("point cache .usdc", {"sfx": ".usdc", "point_cache": True})]:
            sfx = kw.pop("sfx")
            path = d / f"jaw_{len(rows)}{sfx}"
            t = best_time(lambda: write_skel(path, rig, mot, head_transforms=H, mesh=mesh, **kw), repeat=3, budget_s=30)
            rows.append([name, t, path.stat().st_size / 1e6, F / t])
        cache = apply_transforms(deform(rig, pos, dtype=np.float32), H.astype(np.float32))
        npy = d / "cache.npy"
        t = best_time(lambda: np.save(npy, cache), repeat=3)
        rows.append(["peer: np.save (F, n, 3) float32", t, npy.stat().st_size / 1e6, F / t])
        base = rows[1][1]
        print("## Export (write_skel, with UVs and texture)\n")
        print(markdown_table(["file", "seconds", "MB", "frames/s", "time / skel .usdc"],
                             [r + [r[1] / base] for r in rows]))

        skel = d / "jaw_1.usdc"
        t_cache = best_time(lambda: skinned_points(skel), repeat=2, budget_s=30)
        t_lbs = best_time(lbs_peer(skel), repeat=3, budget_s=30)
        t32 = best_time(lambda: apply_transforms(deform(rig, pos, dtype=np.float32), H.astype(np.float32)), repeat=3)
        t64 = best_time(lambda: apply_transforms(deform(rig, pos), H), repeat=3)
        _, P = skinned_points(skel)
        err = np.abs(P - apply_transforms(deform(rig, pos), H)).max()
        srows = [
            ["mimika deform + apply_transforms, float32", t32],
            ["mimika deform + apply_transforms, float64", t64],
            ["UsdSkel.SkinPointsLBS (transforms precomputed)", t_lbs],
            ["UsdSkel.Cache + ComputeSkinnedPoints (whole path)", t_cache],
        ]
        print(f"\n## Skinning all {F} frames of the .usdc (UsdSkel vs mimika: max |diff| {err:.2g} mm)\n")
        print(markdown_table(["method", "seconds", "frames/s", "time / mimika float32"],
                             [r + [F / r[1], r[1] / t32] for r in srows]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
