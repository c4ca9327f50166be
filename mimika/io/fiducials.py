"""Fiducial files and the default fiducial template (METHOD.md §3).

- :func:`load_fiducial_template`: the ICT-FaceKit neutral (MIT, ``samples/ict-facekit``) as a
  :class:`~mimika.engine.fiducials.FiducialTemplate`, its fiducials read off the 68 Multi-PIE
  landmark vertices.
- :func:`read_fiducials`: a hand-given file ``{"units": "mm", "points": {name: [x, y, z]}}``,
  snapped to a mesh surface.
- :func:`write_fiducials`: the detector's (or a given file's) result as JSON, atomically.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from mimika._atomic import atomic_open, atomic_path
from mimika.engine._checks import is_number
from mimika.engine.fiducials import FiducialDetection, FiducialTemplate, SanityFlag, check_fiducials, snap_fiducials
from mimika.engine.records import FIDUCIAL_NAMES, Fiducials
from mimika.errors import NPZ_READ_ERRORS, FiducialError

__all__ = ["load_fiducial_template", "read_fiducials", "write_fiducials", "write_preview", "fiducials_to_json", "ict_mesh", "ICT_MULTIPIE", "DEFAULT_ICT_DIR", "PACKAGED_TEMPLATE"]

#: Multi-PIE 68 landmark index of each fiducial on the ICT neutral (0-based; ICT's +X is the
#: subject's left, so 42/45/35/54 are the left points).  Pogonion is not a Multi-PIE point
#: (8 is the lowest chin-contour point): it is the most anterior mid-line vertex between 57 and 8.
ICT_MULTIPIE: dict[str, int] = {
    "pronasale": 30,
    "nasion": 27,
    "subnasale": 33,
    "endocanthion_L": 42,
    "endocanthion_R": 39,
    "exocanthion_L": 45,
    "exocanthion_R": 36,
    "alare_L": 35,
    "alare_R": 31,
    "cheilion_L": 54,
    "cheilion_R": 48,
    "labrale_superius": 51,
    "labrale_inferius": 57,
}

#: Where the ICT-FaceKit sample lives in a source checkout.
DEFAULT_ICT_DIR = Path(__file__).resolve().parents[2] / "samples" / "ict-facekit"
#: The default template shipped with the package: the ICT neutral's face region (vertices
#: 0..9408, their faces and the 68 Multi-PIE landmarks) cut from ict_expressions_53.npz
#: (ICT-FaceKit, MIT; see mimika/data/ICT-FaceKit-LICENSE.txt), so an installed mimika finds
#: fiducials without the repository's samples.
PACKAGED_TEMPLATE = Path(__file__).resolve().parents[1] / "data" / "ict_face_template.npz"
_UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
#: A given fiducial further than this from the scan's surface is refused, not snapped: it is in
#: other units or another space (hand-placed points sit on the surface, or a few mm off it).
MAX_GIVEN_OFFSET_MM = 20.0
_ICT_FACE = 9409  # face region: vertices 0..9408 (ICT README)


def _ict_arrays(ict_dir) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neutral (mm), triangles and landmarks from an ICT folder or a template ``.npz`` file."""
    path = Path(ict_dir)
    if path.is_dir():
        if not (path / "ict_expressions_53.npz").is_file():
            raise FiducialError(f"{path}: expected an ICT-FaceKit folder holding ict_expressions_53.npz, or a template .npz, "
                                f"got a folder without it")
        path = path / "ict_expressions_53.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            neutral = np.asarray(z["neutral"], dtype=np.float64) * 10.0  # cm -> mm
            quads = np.asarray(z["faces_quad"], dtype=np.int64)
            lm = np.asarray(z["landmarks_multipie68"], dtype=np.int64)
    except KeyError as exc:
        raise FiducialError(f"{path}: expected arrays neutral, faces_quad, landmarks_multipie68, missing {exc}") from None
    except FileNotFoundError:
        raise
    except NPZ_READ_ERRORS as exc:
        raise FiducialError(f"{path}: expected the ICT face template (.npz of neutral, faces_quad, landmarks_multipie68), "
                            f"got an unreadable file ({exc})") from None
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[quads[:, 3] >= 0][:, [0, 2, 3]]])
    return neutral, tri, lm


def ict_mesh(ict_dir=DEFAULT_ICT_DIR, *, region: int = 11248) -> tuple[np.ndarray, np.ndarray]:
    """ICT neutral (mm) restricted to vertices ``0..region-1`` (default: face, head and neck)."""
    v, tri, _ = _ict_arrays(ict_dir)
    keep = (tri < region).all(axis=1)
    return v[:region], tri[keep]


