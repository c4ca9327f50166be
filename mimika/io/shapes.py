"""Example shapes (FACS scans, blendshape targets) from a ``.npz`` file, for ``mimika rig --train-shapes``.

The file is a plain numpy archive, read with ``allow_pickle=False``:

=========== ============== ==========================================================
key         shape          meaning
=========== ============== ==========================================================
``neutral`` (n, 3) float   the rest mesh's vertices, in the order mimika reads the mesh
``shapes``  (S, n, 3)      each example's vertex positions, **or**
``deltas``  (S, n, 3)      each example's displacement from ``neutral`` (not both)
``names``   (S,) str       optional; default ``shape_000``, ``shape_001``, ...
``units``   () str         optional ``mm`` (default), ``cm`` or ``m``; values are scaled to mm
``scale``   () float       optional instead of ``units``: the factor from the file's unit to mm
=========== ============== ==========================================================

The vertices must be in the order :func:`mimika.io.read_mesh` gives the rig's mesh: it welds
vertices that share a position (UV seams), so read every scan with ``read_mesh`` too and check
that its faces equal the neutral's (docs/rig.md, "Training on example shapes", has the recipe).
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from mimika._atomic import atomic_open
from mimika.engine._checks import short_repr
from mimika.engine.records import ExampleShapes
from mimika.errors import NPZ_READ_ERRORS, RecordError, RigError
from mimika.io.mesh import UNITS

__all__ = ["read_shapes", "write_shapes"]


def _fail(path, what: str) -> RigError:
    return RigError(f"{path}: {what}")


def _text(a: np.ndarray) -> np.ndarray:
    """Byte strings (dtype S) as text; anything else as it is."""
    if a.dtype.kind == "S":
        try:
            return a.astype(str)
        except UnicodeDecodeError:
            return a
    return a


def read_shapes(path: str | os.PathLike) -> ExampleShapes:
    """Read example shapes from a ``.npz`` file (module docstring) into mm.

    Raises
    ------
    RigError
        One line saying what was expected and what came: not an archive, keys missing or
        extra, arrays of the wrong shape, non-finite values, an unknown unit.
    """
    path = Path(path)
    with open(path, "rb"):  # a missing or unreadable file is the usual OSError, not "not an archive"
        pass
    if not zipfile.is_zipfile(path):
        raise _fail(path, "expected a .npz archive of example shapes (neutral, shapes or deltas), got another kind of file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except NPZ_READ_ERRORS as exc:
        raise _fail(path, f"expected a numpy .npz archive readable without pickle, got {exc}") from None
    odd = sorted(k for k, a in arrays.items() if not isinstance(a, np.ndarray))
    if odd:
        raise _fail(path, f"expected numpy arrays (.npy members), got other data in {odd}")
    known = {"neutral", "shapes", "deltas", "names", "units", "scale"}
    extra = sorted(set(arrays) - known)
    if extra:
        raise _fail(path, f"expected keys {sorted(known)}, got unknown {extra}")
    if "neutral" not in arrays:
        raise _fail(path, f"expected a 'neutral' (n, 3) array, got keys {sorted(arrays)}")
    if ("shapes" in arrays) == ("deltas" in arrays):
        raise _fail(path, f"expected exactly one of 'shapes' and 'deltas', got keys {sorted(arrays)}")
    if "units" in arrays and "scale" in arrays:
        raise _fail(path, "expected 'units' or 'scale', got both")
    scale = 1.0
    if "units" in arrays:
        u = _text(arrays["units"])
        unit = str(u[()]) if u.shape == () and u.dtype.kind == "U" else repr(arrays["units"])
        if unit not in UNITS:
            raise _fail(path, f"units must be one of {sorted(UNITS)}, got {unit}")
        scale = UNITS[unit]
    if "scale" in arrays:
        sc = arrays["scale"]
        ok = sc.shape == () and sc.dtype.kind in "fiu" and np.isfinite(sc) and float(sc) > 0
        if not ok:
            raise _fail(path, f"scale must be one number > 0 (file unit to mm), got {short_repr(sc)}")
        scale = float(sc)
    for key in ("neutral", "shapes", "deltas"):
        if key in arrays and arrays[key].dtype.kind not in "fiu":
            raise _fail(path, f"'{key}' must be numeric, got dtype {arrays[key].dtype}")
    neutral = arrays["neutral"].astype(np.float64) * scale
    if neutral.ndim != 2 or neutral.shape[1] != 3:
        raise _fail(path, f"'neutral' must have shape (n, 3), got {neutral.shape}")
    key = "shapes" if "shapes" in arrays else "deltas"
    data = arrays[key].astype(np.float64) * scale
    if data.ndim != 3 or data.shape[1:] != neutral.shape:
        raise _fail(path, f"'{key}' must have shape (S, {neutral.shape[0]}, 3), got {data.shape}")
    deltas = data - neutral if key == "shapes" else data
    if "names" in arrays:
        nm = _text(arrays["names"])
        if nm.dtype.kind != "U" or nm.shape != (data.shape[0],):
            raise _fail(path, f"'names' must be {data.shape[0]} strings, got dtype {nm.dtype} shape {nm.shape}")
        names = tuple(str(s) for s in nm)
    else:
        names = tuple(f"shape_{i:03d}" for i in range(data.shape[0]))
    try:
        return ExampleShapes(neutral, deltas, names)
    except RecordError as exc:
        raise _fail(path, str(exc)) from None


def write_shapes(path: str | os.PathLike, shapes: ExampleShapes) -> Path:
    """Write ``neutral``, ``deltas`` (mm) and ``names`` to ``path`` (.npz), atomically.

    Like ``np.savez``, it replaces a file already at ``path``; the commands that write files
    refuse their own inputs (CONVENTIONS.md), this Python function does not know them.
    """
    if not isinstance(shapes, ExampleShapes):
        raise RecordError(f"write_shapes takes ExampleShapes (read_shapes, or ExampleShapes(neutral, deltas, names)), got {type(shapes).__name__}")
    path = Path(path)
    with atomic_open(path, "wb") as fh:
        np.savez(fh, neutral=shapes.neutral, deltas=shapes.deltas, names=np.array(shapes.names), units=np.array("mm"))
    return path
