"""Solved shape-weight curves as CSV (``mimika solve -o curves.csv``).

One row per take frame, one column per shape, as spreadsheets, Maya/Houdini/Blender scripts and
game-engine importers read them::

    Frame,Time_s,browDown_L,browDown_R,...,Residual_mm,Markers
    1,0.000000000,0.000000,0.031250,...,0.412,41

* ``Frame`` is the take's frame number and ``Time_s`` its time from the first frame;
* each shape's column holds its weight with 6 decimals; a frame where no marker was visible has
  empty cells (NaN stays NaN, never 0);
* ``Residual_mm`` is the RMS distance (mm) between the visible markers and where the solved weights
  put them, ``Markers`` how many markers the frame used.

:func:`read_curves` reads such a file back into :class:`mimika.engine.solve.ShapeCurves` (its
``parameters`` are not stored in the CSV).
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

import numpy as np

from mimika._atomic import atomic_open
from mimika.engine.solve import ShapeCurves
from mimika.errors import ExportError, RecordError

__all__ = ["FIXED_COLUMNS", "check_curve_names", "is_curves_csv", "read_curves", "write_curves"]

#: Columns besides the shapes': two before them, two after.
FIXED_COLUMNS = ("Frame", "Time_s", "Residual_mm", "Markers")


def check_curve_names(names, path) -> None:
    """Refuse shape names a CSV header cannot hold (ExportError naming ``path``)."""
    bad = [n for n in names if not n.strip() or n != n.strip() or any(c in n for c in ',\n\r"') or n in FIXED_COLUMNS]
    if bad:
        raise ExportError(f"{path}: CSV shape names must be non-empty, hold no commas, quotes, newlines or leading and "
                          f"trailing spaces (a CSV reader strips them) and not be one of {list(FIXED_COLUMNS)}, got {bad}")


def write_curves(curves: ShapeCurves, path: str | os.PathLike, *, decimals: int = 6) -> Path:
    """Write ``curves`` as CSV (module docstring), atomically. Returns the path."""
    p = Path(path)
    check_curve_names(curves.names, p)
    rate = curves.rate if curves.rate else 1.0  # bare positions: Time_s counts frames
    frames = curves.frames
    block = np.column_stack([frames.astype(np.float64), (frames - frames[0]) / rate if frames.size else frames,
                             curves.weights, curves.residual, curves.visible.astype(np.float64)])
    fmt = ["%d", "%.9f"] + [f"%.{decimals}f"] * len(curves.names) + ["%.4f", "%d"]
    buf = io.StringIO()
    np.savetxt(buf, block, fmt=fmt, delimiter=",")
    body = buf.getvalue().replace("nan", "")
    header = ",".join([FIXED_COLUMNS[0], FIXED_COLUMNS[1], *curves.names, *FIXED_COLUMNS[2:]])
    with atomic_open(p, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(header + "\n")
        fh.write(body)
    return p


def is_curves_csv(path: str | os.PathLike) -> bool:
    """True when the file's first line is a curves header (``Frame,Time_s,...,Residual_mm,Markers``)."""
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            head = [h.strip() for h in fh.readline().split(",")]
    except OSError:
        return False
    return len(head) >= 5 and tuple(head[:2]) == FIXED_COLUMNS[:2] and tuple(head[-2:]) == FIXED_COLUMNS[2:]


def read_curves(path: str | os.PathLike) -> ShapeCurves:
    """Read a curves CSV written by :func:`write_curves` (or by hand in its form).

    Raises
    ------
    RecordError
        One line naming the file: a header without the fixed columns, ragged or non-numeric
        rows, frames that do not count up by one.
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8-sig")
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        raise RecordError(f"{p}: expected a curves CSV header ({','.join(FIXED_COLUMNS[:2])},<shapes>...,"
                          f"{','.join(FIXED_COLUMNS[2:])}), got an empty file")
    head = [h.strip() for h in rows[0]]
    if len(head) < 5 or tuple(head[:2]) != FIXED_COLUMNS[:2] or tuple(head[-2:]) != FIXED_COLUMNS[2:]:
        raise RecordError(f"{p}: expected a header {','.join(FIXED_COLUMNS[:2])},<shapes>...,{','.join(FIXED_COLUMNS[2:])}, "
                          f"got {','.join(head)[:120]!r}")
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    if not body:
        raise RecordError(f"{p}: expected at least one frame row, got none")
    try:
        data = np.array([[float(c) if c.strip() else np.nan for c in r] for r in body], dtype=np.float64)
    except ValueError as exc:
        raise RecordError(f"{p}: expected numbers in every cell, got {exc}") from None
    if data.ndim != 2 or data.shape[1] != len(head):
        lens = sorted({len(r) for r in body})
        raise RecordError(f"{p}: expected {len(head)} cells in every row, got rows of {lens}")
    frames = data[:, 0]
    if np.isnan(frames).any() or (np.diff(frames) != 1).any() or frames[0] != np.round(frames[0]):
        raise RecordError(f"{p}: expected Frame to count up by one from a whole number, got {frames[:3].tolist()}...")
    t = data[:, 1]
    rate = float((t.size - 1) / (t[-1] - t[0])) if t.size > 1 and t[-1] > t[0] else None
    if rate is not None:
        rate = next((float(round(rate, nd)) for nd in (0, 1, 2, 3) if abs(round(rate, nd) - rate) < 1e-6 * rate), rate)
    vis = np.nan_to_num(data[:, -1], nan=0.0)
    try:
        return ShapeCurves(tuple(head[2:-2]), data[:, 2:-2], data[:, -2], vis.astype(np.int64), rate, int(frames[0]))
    except RecordError as exc:  # duplicate or empty shape names
        raise RecordError(f"{p}: {exc}") from None