def load_fiducial_template(ict_dir: str | os.PathLike | None = None) -> FiducialTemplate:
    """The default fiducial template: the ICT neutral's face region (vertices 0..9408), in mm.

    Fiducials are the Multi-PIE landmark vertices of :data:`ICT_MULTIPIE`; pogonion is the
    most anterior (largest z) face vertex within 3 mm of the mid-line between landmarks 57
    (lower lip) and 8 (chin).
    """
    v, tri, lm = _ict_arrays(PACKAGED_TEMPLATE if ict_dir is None else ict_dir)
    names = list(ICT_MULTIPIE)
    pts = [v[lm[ICT_MULTIPIE[n]]] for n in names]
    y57, y8 = v[lm[57], 1], v[lm[8], 1]
    fv = v[:_ICT_FACE]
    chin = np.flatnonzero((np.abs(fv[:, 0]) < 3.0) & (fv[:, 1] < y57 - 5.0) & (fv[:, 1] > y8))
    names.append("pogonion")
    pts.append(fv[chin[np.argmax(fv[chin, 2])]])
    keep = (tri < _ICT_FACE).all(axis=1)
    order = [n for n in FIDUCIAL_NAMES if n in names]
    P = np.array([pts[names.index(n)] for n in order])
    return FiducialTemplate(fv, tri[keep], tuple(order), P, name="ICT-FaceKit neutral")


class _DuplicateKey(Exception):
    pass


def _unique_keys(pairs):
    """``json.loads`` object hook: a key given twice is an error, not the last one silently."""
    out = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


