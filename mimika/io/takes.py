"""One entry point for marker takes: :func:`read_take` and :func:`write_take`.

Reading picks the format from the file's first bytes (C3D key byte, ``PathFileType``,
``Trajectories``, ``Format Version,``, ``Frame,``) and falls back to the suffix, so a C3D named ``.csv`` still reads;
a file whose content matches no format goes to the reader its suffix names, which then says
what it expected and what came. Writing picks the format from the suffix.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mimika._atomic import check_not_input
from mimika.engine.records import Take
from mimika.errors import OutputError, TakeFormatError
from mimika.io.c3d import read_c3d, write_c3d
from mimika.io.csvtake import is_vicon_csv, read_csv, write_csv
from mimika.io.motive import is_motive_csv, read_motive_csv
from mimika.io.trc import read_trc

__all__ = ["read_take", "write_take", "sniff_take", "check_take_output", "TAKE_SUFFIXES", "MAX_TAKE_COORDINATE_MM"]

#: Suffixes :func:`read_take` knows, and the formats they name.
TAKE_SUFFIXES = {".c3d": "c3d", ".csv": "csv", ".trc": "trc"}
_WRITERS = {".c3d": write_c3d, ".csv": write_csv}
_READERS = {"c3d": read_c3d, "csv": read_csv, "vicon": read_csv, "motive": read_motive_csv, "trc": read_trc}


def sniff_take(path: str | os.PathLike) -> str | None:
    """The format a file's first bytes show: ``"c3d"``, ``"trc"``, ``"vicon"``, ``"motive"``, ``"csv"`` or None."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if len(head) >= 2 and head[1] == 0x50 and head[0] >= 2:
        # A C3D header: parameter block number, then the key byte 0x50 ('P').
        if not head[:12].lstrip(b"\xef\xbb\xbf").startswith(b"PathFileType"):
            return "c3d"
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff")
    if text.startswith("PathFileType"):
        return "trc"
    if is_vicon_csv(text):
        return "vicon"
    if is_motive_csv(text):
        return "motive"
    if text[:6].lower() == "frame,":
        return "csv"
    return None


#: A marker coordinate in a take lies within this of the origin (mm): a capture volume is metres
#: across. A marker at 1e30 mm rendered and exported with exit 0; in a C3D's float32 past 3e38 it
#: is infinite. Farther is a damaged file or a wrong unit, refused by every reader.
MAX_TAKE_COORDINATE_MM = 1e6


def read_take(path: str | os.PathLike, *, units: str | None = None) -> Take:
    """Read a marker take (C3D, CSV, Vicon or Motive CSV, TRC) into a :class:`~mimika.engine.Take`.

    Parameters
    ----------
    path : path-like
    units : {"mm", "cm", "m"}, optional
        The file's true length unit, overriding what the file says (``POINT:UNITS``, the
        Vicon units row, Motive ``Length Units``, TRC ``Units``; the wide CSV says nothing and is
        taken as mm).

    Returns
    -------
    Take
        Positions ``(F, m, 3) float64`` in mm, NaN where a sample is missing.

    Raises
    ------
    TakeFormatError
        The file is of no known format, or its reader refuses it (one line: expected vs got).
    """
    p = Path(path)
    if p.is_dir():
        raise TakeFormatError(f"{p}: expected a marker take file, got a directory")
    fmt = sniff_take(p)
    if fmt is None:
        fmt = TAKE_SUFFIXES.get(p.suffix.lower())
    if fmt is None:
        raise TakeFormatError(
            f"{p}: expected a marker take (.c3d, .csv, .trc), got suffix {p.suffix!r} and content of no known format"
        )
    if units is not None and not isinstance(units, str):
        raise TakeFormatError(f"units must be one of 'mm', 'cm', 'm', got {units!r}")
    take = _READERS[fmt](p, units=units)
    reach = np.abs(np.nan_to_num(take.positions, nan=0.0)).max(axis=2)  # (F, m): each sample's farthest coordinate
    if reach.size and reach.max() > MAX_TAKE_COORDINATE_MM:
        f, j = np.unravel_index(int(np.argmax(reach)), reach.shape)
        far = float(reach[f, j])
        raise TakeFormatError(f"{p}: expected marker coordinates within {MAX_TAKE_COORDINATE_MM:g} mm of the origin (a "
                              f"kilometre; wrong units?), got {far:.3g} mm at marker {take.labels[j]!r}, file frame "
                              f"{take.first_frame + int(f)}")
    return take


def check_take_output(path: str | os.PathLike) -> None:
    """Raise :class:`OutputError` unless ``path`` names a take format mimika writes (.c3d, .csv):
    for commands that check their outputs before the work."""
    p = Path(path)
    if p.suffix.lower() not in _WRITERS:
        raise OutputError(f"{p}: expected an output suffix among {sorted(_WRITERS)}, got {p.suffix!r}")


def write_take(take: Take, path: str | os.PathLike, *, extras=None) -> Path:
    """Write a take by suffix (``.c3d`` float C3D in mm, ``.csv`` wide CSV), atomically.

    Refuses to overwrite ``take.source`` (the file the take was read from). ``extras``
    (:func:`mimika.io.c3d.read_c3d_extras` of a source C3D) goes into a C3D output: its events,
    and its analog channels when they fit the take's frames; a CSV has no place for them.
    """
    p = Path(path)
    check_take_output(p)
    check_not_input(p, [take.source])
    if extras is not None and p.suffix.lower() == ".c3d":
        return write_c3d(take, p, extras=extras)
    return _WRITERS[p.suffix.lower()](take, p)
