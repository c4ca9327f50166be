"""``mimika info FILE [--json]``: what a marker take, a mesh, a rig, an example-shapes file or a USD export holds.

For a take (.c3d .csv .trc): labels, frames, rate, duration, first frame, gaps per marker
(missing samples, gap runs, the longest run) and the bounding box of the valid samples (a Motive
export also what it says of itself and what the reader left out). For a
mesh (.obj .ply .stl .glb .gltf .off): vertices, faces, components, boundary loops,
non-manifold edges, the bounding box (mm) and the source units. For a rig (.npz from ``mimika
rig``/``retarget``): its format, markers, mesh size and hash, expressive/band/static vertices,
marker triangles, negative weights, build parameters, training and mimika version. For example
shapes (.npz for ``--train-shapes``): vertices, shapes and their names. For a USD file that
``mimika export-usd`` or a job wrote (.usd .usda .usdc .usdz): UsdSkel or point cache, up axis,
units, rate, frame range, points, faces, joints, influences, negative weights, the head motion on
the root joint, markers, camera, texture (and whether it resolves) and what USD's validators
report. For shape curves (.csv from ``mimika solve``): frames, rate, shapes, the marker residual
and the largest weights. A readable aligned table by default; ``--json`` prints one JSON object.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np

from mimika.engine.cleanup import runs
from mimika.engine.meshprep import mesh_summary
from mimika.engine.neck import neck_summary
from mimika.engine._checks import short_repr
from mimika.engine.records import Take
from mimika.engine.rig import Rig
from mimika.engine.solve import calibration_text, parameters_text
from mimika.engine.spikes import Spike, find_spikes
from mimika.engine.swaps import Swap, describe_swaps, find_swaps
from mimika.engine.train import training_summary
from mimika.engine.weights import negative_weight_counts
from mimika.errors import RigError, TakeFormatError
from mimika.io import read_mesh, read_shapes, read_take
from mimika.io.motive import describe_motive_csv
from mimika.io.takes import sniff_take
from mimika.io.curves import is_curves_csv, read_curves
from mimika.io.takes import TAKE_SUFFIXES
from mimika.io.usd import SUFFIXES as USD_SUFFIXES
from mimika.io.usd import usd_summary

__all__ = ["register", "run", "take_summary", "rig_summary", "shapes_summary", "curves_summary", "format_usd", "format_rig", "format_shapes", "format_curves", "format_take", "format_mesh", "MESH_SUFFIXES"]

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")


def take_summary(take: Take) -> dict:
    """Numbers that describe a take (for ``mimika info``).

    Returns
    -------
    dict
        ``kind`` ("take"), ``source``, ``labels`` (list of m str), ``markers``, ``frames``,
        ``rate`` (Hz), ``duration`` (s), ``first_frame``, ``last_frame``, ``missing_samples``
        (total), ``gaps`` (one dict per marker: ``label``, ``missing``, ``runs``,
        ``longest``, in frames), ``zero_samples`` (valid samples at exactly (0, 0, 0): data to
        the C3D manual, a gap to some exporters), ``bbox_min``/``bbox_max`` (3 floats mm over
        every valid sample, NaN when none is valid), ``label_swaps`` (what ``mimika clean
        --fix-swaps`` would mend at its defaults: one dict per swap, ``labels``, ``start`` file
        frame, ``length`` frames), ``spikes`` (what ``mimika clean --despike`` would remove at its
        defaults: ``label``, ``start``, ``length``, ``distance`` mm).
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
        "zero_samples": int((take.positions == 0.0).all(axis=-1).sum()),
        "gaps": [
            {"label": lab, "missing": int(missing[j]), "runs": int(n_runs[j]), "longest": int(longest[j])}
            for j, lab in enumerate(take.labels)
        ],
        "bbox_min": lo,
        "bbox_max": hi,
        "label_swaps": [{"labels": list(w.labels), "start": w.start, "length": w.length} for w in find_swaps(take)],
        "spikes": [{"label": s.label, "start": s.start, "length": s.length, "distance": s.distance} for s in find_spikes(take)],
    }


def rig_summary(rig: Rig, source: str) -> dict:
    """Numbers that describe a rig file (for ``mimika info``): ``kind`` ("rig"), ``source``,
    ``labels``, ``markers``, ``vertices``, ``faces``, ``mesh_hash``, ``expressive``, ``band``,
    ``static``, ``triangles``, ``negative_weights`` and ``min_weight`` (expressive vertices),
    ``band_negative_weights`` (in the falloff band; a USD export writes both), ``parameters`` (as built),
    ``training`` (or None), ``version``."""
    prov = rig.provenance
    return {
        "kind": "rig",
        "source": source,
        "labels": list(rig.labels),
        "markers": rig.n_markers,
        "vertices": int(len(rig.vertices)),
        "faces": int(len(rig.faces)),
        "mesh_hash": prov.get("mesh_hash"),
        "expressive": int(rig.expressive.sum()),
        "band": int(rig.band.sum()),
        "static": int(rig.static.sum()),
        "triangles": int(len(rig.triangles)),
        **negative_weight_counts(rig.weights, rig.expressive),
        "band_negative_weights": negative_weight_counts(rig.weights, rig.band)["negative_weights"],
        "parameters": prov.get("parameters", {}),
        "training": prov.get("training"),
        "version": prov.get("version"),
    }


