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
=========== ============== ==========================================================

Writing one from a folder of same-topology OBJ scans is a few lines of numpy
(docs/rig.md, "Training on example shapes").
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from mimika._atomic import atomic_open
from mimika.engine.records import ExampleShapes
from mimika.errors import RecordError, RigError
from mimika.io.mesh import UNITS

__all__ = ["read_shapes", "write_shapes"]


def _fail(path, what: str) -> RigError:
    return RigError(f"{path}: {what}")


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
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise _fail(path, f"expected a numpy .npz archive readable without pickle, got {exc}") from None
    known = {"neutral", "shapes", "deltas", "names", "units"}
    extra = sorted(set(arrays) - known)
    if extra:
        raise _fail(path, f"expected keys {sorted(known)}, got unknown {extra}")
    if "neutral" not in arrays:
        raise _fail(path, f"expected a 'neutral' (n, 3) array, got keys {sorted(arrays)}")
    if ("shapes" in arrays) == ("deltas" in arrays):
        raise _fail(path, f"expected exactly one of 'shapes' and 'deltas', got keys {sorted(arrays)}")
    unit = "mm"
    if "units" in arrays:
        u = arrays["units"]
        unit = str(u[()]) if u.shape == () and u.dtype.kind in "US" else repr(u)
        if unit not in UNITS:
            raise _fail(path, f"units must be one of {sorted(UNITS)}, got {unit}")
    scale = UNITS[unit]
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
        nm = arrays["names"]
        if nm.dtype.kind not in "US" or nm.shape != (data.shape[0],):
            raise _fail(path, f"'names' must be {data.shape[0]} strings, got dtype {nm.dtype} shape {nm.shape}")
        names = tuple(str(s) for s in nm)
    else:
        names = tuple(f"shape_{i:03d}" for i in range(data.shape[0]))
    try:
        return ExampleShapes(neutral, deltas, names)
    except RecordError as exc:
        raise _fail(path, str(exc)) from None


def write_shapes(path: str | os.PathLike, shapes: ExampleShapes) -> Path:
    """Write ``neutral``, ``deltas`` (mm) and ``names`` to ``path`` (.npz), atomically."""
    path = Path(path)
    with atomic_open(path, "wb") as fh:
        np.savez(fh, neutral=shapes.neutral, deltas=shapes.deltas, names=np.array(shapes.names), units=np.array("mm"))
    return path
