"""``mimika info FILE [--json]``: what a marker take or a mesh holds.

For a take (.c3d .csv .trc): labels, frames, rate, duration, first frame, gaps per marker
(missing samples, gap runs, the longest run) and the bounding box of the valid samples. For a
mesh (.obj .ply .stl .glb .gltf .off): vertices, faces, components, boundary loops,
non-manifold edges, the bounding box (mm) and the source units. A readable aligned table by
default; ``--json`` prints one JSON object.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mimika.engine.cleanup import runs
from mimika.engine.meshprep import mesh_summary
from mimika.engine.records import Take
from mimika.io import read_mesh, read_take

__all__ = ["register", "run", "take_summary", "MESH_SUFFIXES"]

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")


def take_summary(take: Take) -> dict:
    """Numbers that describe a take (for ``mimika info``).

    Returns
    -------
    dict
        ``kind`` ("take"), ``source``, ``labels`` (list of m str), ``markers``, ``frames``,
        ``rate`` (Hz), ``duration`` (s), ``first_frame``, ``last_frame``, ``missing_samples``
        (total), ``gaps`` (one dict per marker: ``label``, ``missing``, ``runs``,
        ``longest``, in frames), ``bbox_min``/``bbox_max`` (3 floats mm over every valid
        sample, NaN when none is valid).
    """
    miss = take.missing  # (F, m) bool
    col, start, stop = runs(miss)
    m = take.n_markers
    n_runs = np.bincount(col, minlength=m)
    longest = np.zeros(m, dtype=np.int64)
    np.maximum.at(longest, col, stop - start)
    missing = miss.sum(axis=0)
    valid = take.positions[~miss]  # (k, 3)
    lo = valid.min(axis=0).tolist() if len(valid) else [math.nan] * 3
    hi = valid.max(axis=0).tolist() if len(valid) else [math.nan] * 3
    return {
        "kind": "take",
        "source": take.source,
        "labels": list(take.labels),
        "markers": m,
        "frames": take.n_frames,
        "rate": take.rate,
        "duration": take.duration,
        "first_frame": take.first_frame,
        "last_frame": take.first_frame + take.n_frames - 1,
        "missing_samples": int(missing.sum()),
        "gaps": [
            {"label": lab, "missing": int(missing[j]), "runs": int(n_runs[j]), "longest": int(longest[j])}
            for j, lab in enumerate(take.labels)
        ],
        "bbox_min": lo,
        "bbox_max": hi,
    }


def _mesh_info(path: Path) -> dict:
    mesh = read_mesh(path)
    info = {"kind": "mesh", "source": str(path)}
    info.update(mesh_summary(mesh))
    return info


def _table(rows: list[tuple[str, str]]) -> str:
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in v) + ")"


def format_take(info: dict) -> str:
    """The aligned table ``mimika info`` prints for a take."""
    rows = [
        ("file", str(info["source"])),
        ("markers", str(info["markers"])),
        ("frames", f"{info['frames']} ({info['first_frame']}..{info['last_frame']})"),
        ("rate", f"{info['rate']:g} Hz"),
        ("duration", f"{info['duration']:.3f} s"),
        ("first frame", str(info["first_frame"])),
        ("missing samples", str(info["missing_samples"])),
        ("bbox min (mm)", _vec(info["bbox_min"])),
        ("bbox max (mm)", _vec(info["bbox_max"])),
    ]
    out = [_table(rows), ""]
    gaps = info["gaps"]
    w = max([len("marker")] + [len(g["label"]) for g in gaps])
    out.append(f"{'marker':<{w}}  {'missing':>7}  {'gaps':>5}  {'longest':>7}")
    for g in gaps:
        out.append(f"{g['label']:<{w}}  {g['missing']:>7}  {g['runs']:>5}  {g['longest']:>7}")
    return "\n".join(out)


def format_mesh(info: dict) -> str:
    """The aligned table ``mimika info`` prints for a mesh."""
    rows = [
        ("file", str(info["source"])),
        ("vertices", str(info["vertices"])),
        ("faces", str(info["faces"])),
        ("components", str(info["components"])),
        ("boundary loops", str(info["boundary_loops"])),
        ("non-manifold edges", str(info["non_manifold_edges"])),
        ("watertight", "yes" if info.get("watertight") else "no"),
        ("source units", f"{info['units']} (x{info.get('scale', 1.0):g} to mm)"),
        ("bbox min (mm)", _vec(info["bbox_min"])),
        ("bbox max (mm)", _vec(info["bbox_max"])),
    ]
    return _table(rows)


def _json_safe(obj):
    """NaN is not JSON: write null instead (a take with no valid sample has no bbox)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    return obj


def register(sub) -> None:
    p = sub.add_parser(
        "info",
        help="print what a marker take or a mesh holds",
        description="Print a take's labels, frames, rate, duration, first frame, gaps per marker and "
        "bounding box, or a mesh's vertices, faces, components, boundary loops, non-manifold edges, "
        "bounding box and units. Takes: .c3d .csv .trc; meshes: " + " ".join(MESH_SUFFIXES) + ".",
    )
    p.add_argument("file", help="a marker take or a mesh")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run)


def run(args) -> int:
    path = Path(args.file)
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    if path.suffix.lower() in MESH_SUFFIXES:
        info = _mesh_info(path)
        text = format_mesh(info)
    else:
        info = take_summary(read_take(path))
        text = format_take(info)
    if args.json:
        print(json.dumps(_json_safe(info), allow_nan=False))
    else:
        print(text)
    return 0