def format_rig(info: dict, rig: Rig) -> str:
    """The aligned table ``mimika info`` prints for a rig."""
    p = info["parameters"] if isinstance(info["parameters"], dict) else {}
    rows = [
        ("file", info["source"]),
        ("markers", f"{info['markers']} ({', '.join(info['labels'][:6])}{', ...' if info['markers'] > 6 else ''})"),
        ("mesh", f"{info['vertices']} vertices, {info['faces']} faces (hash {str(info['mesh_hash'])[:12]})"),
        ("vertices", f"{info['expressive']} expressive, {info['band']} in the falloff band, {info['static']} static"),
        ("marker triangles", str(info["triangles"])),
        ("negative weights", f"{info['negative_weights']} in expressive vertices (min {info['min_weight']:.3f}), "
                             f"{info['band_negative_weights']} in the falloff band"),
        ("built with", ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in p.items() if k != "triangles") or "-"),
        ("neck blend", (neck_summary(rig) or "none").removeprefix("neck blend: ")),
        ("training", training_summary(rig) or "none"),
        ("mimika", str(info["version"])),
    ]
    return _table(rows)


def shapes_summary(path: Path) -> dict:
    """``kind`` ("shapes"), ``source``, ``vertices``, ``shapes``, ``names``, and the largest
    displacement (mm) of each shape, for an example-shapes file."""
    sh = read_shapes(path)
    mx = np.linalg.norm(sh.deltas, axis=-1).max(axis=1) if sh.n_shapes else np.zeros(0)
    return {"kind": "shapes", "source": str(path), "vertices": int(len(sh.neutral)), "shapes": sh.n_shapes,
            "names": list(sh.names), "max_displacement_mm": [float(x) for x in mx]}


def format_shapes(info: dict) -> str:
    names = info["names"]
    return _table([
        ("file", info["source"]),
        ("vertices", str(info["vertices"])),
        ("shapes", f"{info['shapes']} ({', '.join(names[:6])}{', ...' if len(names) > 6 else ''})"),
        ("largest displacement", f"{max(info['max_displacement_mm'], default=0.0):.2f} mm"),
    ])


def curves_summary(path: Path) -> dict:
    """Numbers that describe a curves CSV (``mimika solve -o``): frames, rate, shapes, how many
    frames were solved, the marker residual, and each shape's largest weight."""
    c = read_curves(path)
    st = c.stats()
    return {"kind": "curves", "source": str(path), "frames": c.n_frames, "first_frame": c.first_frame,
            "rate": c.rate, "shapes": len(c.names), "names": list(c.names), "solved_frames": st["solved_frames"],
            "residual_rms_mm": math.nan if st["residual_rms_mm"] is None else st["residual_rms_mm"],
            "residual_max_mm": math.nan if st["worst_mm"] is None else st["worst_mm"],
            "worst_frame": st["worst_frame"],
            "peak_weights": {n: float(v) for n, v in zip(c.names, st["peak"])}}


def format_curves(info: dict) -> str:
    peak = info["peak_weights"]
    top = sorted(peak, key=lambda n: -peak[n])[:5]
    rate = "unknown (one frame)" if info["rate"] is None else f"{info['rate']:g} Hz"
    res = ("none solved" if info["worst_frame"] is None else
           f"RMS {info['residual_rms_mm']:.3f} mm, worst {info['residual_max_mm']:.3f} mm at frame {info['worst_frame']}")
    return _table([
        ("file", info["source"]),
        ("content", "shape weight curves (mimika solve)"),
        ("frames", f"{info['frames']} ({info['first_frame']}..{info['first_frame'] + info['frames'] - 1}), "
                   f"{info['solved_frames']} solved"),
        ("rate", rate),
        ("shapes", f"{info['shapes']} ({', '.join(info['names'][:6])}{', ...' if info['shapes'] > 6 else ''})"),
        ("marker residual", res),
        ("largest weights", ", ".join(f"{n} {peak[n]:.2f}" for n in top)),
    ])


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


def _swaps_text(swaps: list[dict]) -> str:
    if not swaps:
        return "none found"
    found = [Swap(tuple(w["labels"]), w["start"], w["length"]) for w in swaps]
    return f"{describe_swaps(found)}; mimika clean --fix-swaps mends them"


