"""OptiTrack Motive CSV exports (read): the labelled markers of a take.

Motive lays an export out as (OptiTrack's "Data Export: CSV" page; Format Version 1.0 to 1.25)::

    Format Version,1.23,Take Name,Face,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,...,Length Units,Meters,...
    <blank>
    ,Type,Marker,Marker,Marker,Rigid Body,...
    ,Name,Face:Chin,Face:Chin,Face:Chin,Head,...
    ,ID,1,1,1,2,...
    ,Parent,...                                  (Format Version 1.25 and later)
    ,,Position,Position,Position,Rotation,...
    Frame,Time (Seconds),X,Y,Z,X,...
    0,0.000000,0.012345,1.512345,0.034567,...

The first line holds the export settings as name, value pairs; the rows between the blank line
and the ``Frame`` row name each column's type, asset or marker name and ID (their row names stand
in the first or second cell, or are left out by older versions, which give Type, Name and ID in
that order); the row just above ``Frame`` says what each column holds. An empty cell is a
missing sample.

mimika reads the **labelled markers**: columns of type ``Marker`` holding ``Position`` X, Y, Z,
whose name is not ``Unlabeled ...``. Rigid bodies, bones, skeletons, their solved marker
constraints (``Rigid Body Marker``, ``Bone Marker``) and unlabelled markers are left out. The
rate is ``Export Frame Rate`` (else ``Capture Frame Rate``, else the time column); the length
unit is ``Length Units`` (Meters, Centimeters, Millimeters); the first frame is the first
``Frame`` (Motive numbers from 0).
"""

from __future__ import annotations

import csv
import operator
import os
import warnings
from pathlib import Path

import numpy as np

from mimika.engine.records import Take
from mimika.errors import MimikaWarning, RecordError
from mimika.io._takecheck import check_frame_numbers, check_labels, fail, subject_labels, unit_scale
from mimika.io._csvtext import numbers, rate_from_times, read_text

__all__ = ["read_motive_csv", "is_motive_csv", "describe_motive_csv"]

#: ``Length Units`` values and their factor to mm.
_LENGTH_UNITS = {"meters": 1000.0, "centimeters": 10.0, "millimeters": 1.0}
_ROW_NAMES = ("type", "name", "id", "parent")
_MARKER_TYPES = {"marker"}
#: The ``Frame`` row is looked for within this many lines.
_HEAD_LINES = 64
#: The export settings the reader uses or describes (first line).
_SETTINGS = ("Format Version", "Take Name", "Capture Start Time", "Capture Frame Rate", "Export Frame Rate",
             "Total Exported Frames", "Length Units", "Coordinate Space")
#: What the reader leaves out, by column type (lower case), as describe_motive_csv counts it.
_LEFT_OUT = {"rigid body": ("rigid body", "rigid bodies"),
             "rigid body marker": ("rigid-body marker constraint", "rigid-body marker constraints"),
             "bone": ("bone", "bones"), "bone marker": ("bone marker constraint", "bone marker constraints")}


def _cell(row: list[str], j: int) -> str:
    """Cell ``j`` of a header row, stripped; "" past the row's end (Motive pads unevenly)."""
    return row[j].strip() if j < len(row) else ""


def _labelled(kind: str, name: str) -> bool:
    """A column of a labelled marker: type ``Marker`` (lower case ``kind``), named, not ``Unlabeled``."""
    return kind in _MARKER_TYPES and bool(name) and not name.lower().startswith("unlabeled")


def is_motive_csv(head: str) -> bool:
    """True when ``head`` (the start of a text file) is a Motive export with its header."""
    return head.lstrip("\ufeff").startswith("Format Version,")


