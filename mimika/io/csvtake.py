"""Marker takes as CSV: the simple wide form (read and write) and Vicon Nexus exports (read);
OptiTrack Motive exports are read by :mod:`mimika.io.motive`.

The simple wide form (``samples/animface/*.csv``)::

    Frame,Time_s,ForeHead_M_X,ForeHead_M_Y,ForeHead_M_Z,...
    1,0.000000,137.0183,840.8521,35.4293,...

The rate comes from ``Time_s``; ``Frame`` gives the first frame; values are mm; an empty cell
or ``NaN`` is a gap (a missing sample is NaN in all three coordinates).

A Vicon Nexus trajectory export::

    Trajectories
    100
    ,,Subject:LFHD,,,Subject:RFHD,,
    Frame,Sub Frame,X,Y,Z,X,Y,Z
    ,,mm,mm,mm,mm,mm,mm
    1,0,12.3,45.6,78.9,,,

The second line is the rate, the label row names each marker once on its X column (a
``Subject:`` prefix is stripped), the units row says ``mm``, ``cm`` or ``m``, and the block ends
at a blank line or at the end of the file.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from mimika._atomic import atomic_open
from mimika.engine.records import Take
from mimika.errors import ExportError, RecordError, TakeFormatError
from mimika.io._csvtext import is_number_text, numbers, rate_from_times, read_text
from mimika.io._takecheck import check_frame_numbers, check_labels, fail, file_unit, subject_labels, unit_scale
from mimika.io.motive import is_motive_csv, read_motive_csv

__all__ = ["read_csv", "read_vicon_csv", "write_csv", "is_vicon_csv", "check_csv_frames", "csv_frames_problem", "MAX_CSV_FRAME"]



def _triples(path, names: list[str], suffix_ok) -> list[str]:
    if len(names) == 0 or len(names) % 3:
        raise fail(path, f"expected X, Y, Z columns for each marker, got {len(names)} coordinate columns")
    labels = []
    for k in range(0, len(names), 3):
        lab = suffix_ok(names[k : k + 3], k)
        labels.append(lab)
    return labels


def _take(path, labels, pos, rate, first, residuals=None) -> Take:
    try:
        return Take(labels, pos, rate, first_frame=first, residuals=residuals, source=str(path))
    except RecordError as exc:
        raise fail(path, str(exc)) from None


def is_vicon_csv(head: str) -> bool:
    """True when ``head`` (the first lines of a file) looks like a Vicon Nexus export."""
    first = [ln.split(",")[0].strip().lower() for ln in head.splitlines()[:200]]
    return "trajectories" in first or (bool(first) and first[0] in {"devices", "trajectories", "model outputs"})


def read_csv(path: str | os.PathLike, *, units: str | None = None) -> Take:
    """Read a marker CSV (the simple wide form, a Vicon Nexus or a Motive export) into a Take.

    Parameters
    ----------
    path : path-like
    units : {"mm", "cm", "m"}, optional
        The file's true units where it says none or the wrong ones (the wide form has none:
        mm is assumed).

    Returns
    -------
    Take
        ``positions (F, m, 3) float64`` mm with NaN gaps; ``rate`` from ``Time_s`` (or the
        Vicon rate line); ``first_frame`` the first ``Frame`` value.
    """
    p = Path(path)
    text = read_text(p)
    if is_vicon_csv(text[:65536]):
        return _read_vicon(p, text, units)
    if is_motive_csv(text):
        return read_motive_csv(p, units=units)
    lines = text.split("\n", 1)
    header = [c.strip() for c in lines[0].strip().lstrip("\ufeff").split(",")]
    if len(header) >= 2 and header[0].lower() == "frame" and header[1].lower() == "time (seconds)":
        raise fail(p, "expected a Motive export with its header rows (Format Version, Type, Name, ID), got only the "
                      "'Frame,Time (Seconds)' row: export again with Header Information on")
    if len(header) < 2 or header[0].lower() != "frame" or header[1].lower() not in {"time_s", "time"}:
        raise fail(p, f"expected a CSV header starting 'Frame,Time_s,<label>_X,...', got {lines[0][:60]!r}")

    def label_of(names, k):
        stems = []
        for axis, name in zip("XYZ", names):
            stem, _, ax = name.rpartition("_")
            if ax.upper() != axis or not stem:
                raise fail(p, f"header column {k + 3 + len(stems)}: expected <label>_{axis}, got {name!r}")
            stems.append(stem)
        if len(set(stems)) != 1:
            raise fail(p, f"header columns {k + 3}-{k + 5}: expected one label's X, Y, Z, got {names}")
        return stems[0]

    labels = check_labels(p, subject_labels(_triples(p, header[2:], label_of)))
    body = lines[1] if len(lines) > 1 else ""
    data = numbers(p, body, len(header), 2)
    frames = data[:, 0]
    check_frame_numbers(p, frames, 2)
    second = body.split("\n", 2)[1] if body.count("\n") >= 1 else ""
    cells = second.split(",")
    decimals = len(cells[1].strip().partition(".")[2]) if len(cells) > 1 else 6
    rate = rate_from_times(p, data[:, 1], decimals)
    # (F, 3m) -> (F, m, 3)
    pos = data[:, 2:].reshape(len(data), len(labels), 3) * unit_scale(p, None, units)
    return _take(p, labels, pos, rate, int(frames[0]))


def _read_vicon(p: Path, text: str, units: str | None) -> Take:
    lines = text.split("\n")
    heads = [i for i, ln in enumerate(lines) if ln.split(",")[0].strip().lower() == "trajectories"]
    if not heads:
        raise fail(p, "expected a 'Trajectories' block in the Vicon export, got none")
    i = heads[0]
    if i + 4 >= len(lines):
        raise fail(p, "truncated Vicon export: expected rate, label, Frame and units rows after 'Trajectories'")
    try:
        rate = float(lines[i + 1].split(",")[0])
    except ValueError:
        raise fail(p, f"line {i + 2}: expected the Trajectories rate in Hz, got {lines[i + 1][:40]!r}") from None
    if not np.isfinite(rate) or rate <= 0:
        raise fail(p, f"line {i + 2}: expected a positive rate in Hz, got {rate}")
    label_row = lines[i + 2].split(",")
    cols = [c.strip().lower() for c in lines[i + 3].split(",")]
    unit_row = [c.strip() for c in lines[i + 4].split(",")]
    if cols[:2] != ["frame", "sub frame"]:
        raise fail(p, f"line {i + 4}: expected 'Frame,Sub Frame,X,Y,Z,...', got {lines[i + 3][:60]!r}")
    while cols and cols[-1] == "":
        cols.pop()
    ncols = len(cols)

    def label_of(names, k):
        if [n.upper() for n in names] != ["X", "Y", "Z"]:
            raise fail(p, f"line {i + 4}, columns {k + 3}-{k + 5}: expected X, Y, Z, got {names}")
        cell = label_row[k + 2].strip() if k + 2 < len(label_row) else ""
        return cell

    labels = check_labels(p, subject_labels(_triples(p, [c.upper() for c in cols[2:]], label_of)))
    if unit_row[0] and is_number_text(unit_row[0]):  # Nexus writes ",,mm,mm,mm"; a frame number is data
        raise fail(p, f"line {i + 5}: expected the units row (',,mm,mm,mm,...') under 'Frame,Sub Frame,X,Y,Z', "
                      f"got a data row {lines[i + 4][:40]!r}")
    units_found = {file_unit(u) for u in unit_row[2:ncols] if u}  # "m" and "Meters" are one unit
    if len(units_found) > 1:
        raise fail(p, f"line {i + 5}: expected one length unit for every column, got {sorted(units_found)}")
    scale = unit_scale(p, units_found.pop() if units_found else "mm", units)
    start = i + 5
    stop = next((j for j in range(start, len(lines)) if not lines[j].strip(" ,\t")), len(lines))
    block = [ln.rstrip() for ln in lines[start:stop]]
    # Nexus pads rows with trailing commas; cut every row to the header's width first.
    width = np.fromiter((ln.count(",") + 1 for ln in block), dtype=np.int64, count=len(block))
    short = np.flatnonzero(width < ncols)
    if short.size:
        j = int(short[0])
        raise fail(p, f"line {start + j + 1}: expected {ncols} cells like the Frame row, got {width[j]}")
    extra = np.flatnonzero(width > ncols)
    for j in extra:
        tail = block[j].split(",")[ncols:]
        if any(t.strip() for t in tail):
            raise fail(p, f"line {start + j + 1}: expected {ncols} cells like the Frame row, got {width[j]}")
        block[j] = ",".join(block[j].split(",")[:ncols])
    data = numbers(p, "\n".join(block), ncols, start + 1)
    frames = data[:, 0]
    after = next((j for j in range(stop, len(lines)) if lines[j].strip(" ,\t")), None)
    if after is not None and lines[after].lstrip()[:1].isdigit():  # another section starts with its name
        raise fail(p, f"line {after + 1}: expected the Trajectories rows to end at the blank line {stop + 1}, got more "
                      "rows after it")
    sub = np.nan_to_num(data[:, 1])
    if (sub != 0).any():
        raise fail(p, "expected one row per frame (Sub Frame 0), got sub-frames; export trajectories at the capture rate")
    check_frame_numbers(p, frames, start + 1)
    pos = data[:, 2:].reshape(len(data), len(labels), 3) * scale
    return _take(p, labels, pos, rate, int(frames[0]))


def read_vicon_csv(path: str | os.PathLike, *, units: str | None = None) -> Take:
    """Read the Trajectories block of a Vicon Nexus CSV export (see the module docstring)."""
    p = Path(path)
    return _read_vicon(p, read_text(p), units)


#: Largest frame number (either sign) a CSV take's ``Frame`` column reads back exactly: the readers
#: parse numbers as float64, whose integers are exact up to 2**53.
MAX_CSV_FRAME = 2**53


def csv_frames_problem(first_frame: int, n_frames: int) -> str | None:
    """Why frames ``first_frame .. first_frame + n_frames - 1`` would not read back from a CSV
    take (numbers beyond +-``MAX_CSV_FRAME``), or None when they would."""
    last = first_frame + n_frames - 1
    if max(abs(first_frame), abs(last)) > MAX_CSV_FRAME:
        return f"CSV frame numbers must lie within +-{MAX_CSV_FRAME} (2**53, to read back exactly), got {first_frame}..{last}"
    return None


def check_csv_frames(first_frame: int, n_frames: int) -> None:
    """Raise :class:`TakeFormatError` unless the frames read back from a CSV take
    (:func:`csv_frames_problem`): for commands that check before the work what they will write."""
    problem = csv_frames_problem(first_frame, n_frames)
    if problem:
        raise TakeFormatError(problem)


def write_csv(take: Take, path: str | os.PathLike, *, decimals: int = 4) -> Path:
    """Write a take in the simple wide CSV form, atomically.

    Values in mm with ``decimals`` digits (4 by default: a round trip is exact to 5e-5 mm),
    ``Time_s`` with 9 (so the rate reads back as written, 239.76 Hz too), gaps as empty cells.
    A take of one frame is refused: the rate is read back from two times. Returns the written path.
    """
    p = Path(path)
    if take.n_frames < 2:
        raise ExportError(f"{p}: a CSV take needs at least 2 frames (its rate is read from Time_s), got "
                          f"{take.n_frames}; write a .c3d, which stores the rate")
    problem = csv_frames_problem(take.first_frame, take.n_frames)
    if problem:
        raise ExportError(f"{p}: {problem}")
    bad = [lab for lab in take.labels if any(c in lab for c in ',\n\r"')]
    if bad:
        raise ExportError(f"{p}: CSV labels must not hold commas, quotes or newlines, got {bad}")
    if decimals < 4:
        raise ExportError(f"decimals must be at least 4 to keep 1e-4 mm, got {decimals}")
    header = ",".join(["Frame", "Time_s"] + [f"{lab}_{ax}" for lab in take.labels for ax in "XYZ"])
    # (F, m, 3) -> (F, 3m), one savetxt call for the whole block
    block = np.column_stack([take.frames.astype(np.float64), take.times, take.positions.reshape(take.n_frames, -1)])
    fmt = ["%d", "%.9f"] + [f"%.{decimals}f"] * (3 * take.n_markers)
    buf = io.StringIO()
    np.savetxt(buf, block, fmt=fmt, delimiter=",")
    body = buf.getvalue().replace("nan", "")
    with atomic_open(p, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(header + "\n")
        fh.write(body)
    return p