def read_fiducials(path: str | os.PathLike, mesh=None) -> Fiducials:
    """Read a hand-given fiducial file and snap its points to ``mesh`` (if given).

    The file is JSON: ``{"units": "mm", "points": {"pronasale": [x, y, z], ...}}`` with names
    from :data:`~mimika.engine.records.FIDUCIAL_NAMES`; ``units`` may be mm, cm or m (default
    mm).  A file written by :func:`write_fiducials` reads back too (its ``fiducials`` list), with
    the detector's confidences (points given by hand have confidence 1).

    Raises
    ------
    FiducialError
        Unreadable JSON, unknown names, points that are not three finite numbers, bad units,
        and (with ``mesh``) a point more than ``MAX_GIVEN_OFFSET_MM`` from the surface.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8-sig"), object_pairs_hook=_unique_keys)
    except _DuplicateKey as exc:
        raise FiducialError(f"{p}: expected each key once in a JSON object, got {exc.args[0]!r} twice") from None
    except json.JSONDecodeError as exc:
        raise FiducialError(f"{p}: expected a JSON fiducial file, got invalid JSON ({exc.msg} at line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise FiducialError(f"{p}: expected a UTF-8 JSON fiducial file, got binary data") from None
    except RecursionError:
        raise FiducialError(f"{p}: expected a JSON fiducial file, got objects or arrays nested too deep to parse") from None
    if not isinstance(data, dict):
        raise FiducialError(f"{p}: expected a JSON object with 'points', got {type(data).__name__}")
    points = data.get("points")
    entries = data.get("fiducials") if isinstance(data.get("fiducials"), list) else []
    entries = [e for e in entries if isinstance(e, dict)]
    names_listed = [e.get("name") for e in entries if e.get("name") is not None]  # no name: refused below
    twice = sorted({str(n) for n in names_listed if names_listed.count(n) > 1})
    if twice:
        raise FiducialError(f"{p}: expected each fiducial once, got {twice} more than once")
    if points is None and entries:
        points = {e.get("name"): e.get("point") for e in entries}
    # a detection written by write_fiducials keeps its confidences (low ones stay flagged)
    conf = {e.get("name"): e.get("confidence") for e in entries}
    if not isinstance(points, dict) or not points:
        got = "an empty table" if isinstance(points, dict) else ("nothing" if points is None else type(points).__name__)
        raise FiducialError(f"{p}: expected 'points' to map fiducial names to [x, y, z], got {got}")
    units = data.get("units", "mm")
    if units not in _UNITS:
        raise FiducialError(f"{p}: units must be one of {list(_UNITS)}, got {units!r}")
    unknown = [n for n in points if n not in FIDUCIAL_NAMES]
    if unknown:
        raise FiducialError(f"{p}: fiducial names must be among {list(FIDUCIAL_NAMES)}, got {unknown}")
    rows = []
    for n, xyz in points.items():
        ok = isinstance(xyz, list) and len(xyz) == 3 and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in xyz)
        if not ok:
            raise FiducialError(f"{p}: point {n!r} must be three finite numbers [x, y, z], got {xyz!r}")
        rows.append(xyz)
    names = [n for n in FIDUCIAL_NAMES if n in points]
    P = np.array([points[n] for n in names], dtype=np.float64) * _UNITS[units]
    c = [conf.get(n) for n in names]
    bad = [n for n, x in zip(names, c) if x is not None and not (is_number(x) and 0.0 <= x <= 1.0)]
    if bad:
        raise FiducialError(f"{p}: a confidence must be a number in [0, 1], got {conf[bad[0]]!r} for {bad[0]}")
    kept = np.array([1.0 if x is None else x for x in c], dtype=np.float64) if any(x is not None for x in c) else None
    if mesh is None:
        return Fiducials(tuple(names), P, confidence=kept)
    fid = snap_fiducials(mesh.vertices, mesh.faces, names, P)
    if kept is not None:
        fid = Fiducials(fid.names, fid.points, faces=fid.faces, barycentric=fid.barycentric, confidence=kept)
    off = np.linalg.norm(fid.points - P, axis=1)
    if off.max() > MAX_GIVEN_OFFSET_MM:
        k = int(np.argmax(off))
        raise FiducialError(f"{p}: fiducials must lie on the scan or within {MAX_GIVEN_OFFSET_MM:g} mm of it, got "
                            f"{names[k]} {off[k]:.1f} mm away ({int((off > MAX_GIVEN_OFFSET_MM).sum())} of {len(names)} "
                            f"beyond; the file's units ({units}) or another space?)")
    return fid


def _flag_json(fl: SanityFlag) -> dict:
    return {"code": fl.code, "names": list(fl.names), "message": fl.message}


def fiducials_to_json(result: Fiducials | FiducialDetection, *, source: str | None = None) -> dict:
    """The JSON document :func:`write_fiducials` writes (a plain dict)."""
    if isinstance(result, FiducialDetection):
        fid, methods, flags = result.fiducials, result.methods, result.flags
        extra = {"rotation": np.round(result.rotation, 6).tolist(), "icp_rms_mm": round(result.icp_rms, 4), "scale": round(result.scale, 6)}
    elif isinstance(result, Fiducials):
        fid, methods, flags, extra = result, ("given",) * len(result), check_fiducials(result), {}
    else:
        raise FiducialError(f"expected Fiducials or a FiducialDetection, got {type(result).__name__}")
    entries = []
    for i, n in enumerate(fid.names):
        entries.append(
            {
                "name": n,
                "point": [round(float(c), 6) for c in fid.points[i]],
                "face": int(fid.faces[i]),
                "barycentric": [None if not math.isfinite(c) else round(float(c), 9) for c in fid.barycentric[i]],
                "confidence": round(float(fid.confidence[i]), 4),
                "method": methods[i],
                "flags": sorted({fl.code for fl in flags if n in fl.names}),
            }
        )
    doc = {"units": "mm", "source": source, "points": {e["name"]: e["point"] for e in entries}, "fiducials": entries, "sanity": [_flag_json(fl) for fl in flags]}
    doc.update(extra)
    return doc


def write_fiducials(path: str | os.PathLike, result: Fiducials | FiducialDetection, *, source: str | None = None) -> Path:
    """Write fiducials (name, point, face, barycentric, confidence, sanity flags) as JSON, atomically.

    The file reads back with :func:`read_fiducials` (its ``points`` object).
    """
    doc = fiducials_to_json(result, source=source)
    with atomic_open(path, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=2)
        fh.write("\n")
    return Path(path)


def write_preview(path: str | os.PathLike, vertices, faces, fiducials: Fiducials, *, size: int = 900) -> Path:
    """An orthographic front view (looking along -Z) shaded by the normal, fiducials marked and named; PNG, atomic."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    pts = fiducials.points
    lo, hi = pts[:, :2].min(0), pts[:, :2].max(0)
    pad = 0.35 * float((hi - lo).max()) + 10.0
    lo, hi = lo - pad, hi + pad
    tri = v[f]  # (f, 3, 3)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.array([0.3, 0.4, 1.0]) / np.linalg.norm([0.3, 0.4, 1.0])
    shade = np.clip(n @ light, 0, 1) * 0.85 + 0.1
    order = np.argsort(tri[:, :, 2].mean(1), kind="stable")
    order = order[n[order, 2] > 0]  # front-facing, back to front (painter's algorithm)
    # matplotlib is imported here, not with the module: it is half a second of every command's start-up
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size / 100, size / 100 * (hi[1] - lo[1]) / (hi[0] - lo[0])), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.add_collection(PolyCollection(tri[order][:, :, :2], facecolors=colormaps["gray"](shade[order]), edgecolors="none", antialiased=False))
    ax.plot(pts[:, 0], pts[:, 1], "r+", ms=12, mew=1.5)
    for name, p in zip(fiducials.names, pts):
        ax.annotate(name, p[:2], xytext=(4, 4), textcoords="offset points", color="red", fontsize=7)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_axis_off()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight", metadata={"Software": None})
    return Path(path)