def _settings(cells: list[str]) -> dict[str, str]:
    """The first line's settings that the reader uses: ``{"Length Units": "Meters", ...}``.

    Each is the cell after its name, wherever the name stands: a Take Name or Take Notes with an
    unquoted comma shifts every later pair by a cell, so counting pairs from the start would
    read ``Length Units`` as a value and lose the unit.
    """
    cells = [c.strip() for c in cells]
    found: dict[str, str] = {}
    for k, c in enumerate(cells):
        if c in _SETTINGS and c not in found:
            found[c] = cells[k + 1] if k + 1 < len(cells) else ""
    return found


def _scale(p: Path, settings: dict[str, str], override: str | None) -> float:
    if override is not None:
        return unit_scale(p, None, override)
    unit = settings.get("Length Units", "").strip().lower()
    if not unit:
        warnings.warn(f"{p}: the export settings give no Length Units; taking metres (Motive's unit)",
                      MimikaWarning, stacklevel=4)
        return 1000.0
    if unit not in _LENGTH_UNITS:
        raise fail(p, f"line 1: expected Length Units one of {sorted(u.title() for u in _LENGTH_UNITS)}, got "
                      f"{settings['Length Units']!r}")
    return _LENGTH_UNITS[unit]


def _rate(p: Path, settings: dict[str, str]) -> float | None:
    for key in ("Export Frame Rate", "Capture Frame Rate"):
        text = settings.get(key, "").strip()
        if text:
            try:
                rate = float(text)
            except ValueError:
                raise fail(p, f"line 1: expected {key} in Hz, got {text!r}") from None
            if not np.isfinite(rate) or rate <= 0:
                raise fail(p, f"line 1: expected a positive {key} in Hz, got {text!r}")
            return rate
    return None


def _header_rows(p: Path, rows: list[list[str]]) -> dict[str, list[str]]:
    """The Type, Name, ID (and Parent) rows by name, from the rows between the blank line and
    the component row; a row's name stands in its first or second cell, or rows come in order."""
    named: dict[str, list[str]] = {}
    for row in rows:
        key = next((c.strip().lower() for c in row[:2] if c.strip()), "")
        if key in _ROW_NAMES:
            named[key] = row
    if not named and len(rows) >= 3:  # Format Version 1.0 names no row
        named = dict(zip(_ROW_NAMES, rows))
    missing = [k.title() for k in ("type", "name") if k not in named]
    if missing:
        raise fail(p, f"expected Type and Name rows above the Frame row (Motive's header), got none for "
                      f"{' and '.join(missing)}")
    return named


def _markers(p: Path, named: dict[str, list[str]], components: list[str], axes: list[str], first_line: int):
    """``(labels, columns (m, 3))`` of the labelled markers' Position X, Y, Z columns."""
    width = len(axes)
    found: dict[str, dict[str, int]] = {}
    for j in range(2, width):
        name = _cell(named["name"], j)
        if not _labelled(_cell(named["type"], j).lower(), name) or _cell(components, j).lower() != "position":
            continue
        axis = _cell(axes, j).upper()
        slots = found.setdefault(name, {})
        if axis not in ("X", "Y", "Z") or axis in slots:
            raise fail(p, f"line {first_line}, column {j + 1}: expected Position X, Y and Z once each for marker "
                          f"{name!r}, got {_cell(axes, j)!r}" + (" again" if axis in slots else ""))
        slots[axis] = j
    if not found:
        kinds = sorted({_cell(named["type"], j) for j in range(2, width)} - {""})
        raise fail(p, f"expected labelled markers (Type 'Marker', Position X, Y, Z), got columns of type "
                      f"{kinds or 'none'}: label the markers in Motive before the export")
    short = [name for name, slots in found.items() if len(slots) != 3]
    if short:
        raise fail(p, f"line {first_line}: expected Position X, Y and Z for every marker, got {short[0]!r} with "
                      f"{sorted(found[short[0]])}")
    labels = check_labels(p, subject_labels(list(found)))
    cols = np.array([[slots["X"], slots["Y"], slots["Z"]] for slots in found.values()], dtype=np.int64)
    return labels, cols


