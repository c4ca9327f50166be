"""Fiducial accuracy (METHOD.md §3): the detector against hand-placed and template landmarks.

- Scanned head (Lee Perry-Smith, read_mesh, mm) against samples/lee-perry-smith-head/landmarks.json
  (placed by hand, independently of the detector; see LANDMARKS.md).
- ICT neutral (face, head and neck, mm) against its Multi-PIE landmark vertices (11 shared
  names; pogonion excluded: Multi-PIE 8 is the lowest chin point, not the most anterior one;
  alare excluded from the mean: Multi-PIE 31/35 are the nostrils' lower corners, while the
  detector finds the most lateral wing points -- their distance and the al-al width are printed).
  The ICT neutral is also the template, so the template is perturbed before detection: a
  non-uniform scale (x 1.08, y 0.94, z 1.03), a 6 degree rotation about Y and a smooth bump
  (up to 3 mm) -- and the curvature-found points are reported on their own.
- Peer, measured in the same run: the template alone (similarity ICP, no curvature, no
  thin-plate map) -- what a purely template-based placement gives.

Run: ``python benchmarks/fiducials.py``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from mimika.engine.fiducials import FiducialTemplate, detect_fiducials
from mimika.io.fiducials import ICT_MULTIPIE, ict_mesh, load_fiducial_template
from mimika.io.mesh import read_mesh

ROOT = Path(__file__).resolve().parent.parent


def perturbed(t: FiducialTemplate) -> FiducialTemplate:
    """The template after a smooth non-rigid change (so ICT is not detected with itself)."""
    a = np.radians(6.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    S = np.diag([1.08, 0.94, 1.03])
    def warp(p):
        q = p @ (R @ S).T + np.array([2.0, -3.0, 1.0])
        return q + 3.0 * np.exp(-((q[:, [1]] - 0.0) ** 2) / 800.0) * np.array([0.0, 0.0, 1.0])
    return FiducialTemplate(warp(t.vertices), t.faces, t.names, warp(t.points), name="ICT perturbed")




def errors(found, truth: dict) -> dict:
    return {n: float(np.linalg.norm(found[n] - np.asarray(truth[n]))) for n in truth if n in found}


def table(title: str, cols: dict[str, dict]) -> None:
    names = [n for n in next(iter(cols.values()))]
    print(f"\n{title}")
    head = "".join(f"{c:>16s}" for c in cols)
    print(f"{'fiducial':18s}{head}")
    for n in names:
        print(f"{n:18s}" + "".join(f"{(cols[c].get(n, float('nan'))):16.2f}" for c in cols))
    for stat, fn in (("mean", np.mean), ("max", np.max)):
        print(f"{stat:18s}" + "".join(f"{fn(list(cols[c].values())):16.2f}" for c in cols))


def main() -> None:
    template = load_fiducial_template()
    head = read_mesh(ROOT / "samples/lee-perry-smith-head/LeePerrySmith.glb")
    truth = json.loads((ROOT / "samples/lee-perry-smith-head/landmarks.json").read_text())["points"]
    t0 = time.perf_counter()
    det = detect_fiducials(head, template)
    t1 = time.perf_counter()
    e_det = errors(det.fiducials.as_dict(), truth)
    # peer: the ICP-aligned template points alone, snapped
    Tpts = det_template_points(head.vertices, head.faces, template, det)
    e_tpl = errors(Tpts, truth)
    table(f"Scanned head vs hand-placed landmarks (mm); detection {t1 - t0:.2f} s, ICP rms {det.icp_rms:.2f} mm",
          {"detector": e_det, "template only": e_tpl, "ratio det/tpl": {n: e_det[n] / max(e_tpl[n], 1e-9) for n in e_det}})
    print("flags:", [f.message for f in det.flags] or "none")

    v, f = ict_mesh()
    lm = np.load(ROOT / "samples/ict-facekit/ict_expressions_53.npz", allow_pickle=False)["landmarks_multipie68"]
    # alare excluded like pogonion: Multi-PIE 31/35 are the nostrils' lower corners (alar base),
    # while the detector finds the anthropometric alare (most lateral wing point); shown apart
    ict_truth = {n: v[lm[i]] for n, i in ICT_MULTIPIE.items() if not n.startswith("alare")}
    ict_base = {n: v[lm[i]] for n, i in ICT_MULTIPIE.items() if n.startswith("alare")}
    pt = perturbed(template)
    t0 = time.perf_counter()
    det2 = detect_fiducials((v, f), pt)
    t1 = time.perf_counter()
    e2 = errors(det2.fiducials.as_dict(), ict_truth)
    cur = {n: e for n, e, m in zip(det2.fiducials.names, [e2.get(n, np.nan) for n in det2.fiducials.names], det2.methods) if m == "curvature" and n in e2}
    e_tpl2 = errors(det_template_points(v, f, pt, det2), ict_truth)
    table(f"ICT neutral vs Multi-PIE vertices, perturbed template (mm); detection {t1 - t0:.2f} s",
          {"detector": e2, "template only": e_tpl2, "ratio det/tpl": {n: e2[n] / max(e_tpl2[n], 1e-9) for n in e2}})
    eb = errors(det2.fiducials.as_dict(), ict_base)
    al = det2.fiducials.as_dict()
    print(f"(alare vs Multi-PIE 31/35, a different point: L {eb['alare_L']:.2f}, R {eb['alare_R']:.2f} mm; "
          f"al-al width {np.linalg.norm(al['alare_L'] - al['alare_R']):.1f} mm, 31-35 {np.linalg.norm(ict_base['alare_L'] - ict_base['alare_R']):.1f} mm; "
          f"adult al-al roughly 30-40 mm, Farkas norms)")
    print(f"curvature-found points only: mean {np.mean(list(cur.values())):.2f} mm, max {np.max(list(cur.values())):.2f} mm over {len(cur)} points")
    print("flags:", [f.message for f in det2.flags] or "none")


def det_template_points(v, f, template, det) -> dict:
    """The peer: the template's fiducials after similarity ICP onto the scan (from the detector's nose tip)."""
    from mimika.engine.fiducials import _icp  # noqa: PLC0415 (benchmark-only access to the ICP step)
    from mimika.engine.surface import closest_points  # noqa: PLC0415

    tip = det.fiducials["pronasale"]
    t_tip = template.point("pronasale")
    T0 = np.eye(4)
    T0[:3, :3] *= det.scale
    T0[:3, 3] = tip - det.scale * t_tip
    near = np.flatnonzero(np.linalg.norm(template.vertices - t_tip, axis=1) < 75.0)
    T, _ = _icp(template.vertices[near[:: max(1, len(near) // 4000)]], np.asarray(v, dtype=float), T0)
    p = template.points @ T[:3, :3].T + T[:3, 3]
    p, *_ = closest_points(v, f, p)
    return dict(zip(template.names, p))


if __name__ == "__main__":
    main()