def _spikes_text(spikes: list[dict]) -> str:
    if not spikes:
        return "none found"
    shown = "; ".join(Spike(**s).span() for s in spikes[:3]) + (f"; {len(spikes) - 3} more" if len(spikes) > 3 else "")
    return f"{len(spikes)} ({shown}); mimika clean --despike removes them"


def _motive_rows(mo: dict | None) -> list[tuple[str, str]]:
    """A Motive export's rows: what it says of itself, and what the reader left out of it."""
    if mo is None:
        return []
    said = [f"Format Version {mo['format_version'] or '?'}"]
    said += [f"take {mo['take_name']!r}"] if mo["take_name"] else []
    said += [f"captured {mo['capture_start_time']}"] if mo["capture_start_time"] else []
    if mo["export_rate"] and mo["capture_rate"]:
        said.append(f"exported at {mo['export_rate']:g} Hz of {mo['capture_rate']:g} Hz captured")
    said += [f"{mo['length_units'] or 'no'} length units", f"{mo['coordinate_space'] or 'unnamed'} coordinates"]
    left = ", ".join(mo["left_out"]) or "nothing"
    return [("Motive export", ", ".join(said)), ("left out", f"{left} (only labelled markers are read)")]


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
        *([("samples at (0, 0, 0)", f"{info['zero_samples']} (kept as data; some exporters write gaps so)")]
          if info["zero_samples"] else []),
        ("bbox min (mm)", _vec(info["bbox_min"])),
        ("bbox max (mm)", _vec(info["bbox_max"])),
        ("label swaps", _swaps_text(info["label_swaps"])),
        ("spikes", _spikes_text(info["spikes"])),
        *_motive_rows(info.get("motive")),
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
        ("source units", f"{info['units']} (x{info.get('scale', 1.0):g} to mm"
                         + {"guess": ", guessed from the size: a sidecar or --units says it", "sidecar": ", from the sidecar"}.get(
                             info.get("units_from", ""), "") + ")"),
        ("uvs, texture", f"{'yes' if info.get('uvs') else 'no'}, {'yes' if info.get('texture') else 'no'}"),
        *([("up axis", "Z in the file, read turned to +Y up (the sidecar's up_axis)")] if info.get("up_axis") == "Z" else []),
        ("bbox min (mm)", _vec(info["bbox_min"])),
        ("bbox max (mm)", _vec(info["bbox_max"])),
    ]
    return _table(rows)


def _solve_settings_line(p: dict) -> str:
    """A blend-shape export's recorded solve parameters, as ``mimika solve`` prints them; a value
    that does not read back as mimika wrote it is shown as it came."""
    try:
        return parameters_text(p) + (f"; {calibration_text(p['calibration'])}" if p.get("calibration") else "")
    except (KeyError, TypeError, ValueError):
        return short_repr(p)