def _header(p: Path, text: str):
    """``(lines, frame_row, settings, named rows, component row, axes)`` of a Motive export's
    ``text`` (all of it, or its first ``_HEAD_LINES`` lines): its lines, the index of the
    ``Frame`` row, the export settings, the Type/Name/ID(/Parent) rows by name, the row saying
    what each column holds, and the ``Frame`` row padded or cut to the header's width (its
    length is that width)."""
    if not is_motive_csv(text[:64]):
        raise fail(p, f"expected a Motive CSV export starting 'Format Version,', got {text[:40]!r}")
    lines = text.split("\n")
    frame_row = next((i for i, ln in enumerate(lines[:_HEAD_LINES]) if ln.split(",", 1)[0].strip().lower() == "frame"),
                     None)
    if frame_row is None:
        raise fail(p, f"expected a 'Frame,Time (Seconds),X,Y,Z,...' row within the first {_HEAD_LINES} lines (Motive's "
                      "header), got none")
    try:  # a quoted cell over several lines (Take Notes) is one row: the Frame row is the last
        head = list(csv.reader(lines[: frame_row + 1]))
    except csv.Error as exc:
        raise fail(p, f"lines 1-{frame_row + 1}: expected Motive's header rows, got a cell CSV cannot read: {exc}") \
            from None
    settings = _settings(head[0])
    axes = [c.strip() for c in head[-1]]
    if len(axes) < 2 or not axes[1].lower().startswith("time"):
        raise fail(p, f"line {frame_row + 1}: expected 'Frame,Time (Seconds),...', got {lines[frame_row][:60]!r}")
    between = [row for row in head[1:-1] if any(c.strip() for c in row)]
    # The header's width: its last named cell in any header row. Motive pads rows with trailing
    # commas, and a last column of Mean Marker Error or Marker Quality has no axis in the Frame row.
    ncols = max(max((j + 1 for j, c in enumerate(row) if c.strip()), default=0) for row in [*between, axes])
    axes = (axes + [""] * ncols)[:ncols]
    if len(between) < 2:
        raise fail(p, f"expected the Type, Name and ID rows and a Position/Rotation row above line {frame_row + 1}, "
                      f"got {len(between)} rows")
    named = _header_rows(p, between[:-1])
    return lines, frame_row, settings, named, between[-1], axes


