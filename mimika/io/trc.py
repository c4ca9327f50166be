"""TRC marker files (OpenSim, Motion Analysis) into :class:`~mimika.engine.Take` records.

The format, tab-separated::

    PathFileType  4  (X/Y/Z)  take.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    60.00     60.00       1499       41          mm     60.00         1                   1499
    Frame#  Time  ForeHead_M  <tab>  <tab>  ForeHead_L ...
                  X1  Y1  Z1  X2  Y2  Z2 ...
    <optional blank line>
    1       0.000  137.0183  840.8521  35.4293 ...

``Units`` is ``mm``, ``cm`` or ``m``; an empty cell or ``NaN`` is a gap; the first frame is the
first row's ``Frame#``.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import numpy as np

from mimika.engine.records import Take
from mimika.errors import RecordError
from mimika.io._takecheck import UNIT_SCALE, check_frame_numbers, check_labels, fail, file_unit, subject_labels

__all__ = ["read_trc"]

_EMPTY = re.compile(r"(?:(?<=\t)|^)[ ]*(?=\t|$)", re.MULTILINE)


def read_trc(path: str | os.PathLike, *, units: str | None = None) -> Take:
    """Read a TRC file into a Take (positions in mm, NaN gaps).

    Parameters
    ----------
    path : path-like
    units : {"mm", "cm", "m"}, optional
        Override the header's ``Units`` when it is wrong.

    Raises
    ------
    TakeFormatError
        Missing header fields, zero markers, a missing or zero rate, duplicate labels, ragged
        rows, non-numeric cells, unknown units.
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise fail(p, f"expected a UTF-8 text TRC file, got undecodable bytes at byte {exc.start}") from None
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if not lines[0].startswith("PathFileType"):
        raise fail(p, f"expected a TRC file starting 'PathFileType', got {lines[0][:40]!r}")
    if len([ln for ln in lines if ln.strip()]) < 5:
        raise fail(p, f"truncated TRC: expected 5 header lines (PathFileType, field names, values, labels, X1 Y1 Z1) "
                      f"and rows, got {len([ln for ln in lines if ln.strip()])} lines")
    keys = [k.strip() for k in lines[1].split("\t")]
    vals = [v.strip() for v in lines[2].split("\t")]
    head = dict(zip(keys, vals))
    for k in ("DataRate", "NumMarkers", "Units"):
        if k not in head:
            raise fail(p, f"line 2: expected header field {k}, got fields {keys}")
    try:
        rate = float(head["DataRate"])
        n_markers = int(head["NumMarkers"])
        n_frames = int(head["NumFrames"]) if "NumFrames" in head else None
    except ValueError:
        raise fail(p, f"line 3: expected numbers for DataRate, NumFrames, NumMarkers, got {vals}") from None
    if not np.isfinite(rate) or rate <= 0:
        raise fail(p, f"line 3: expected a positive DataRate in Hz, got {head['DataRate']!r}")
    if n_markers <= 0:
        raise fail(p, f"line 3: expected at least one marker, got NumMarkers {n_markers}")
    key = units.strip().lower() if units is not None else file_unit(head["Units"])
    if key not in UNIT_SCALE:
        raise fail(p, f"expected units one of {sorted(UNIT_SCALE)}, got {key!r}")
    names = lines[3].rstrip("\n").split("\t")
    if len(names) < 2 or names[0].strip() != "Frame#":
        raise fail(p, f"line 4: expected 'Frame#<tab>Time<tab><labels>', got {lines[3][:40]!r}")
    labels = [s.strip() for s in names[2::3]]
    labels = [s for s in labels if s] if len([s for s in labels if s]) == n_markers else labels
    if len(labels) != n_markers or not all(labels):
        raise fail(p, f"line 4: expected {n_markers} marker labels (NumMarkers), got {len([s for s in labels if s])}")
    labels = check_labels(p, subject_labels(labels), line="line 4: ")
    start = 5
    while start < len(lines) and not lines[start].strip():
        start += 1
    rows = lines[start:]
    while rows and not rows[-1].strip():
        rows.pop()
    if not rows:
        raise fail(p, "expected at least one row of marker data, got none")
    ncols = 2 + 3 * n_markers
    # Exporters pad rows with trailing tabs, or drop the empty cells of a row ending in a gap.
    rows = [r.rstrip("\t ") for r in rows]
    tabs = np.fromiter((r.count("\t") for r in rows), dtype=np.int64, count=len(rows))
    short = np.flatnonzero(tabs < ncols - 1)
    partial = short[(tabs[short] - 1) % 3 != 0]  # a row cut inside a marker is not a gap
    if partial.size:
        i = int(partial[0])
        raise fail(p, f"line {start + i + 1}: expected whole markers (Frame#, Time, then 3 cells each), got "
                      f"{tabs[i] + 1} cells: a cut-off row?")
    for i in short.tolist():
        rows[i] += "\t" * (ncols - 1 - int(tabs[i]))
    tabs[short] = ncols - 1
    bad = np.flatnonzero(tabs != ncols - 1)
    if bad.size:
        i = int(bad[0])
        raise fail(p, f"line {start + i + 1}: expected {ncols} cells (Frame#, Time, 3 x {n_markers}), got {tabs[i] + 1}")
    body = _EMPTY.sub("nan", "\n".join(rows))
    try:
        data = np.loadtxt(io.StringIO(body), delimiter="\t", dtype=np.float64, ndmin=2, comments=None)
    except ValueError as exc:
        raise fail(p, f"expected numbers or empty cells in the data rows, got: {exc}") from None
    if np.isinf(data).any():
        raise fail(p, "expected finite marker coordinates, got infinite values")
    frames = data[:, 0]
    check_frame_numbers(p, frames, start + 1, "Frame#")
    if n_frames is not None and n_frames != len(data):
        raise fail(p, f"expected {n_frames} rows (NumFrames), got {len(data)}")
    # (F, 3m) -> (F, m, 3)
    pos = data[:, 2:].reshape(len(data), n_markers, 3) * UNIT_SCALE[key]
    try:
        return Take(tuple(labels), pos, rate, first_frame=int(frames[0]), source=str(p))
    except RecordError as exc:
        raise fail(p, str(exc)) from None