def format_usd(info: dict) -> str:
    """The aligned table ``mimika info`` prints for a USD export (:func:`mimika.io.usd.usd_summary`)."""
    mpu = info["meters_per_unit"]
    unit = {0.001: "mm", 0.01: "cm", 1.0: "m"}.get(mpu, "")
    if info["frames"] == 0:
        frames = "0"
    else:
        step = info["time_step"]
        rng = f"{info['first_time']:g}..{info['last_time']:g}" + ("" if step in (None, 1.0) else f" every {step:g}")
        frames = f"{info['frames']} ({rng}{', uneven steps' if step is None and info['frames'] > 1 else ''})"
    tex = info["texture"]
    issues = info.get("validation")
    jaw = info.get("jaw_markers") or []
    jaw_row = [("jaw", f"joint 'jaw' from {len(jaw)} markers: {', '.join(jaw)}")] if jaw else []
    rows = [
        ("file", info["source"]),
        ("content", info["content"] + ("" if info["written_by_mimika"] else " (not marked as written by mimika)")),
        ("default prim", info["default_prim"] or "none"),
        ("up axis, units", f"{info['up_axis']}, {mpu:g} m per unit{f' ({unit})' if unit else ''}"),
        ("rate", f"{info['rate']:g} time codes per second"),
        ("frames", frames),
        ("points, faces", f"{info['points']}, {info['faces']}"),
    ]
    if info["content"] == "UsdSkel" and info.get("blend_shapes"):
        rows += [
            ("blend shapes", f"{info['blend_shapes']} (mimika solve curves), on joint "
                             + ("'head' and the neck blend's 'body'" if info["joints"] - bool(jaw) == 2 else "'head'")),
            *jaw_row,
            *([("solved with", _solve_settings_line(info["solve_parameters"]))] if info.get("solve_parameters") else []),
            ("head motion", "none (head space)" if info["head_travel_mm"] == 0 and info["head_turn_deg"] == 0 else
             f"up to {info['head_travel_mm']:.1f} mm and {info['head_turn_deg']:.1f} deg from the first frame"),
        ]
    elif info["content"] == "UsdSkel":
        rows += [
            ("joints", f"{info['joints']} ({'body + ' if info['joints'] == info['markers'] + 2 + bool(jaw) else ''}head + "
                       f"{info['markers']} markers{' + jaw' if jaw else ''})"),
            *jaw_row,
            ("influences", f"{info['influences']} per point, {info['negative_weights']} negative weights"),
            ("head motion", "none (head space)" if info["head_travel_mm"] == 0 and info["head_turn_deg"] == 0 else
             f"up to {info['head_travel_mm']:.1f} mm and {info['head_turn_deg']:.1f} deg from the first frame"),
        ]
    rows += [
        ("markers as points", "yes" if info["marker_points"] else "no"),
        ("camera", "yes" if info["camera"] else "no"),
        ("texture", "none" if tex is None else f"{tex['asset']} ({'found' if tex['found'] else 'NOT FOUND beside the file'})"),
    ]
    if issues is not None:
        rows.append(("USD validators", "no issues" if not issues else f"{len(issues)} issue{'s' if len(issues) > 1 else ''}"))
    out = _table(rows)
    if issues:
        out += "\n" + "\n".join(f"  {line}" for line in issues)
    return out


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
        help="print what a marker take, a mesh, a rig, an example-shapes file, a USD export or a solve's curves holds",
        description="Print a take's labels, frames, rate, duration, first frame, gaps per marker and "
        "bounding box; a mesh's vertices, faces, components, boundary loops, non-manifold edges, "
        "bounding box and units; a rig's markers, vertex counts, triangles, negative weights, build "
        "parameters and training; an example-shapes file's shapes; a USD export's content (UsdSkel or point "
        "cache), units, frame range, points, joints, influences, head motion, texture and what USD's validators "
        "report; or a solve's weight curves (frames, rate, shapes, the marker residual, the largest weights). "
        "Takes: .c3d .csv .trc; meshes: " + " ".join(MESH_SUFFIXES) + "; rigs and example shapes: .npz; USD: "
        + " ".join(USD_SUFFIXES) + "; curves: the .csv of mimika solve.",
    )
    p.add_argument("file", help="a marker take, a mesh, a rig (.npz), example shapes (.npz), a USD export or a "
                   "solve's curves (.csv)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run)


def _npz_members(path: Path) -> set[str]:
    try:
        with zipfile.ZipFile(path) as z:
            return set(z.namelist())
    except (OSError, zipfile.BadZipFile):
        return set()


def run(args) -> int:
    path = Path(args.file)
    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    if path.is_dir():
        raise TakeFormatError(f"{path}: expected a file (a take, a mesh, a rig, example shapes or a USD export), got a directory")
    if path.suffix.lower() in USD_SUFFIXES:
        info = usd_summary(path)
        text = format_usd(info)
    elif path.suffix.lower() in MESH_SUFFIXES:
        info = _mesh_info(path)
        text = format_mesh(info)
    elif path.suffix.lower() == ".csv" and is_curves_csv(path):
        info = curves_summary(path)
        text = format_curves(info)
    elif path.suffix.lower() == ".npz":
        try:
            rig = Rig.load(path)
        except RigError as rig_exc:  # not a rig: example shapes, or neither
            if _npz_members(path) >= {"meta.npy", "influences.npy"}:
                raise  # a rig, damaged: the rig reader's own message
            try:
                info = shapes_summary(path)
            except RigError as exc:
                raise RigError(f"{path}: expected a rig or example shapes (.npz), got neither ({rig_exc}; {exc})") from None
            text = format_shapes(info)
        else:
            info = rig_summary(rig, str(path))
            text = format_rig(info, rig)
    else:
        try:
            take = read_take(path)
        except TakeFormatError as exc:
            if path.suffix.lower() in TAKE_SUFFIXES:
                raise  # a damaged take: the reader's own message
            raise TakeFormatError(
                f"{path}: expected a take (.c3d .csv .trc, or such content), a mesh ({' '.join(MESH_SUFFIXES)}), a rig or "
                f"example shapes (.npz), or a USD export ({' '.join(USD_SUFFIXES)}), got suffix {path.suffix!r}"
                + ("" if "no known format" in str(exc) else f" (read as a take: {str(exc).removeprefix(str(path) + ': ')})")
            ) from None
        info = take_summary(take)
        if sniff_take(path) == "motive":
            info["motive"] = describe_motive_csv(path)  # what the export says of itself, and what was left out
        text = format_take(info)
    if args.json:
        print(json.dumps(_json_safe(info), allow_nan=False))
    else:
        print(text)
    return 0