def read_motive_csv(path: str | os.PathLike, *, units: str | None = None) -> Take:
    """Read the labelled markers of a Motive CSV export into a Take (mm, NaN gaps).

    Parameters
    ----------
    path : path-like
    units : {"mm", "cm", "m"}, optional
        The file's true length unit, overriding ``Length Units``.

    Returns
    -------
    Take
        One marker per labelled ``Marker`` (subject prefixes stripped as every reader does),
        rate from the export settings, ``first_frame`` the first ``Frame``.

    Raises
    ------
    TakeFormatError
        No export settings line, no ``Frame`` row, no labelled marker, a marker without all of
        X, Y and Z, rows shorter than the ``Frame`` row, non-numeric cells, frame numbers that
        are not consecutive, a time column that disagrees with the rate, fewer or more rows
        than ``Total Exported Frames``.
    """
    p = Path(path)
    lines, frame_row, settings, named, components, axes = _header(p, read_text(p))
    ncols = len(axes)
    labels, cols = _markers(p, named, components, axes, frame_row + 1)
    scale = _scale(p, settings, units)

    start = frame_row + 1
    body = [ln.rstrip() for ln in lines[start:]]
    while body and not body[-1].strip(" ,"):
        body.pop()
    if not body:
        raise fail(p, "expected at least one row of marker data, got none")
    width = np.fromiter((ln.count(",") + 1 for ln in body), dtype=np.int64, count=len(body))
    short = np.flatnonzero(width < ncols)
    if short.size:
        j = int(short[0])
        raise fail(p, f"line {start + j + 1}: expected {ncols} cells like the Frame row, got {width[j]}")
    for j in np.flatnonzero(width > ncols).tolist():
        if body[j].split(",", ncols)[ncols].replace(",", "").strip():
            raise fail(p, f"line {start + j + 1}: expected {ncols} cells like the Frame row, got {width[j]}")
    # Only Frame, Time and the labelled markers' cells are parsed: an export can hold thousands of
    # unlabelled markers' columns, and those rows are cut to the columns read before any parsing.
    used = [0, 1, *cols.ravel().tolist()]
    pick = operator.itemgetter(*used)
    cut = max(used) + 1
    kept = "\n".join([",".join(pick(ln.split(",", cut))) for ln in body])
    data = numbers(p, kept, len(used), start + 1, columns=[j + 1 for j in used])
    frames = data[:, 0]
    check_frame_numbers(p, frames, start + 1)
    total = settings.get("Total Exported Frames", "").strip()
    if total.isdigit() and int(total) != len(data):
        raise fail(p, f"expected {total} rows (Total Exported Frames), got {len(data)}: a cut-off export?")
    times = data[:, 1]
    rate = _rate(p, settings)
    if rate is None:
        rate = rate_from_times(p, times, 6)
    elif len(times) > 1:
        if np.isnan(times).any():
            raise fail(p, "expected a time in every Time (Seconds) cell, got empty cells")
        off = np.abs(times - times[0] - np.arange(len(times)) / rate)
        k = int(np.argmax(off))
        if off[k] > 0.25 / rate:
            raise fail(p, f"line {start + k + 1}: expected Time (Seconds) {times[0] + k / rate:.6f} at "
                          f"{rate:g} Hz (Export Frame Rate), got {times[k]:.6f}")
    pos = data[:, 2:].reshape(len(data), len(labels), 3) * scale
    try:
        return Take(labels, pos, rate, first_frame=int(frames[0]), source=str(p))
    except RecordError as exc:
        raise fail(p, str(exc)) from None


def describe_motive_csv(path: str | os.PathLike) -> dict:
    """What a Motive export says of itself and what :func:`read_motive_csv` leaves out of it (for
    ``mimika info``): ``format_version``, ``take_name``, ``capture_start_time``,
    ``length_units``, ``coordinate_space`` (each the export setting's text, "" when absent),
    ``capture_rate`` and ``export_rate`` (Hz, None when absent or not a number), and
    ``left_out``: what is not read, as ``"2 unlabelled markers"``, ``"1 rigid body"``, ``"3
    rigid-body marker constraints"``, bones, bone marker constraints or other column types,
    each asset or marker counted once."""
    p = Path(path)
    _, _, settings, named, components, axes = _header(p, read_text(p, _HEAD_LINES))
    seen: dict[str, set] = {}
    for j in range(2, len(axes)):
        kind, name = _cell(named["type"], j).lower(), _cell(named["name"], j)
        if _labelled(kind, name):
            continue  # read (its quality columns, if any, are not a kind apart)
        if kind in _MARKER_TYPES:
            what = ("unlabelled marker", "unlabelled markers")
        else:
            t = _cell(named["type"], j) or "untyped"
            what = _LEFT_OUT.get(kind, (f"{t} asset", f"{t} assets"))
        seen.setdefault(what, set()).add(name or j)
    keys = {"format_version": "Format Version", "take_name": "Take Name", "capture_start_time": "Capture Start Time",
            "length_units": "Length Units", "coordinate_space": "Coordinate Space"}
    out: dict = {k: settings.get(v, "") for k, v in keys.items()}
    for k, v in (("capture_rate", "Capture Frame Rate"), ("export_rate", "Export Frame Rate")):
        try:
            out[k] = float(settings.get(v, ""))
        except ValueError:
            out[k] = None
    out["left_out"] = [f"{len(v)} {one if len(v) == 1 else many}" for (one, many), v in seen.items()]
    return out

