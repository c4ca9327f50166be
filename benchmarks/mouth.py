"""Where the rig folds: faces turned over at the mouth, per take and target, six-weight and peers.

A face is *turned over* in a frame when its normal points against its rest normal (in head
space, so head motion does not count). Every AnimFace take is retargeted onto both bundled
heads: the scanned head, and the ICT head with ``preprocess=True``. Both have closed mouths
whose lips are joined by faces along the seam, and the scan has closed eyes. The same retarget
builds three rigs: mimika's defaults, linear barycentric weights on the same triangles
(``weights="linear"``), and METHOD's hard border (no falloff band, no smoothing). The table
gives, over all frames, the rest area of the turned faces (median, 95th percentile and max, mm²)
and where they lie: the share of turned face-frames on faces owned by a marker triangle with a
mouth marker, with an eye marker, by other triangles, and outside the marker mesh (the falloff
band and static vertices). docs/rig.md ("Known limits: the mouth and closed eyes") reads it.
Run: ``python benchmarks/mouth.py`` (about 45 s).
"""

from __future__ import annotations

import numpy as np
from _common import SAMPLES, machine_info, markdown_table

from mimika.engine import fill_gaps, retarget, turned_faces
from mimika.io import load_fiducial_template, read_layout, read_mesh, read_take

TAKES = ("Cheeks", "Eyebrows", "Jaw", "Nose")
TARGETS = {
    "scanned head": (SAMPLES / "lee-perry-smith-head" / "LeePerrySmith.glb", False),
    "ICT head": (SAMPLES / "ict-facekit" / "obj" / "generic_neutral_mesh.obj", True),
}
RIGS = {
    "mimika (defaults)": {},
    "linear barycentric": {"weights": "linear"},
    "hard border (METHOD)": {"falloff": 0.0, "smooth_iterations": 0},
}


def where(rig, per_face, layout) -> str:
    """How the turned face-frames split: faces owned by a triangle with a mouth marker, with an eye
    marker, other triangles, and faces outside the marker mesh (falloff band, static)."""
    owner = rig.owner[rig.faces]  # (faces, 3)
    inside = (owner >= 0).any(axis=1)
    first = np.where(owner >= 0, owner, owner.max(axis=1, keepdims=True)).min(axis=1)  # an owning triangle
    shares = {}
    claimed = ~inside
    for group in ("mouth", "eyes"):
        marks = [rig.index(lab) for lab in layout.groups.get(group, ()) if lab in rig.labels]
        tri = np.isin(rig.triangles, marks).any(axis=1)
        hit = inside & ~claimed & tri[np.maximum(first, 0)]
        shares[group] = per_face[hit].sum()
        claimed |= hit
    shares["other"] = per_face[~claimed].sum()
    shares["outside"] = per_face[~inside].sum()
    total = max(int(per_face.sum()), 1)
    return ", ".join(f"{name} {value / total:.0%}" for name, value in shares.items())


def main() -> None:
    layout = read_layout(SAMPLES / "animface" / "animface41.layout.toml")
    template = load_fiducial_template()
    print("## Faces turned over at the mouth\n")
    print(machine_info() + "\n")
    rows = []
    for tname, (path, pre) in TARGETS.items():
        mesh = read_mesh(path, preprocess=pre)
        for take_name in TAKES:
            take = fill_gaps(read_take(SAMPLES / "animface" / f"{take_name}.c3d"), layout, max_gap=0.25)
            for rname, params in RIGS.items():
                res = retarget(take, layout, mesh, template=template, rig_params=params)
                folds = turned_faces(res.rig, res.take.select(res.rig.labels))
                per_frame, per_face = folds.area, folds.frames
                k = int(np.argmax(per_frame))
                rows.append([tname, take_name, rname, f"{int((per_frame > 0).sum())}/{len(per_frame)}",
                             np.median(per_frame), np.percentile(per_frame, 95), per_frame[k],
                             take.first_frame + k, where(res.rig, per_face, layout)])
    print("Rest area of the faces turned over in a frame, mm² (the expressive area is about 51,000 mm² on the "
          "scanned head and 62,000 on the ICT head).\n")
    print(markdown_table(["target", "take", "rig", "frames with any", "median", "p95", "max", "at frame", "where"], rows, digits=3))


if __name__ == "__main__":
    main()
