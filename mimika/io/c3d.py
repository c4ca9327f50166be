"""C3D marker files in and out of :class:`~mimika.engine.Take` records, through ezc3d.

Reading checks the 512-byte header and the parameter section itself (a few ``struct`` reads)
*before* ezc3d sees the file, so a corrupted or truncated file is refused with one line instead
of a crash or a huge allocation; ezc3d then reads the whole point block at once.

Conventions (CONVENTIONS.md): positions in mm (``POINT:UNITS`` ``m``/``cm``/``mm`` converted),
``Take.first_frame`` is the header's 1-based first frame as stored in the file (ezc3d reports
it 0-based; a ``TRIAL:ACTUAL_START_FIELD`` that says otherwise gets a warning), a sample whose residual is negative or whose coordinates are NaN is missing: NaN in
all three coordinates and in the residual.
"""

from __future__ import annotations

import math
import os
import struct
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import ezc3d
import numpy as np

from mimika._atomic import atomic_path
from mimika.engine._checks import freeze_arrays
from mimika.engine._readonly import read_only
from mimika.engine.records import Take
from mimika.errors import MimikaWarning, OutputError, RecordError, TakeFormatError
from mimika.io._takecheck import UNIT_SCALE, check_labels, fail, file_unit, subject_labels

__all__ = ["read_c3d", "write_c3d", "C3DLayout", "C3DExtras", "read_c3d_extras", "check_c3d", "check_c3d_frames",
           "c3d_frames_problem", "UNIT_SCALE"]

#: ``|POINT:SCALE|`` that :func:`write_c3d` writes: the residual's step in mm (float storage
#: does not scale the coordinates).
WRITE_SCALE = 0.1

_BLOCK = 512
_PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
#: Parameters that ezc3d reads by name: (group, name) -> (allowed types, least count).
#: ezc3d aborts the process on a type it does not expect, so these are checked first.
_TYPES: dict[tuple[str, str], tuple[tuple[int, ...], int]] = {
    ("POINT", "USED"): ((2,), 1),
    ("POINT", "FRAMES"): ((2,), 1),
    ("POINT", "SCALE"): ((4,), 1),
    ("POINT", "RATE"): ((4,), 1),
    ("POINT", "DATA_START"): ((2,), 1),
    ("POINT", "LABELS"): ((-1,), 0),
    ("POINT", "DESCRIPTIONS"): ((-1,), 0),
    ("POINT", "UNITS"): ((-1,), 0),
    ("ANALOG", "USED"): ((2,), 1),
    ("ANALOG", "RATE"): ((4,), 1),
    ("ANALOG", "SCALE"): ((4,), 0),
    ("ANALOG", "OFFSET"): ((2,), 0),
    ("ANALOG", "GEN_SCALE"): ((4,), 1),
    ("ANALOG", "LABELS"): ((-1,), 0),
    ("ANALOG", "DESCRIPTIONS"): ((-1,), 0),
    ("ANALOG", "UNITS"): ((-1,), 0),
    ("ANALOG", "FORMAT"): ((-1,), 0),
    ("ANALOG", "BITS"): ((2,), 0),
    ("FORCE_PLATFORM", "USED"): ((2,), 1),
    ("FORCE_PLATFORM", "TYPE"): ((2,), 0),
    ("FORCE_PLATFORM", "ZERO"): ((2,), 0),
    ("FORCE_PLATFORM", "CORNERS"): ((4,), 0),
    ("FORCE_PLATFORM", "ORIGIN"): ((4,), 0),
    ("FORCE_PLATFORM", "CHANNEL"): ((2,), 0),
    ("FORCE_PLATFORM", "CAL_MATRIX"): ((4,), 0),
    ("ROTATION", "USED"): ((2,), 1),
    ("ROTATION", "RATE"): ((4,), 1),
    ("ROTATION", "DATA_START"): ((2,), 1),
    ("ROTATION", "RATIO"): ((2,), 1),
    ("TRIAL", "ACTUAL_START_FIELD"): ((2, 4), 2),  # float as ezc3d's Python writes them (add_parameter)
    ("TRIAL", "ACTUAL_END_FIELD"): ((2, 4), 2),
}
_TYPE_NAMES = {-1: "char", 1: "byte", 2: "int16", 4: "float"}


@dataclass(frozen=True, slots=True)
class C3DLayout:
    """What a C3D file's header and parameter section claim, after :func:`check_c3d`.

    Attributes
    ----------
    points : int
        Number of 3D points per frame (the larger of the header and ``POINT:USED``).
    frames : int
        Number of frames the data block holds (checked against the file size).
    first_frame : int
        The header's first frame, 1-based as stored.
    float_storage : bool
        True where ``POINT:SCALE`` is negative (4-byte floats), False for 2-byte integers.
    processor : str
        ``"Intel"``, ``"DEC"`` or ``"MIPS"`` (the byte order of the file).
    data_offset : int
        Byte offset of the first frame.
    frame_words : int
        Words (2 or 4 bytes each) per frame, points and analog samples together.
    point_scale : float
        ``POINT:SCALE`` (the header's value where the parameter is absent).
    rate : float
        ``POINT:RATE`` in Hz (the header's frame rate where the parameter is absent).
    trial_first_frame : int or None
        ``TRIAL:ACTUAL_START_FIELD`` as a frame number (its two 16-bit words), None without it.
    """

    points: int
    frames: int
    first_frame: int
    float_storage: bool
    processor: str
    data_offset: int = 0
    frame_words: int = 0
    point_scale: float = -1.0
    rate: float = 0.0
    trial_first_frame: int | None = None


def _params(buf: bytes, start: int, end: int, endian: str, dec: bool, path) -> dict[tuple[str, str], list]:
    """Walk the parameter section ``buf[start:end]``, check every record; return the values.

    Every record (group or parameter) must lie inside the section and end where the next one
    starts: name, link, type, dimensions, data and description. The walk moves forward, so it
    ends in at most ``(end - start) / 2`` steps whatever the bytes say. Returns
    ``(group, name) -> list of numbers`` for the numeric parameters in ``_TYPES`` (the ``TRIAL``
    fields as ``[frame]``, their two 16-bit words joined), and
    ``("ANALOG", "SCALE*")``/``("ANALOG", "OFFSET*")``: ``[values]`` that ``SCALE``, ``SCALE2``, ...
    (``OFFSET``, ...) hold together, ``[0]`` where absent (ezc3d reads one per analog channel);
    left out for a file with a ``SHADOW`` group (Motion Analysis), whose missing ones ezc3d fills.
    """
    groups: dict[int, str] = {}
    records: list[tuple[int, str, int, int, int]] = []  # gid, name, type, count, data offset
    pos = start
    while pos + 2 <= end:
        nchars, gid = struct.unpack_from("<bb", buf, pos)
        if nchars == 0:
            break
        n = abs(nchars)
        off_at = pos + 2 + n
        if off_at + 2 > end:
            raise fail(path, f"corrupted C3D parameter section: a record at byte {pos} runs past byte {end}")
        name = buf[pos + 2 : off_at].decode("latin-1").strip().upper()
        (nxt,) = struct.unpack_from(endian + "H", buf, off_at)
        stop = end if nxt == 0 else off_at + nxt
        if stop > end:
            raise fail(path, f"corrupted C3D parameter section: the link after {name!r} points past byte {end}")
        body = off_at + 2
        if gid == 0:
            raise fail(path, f"corrupted C3D parameter section: expected a group id for {name!r}, got 0")
        if gid < 0:
            if -gid in groups:
                raise fail(path, f"corrupted C3D parameter section: expected one group {-gid}, got {groups[-gid]!r} and {name!r}")
            groups[-gid] = name
            desc_at = body
        else:
            if body + 2 > stop:
                raise fail(path, f"corrupted C3D parameter {name!r}: expected a type and dimensions, got the record's end")
            typ, ndim = struct.unpack_from("<bB", buf, body)
            dims_end = body + 2 + ndim
            if typ not in _TYPE_NAMES or dims_end > stop:
                raise fail(path, f"corrupted C3D parameter {name!r}: expected type -1, 1, 2 or 4 with dimensions inside the record, got type {typ}, {ndim} dimensions")
            if typ == -1 and ndim == 0:
                # one character (a scalar), as the c3d package writes add_str(name, desc, "x"): ezc3d
                # 1.7.2 reads the first of no dimensions and dies of a segfault
                raise fail(path, f"unsupported C3D parameter {groups.get(gid, f'of group {gid}')}:{name}: a text value "
                                 f"without dimensions (one character), which ezc3d 1.7.2 cannot read")
            count = 1
            for d in buf[body + 2 : dims_end]:
                count *= d
            desc_at = dims_end + abs(typ) * count
            if desc_at > stop:
                raise fail(path, f"corrupted C3D parameter {name!r}: its {abs(typ) * count} data bytes run past the record's end at byte {stop}")
            records.append((gid, name, typ, count, dims_end))
        if desc_at + 1 > stop or (nxt != 0 and desc_at + 1 + buf[desc_at] != stop) or desc_at + 1 + buf[desc_at] > stop:
            raise fail(path, f"corrupted C3D parameter section: the record {name!r} does not end where the next one starts")
        if nxt == 0:
            break
        pos = stop
    values: dict[tuple[str, str], list] = {}
    analog_counts: dict[str, int] = {}
    for gid, name, typ, count, at in records:
        if gid not in groups:
            raise fail(path, f"corrupted C3D parameter section: parameter {name!r} belongs to group {gid}, which is not defined")
        key = (groups[gid], name)
        if key[0] == "ANALOG":
            analog_counts[name] = count
        if key not in _TYPES:
            continue
        types, least = _TYPES[key]
        if key == ("POINT", "FRAMES") and typ == 4:
            raise fail(path, "unsupported C3D: POINT:FRAMES is stored as a float, as some writers do for takes of "
                             "over 65535 frames, which ezc3d cannot read; export the take as CSV or TRC, or in "
                             "parts under 65536 frames")
        if typ not in types or count < least:
            want = " or ".join(_TYPE_NAMES[t] for t in types)
            raise fail(path, f"corrupted C3D parameter {key[0]}:{name}: expected {want} with at least {least} values, got {_TYPE_NAMES[typ]} with {count}")
        if typ == 2:
            # Counts above 32767 are stored as unsigned 16-bit values by most writers.
            values[key] = list(np.frombuffer(buf, endian + "u2", count, at).tolist())
        elif typ == 4 and key[0] == "TRIAL":  # two 16-bit words of a frame number, written as floats
            words = [_float(buf[at + 4 * i : at + 4 * i + 4], endian, dec=dec) for i in range(2)]
            if not all(math.isfinite(w) and w == int(w) and 0 <= w <= 0xFFFF for w in words):
                raise fail(path, f"corrupted C3D parameter {key[0]}:{name}: expected two whole numbers 0..65535 (a frame "
                                 f"number's 16-bit words), got {words}")
            values[key] = [int(w) for w in words]
        elif typ == 4:
            values[key] = [_float(buf[at + 4 * i : at + 4 * i + 4], endian, dec=dec) for i in range(min(count, 1))]
    for key in (("TRIAL", "ACTUAL_START_FIELD"), ("TRIAL", "ACTUAL_END_FIELD")):
        if key in values:  # a 32-bit frame number in two 16-bit words, low word first
            values[key] = [values[key][0] + (values[key][1] << 16)]
    if groups and ("POINT" not in groups.values()):
        raise fail(path, f"corrupted C3D parameter section: expected a POINT group, got groups {sorted(groups.values())}")
    # group ids may leave holes (1, 2, 4, 5, as the c3d package writes them): ezc3d pads them
    for series in ("SCALE", "OFFSET"):  # as ezc3d gathers them: SCALE, then SCALE2, SCALE3, ... while present
        if "SHADOW" in groups.values():
            break  # a Motion Analysis file: ezc3d gives its analogs default scales and offsets (checked: no crash)
        k, held = 2, analog_counts.get(series, 0)
        while f"{series}{k}" in analog_counts:
            held, k = held + analog_counts[f"{series}{k}"], k + 1
        values[("ANALOG", series + "*")] = [held]
    return values


def _float(raw: bytes, endian: str, *, dec: bool = False) -> float:
    """A stored float32 as the shortest decimal that rounds to it (59.94, not 59.939998626708984)."""
    if dec:
        # DEC (VAX F): the two 16-bit words swapped, exponent bias 2 higher than IEEE.
        swapped = raw[2:4] + raw[0:2]
        value = struct.unpack("<f", swapped)[0] / 4.0
    else:
        value = struct.unpack(endian + "f", raw)[0]
    return float(str(np.float32(value)))


def check_c3d(path: str | os.PathLike) -> C3DLayout:
    """Validate a C3D file's header and parameter section before any reader allocates.

    Checks the magic byte, the processor type, that the parameter section and the data block
    lie inside the file, and that ``points * frames * bytes per point`` (plus analog samples)
    fits in what the file holds.

    Returns
    -------
    C3DLayout

    Raises
    ------
    TakeFormatError
        A file that is not C3D, is truncated, or whose header claims sizes the file cannot hold.
    """
    p = Path(path)
    with open(p, "rb") as fh:
        buf = fh.read()
    return _check(buf, p)


def _check(buf: bytes, p: Path) -> C3DLayout:
    size = len(buf)
    if size < _BLOCK:
        if size >= 2 and buf[1] == 0x50:
            raise fail(p, f"truncated C3D: expected a 512-byte header, got {size} bytes")
        raise fail(p, f"not a C3D file: expected at least a 512-byte header, got {size} bytes")
    if buf[1] != 0x50:
        raise fail(p, f"not a C3D file: expected the key byte 0x50 at byte 2, got 0x{buf[1]:02x}")
    pblock = buf[0]
    if pblock < 2 or (pblock - 1) * _BLOCK + 4 > size:
        raise fail(p, f"corrupted C3D header: parameter block {pblock} lies outside the file of {size} bytes")
    pstart = (pblock - 1) * _BLOCK
    nblocks, proc = buf[pstart + 2], buf[pstart + 3]
    if proc - 83 not in (1, 2, 3):
        raise fail(p, f"corrupted C3D parameter section: expected processor type 84, 85 or 86, got {proc}")
    iend = ">" if proc == 86 else "<"
    points, analog, first, last = struct.unpack_from(iend + "4H", buf, 2)
    scale_raw = buf[12:16]
    (dstart,) = struct.unpack_from(iend + "H", buf, 16)
    if nblocks < 1:
        raise fail(p, f"corrupted C3D parameter section: expected at least 1 parameter block, got {nblocks}")
    pend = min(pstart + nblocks * _BLOCK, size)
    if dstart < pblock + 1 or (dstart - 1) * _BLOCK > size:
        raise fail(p, f"corrupted C3D header: data block {dstart} must follow the parameters (block {pblock}) inside the file of {size} bytes")
    params = _params(buf, pstart + 4, min(pend, (dstart - 1) * _BLOCK), iend, proc == 85, p)
    used = params.get(("POINT", "USED"), [points])[0]
    if used != points:
        raise fail(p, f"corrupted C3D header: it says {points} points, POINT:USED says {used}")
    n_points = points
    # POINT:SCALE decides the storage, as ezc3d and the c3d package read it; the header's copy
    # (its sign bit) only where the parameter is absent: a writer can have patched one of them
    header_scale = _float(scale_raw, iend, dec=proc == 85)
    scale = params.get(("POINT", "SCALE"), [header_scale])[0]
    negative = scale < 0 if ("POINT", "SCALE") in params else bool(np.signbit(header_scale))
    ratio = struct.unpack_from(iend + "H", buf, 18)[0]
    channels = params.get(("ANALOG", "USED"), [None])[0]
    if channels is not None and channels * ratio != analog:
        raise fail(p, f"corrupted C3D header: {analog} analog samples per frame, but ANALOG:USED {channels} x {ratio} per frame")
    if analog and channels:
        # ezc3d 1.7.2 scales channel i by the i-th value of ANALOG:SCALE (SCALE2, ...) and offsets it by
        # the i-th of OFFSET without a bounds check: fewer values read memory past them (garbage
        # analogs), none kill the process (a segfault; the c3d package writes such files by default)
        for name in ("SCALE", "OFFSET"):
            held = params.get(("ANALOG", name + "*"), [channels])[0]
            if held < channels:
                raise fail(p, f"corrupted C3D parameter ANALOG:{name}: expected a value for each of the {channels} "
                              f"analog channels (ANALOG:USED), got {held}")
    if n_points == 0:
        raise fail(p, "expected at least one 3D point, got 0 (header and POINT:USED say 0 markers)")
    word = 4 if negative else 2
    frame_bytes = (4 * n_points + analog) * word
    available = (size - (dstart - 1) * _BLOCK) // frame_bytes
    header_frames = last - first + 1
    if last < first and last != 0xFFFF:
        raise fail(p, f"corrupted C3D header: last frame {last} comes before first frame {first}")
    claims = [("the header", header_frames)] if last != 0xFFFF else []
    raw_frames = params.get(("POINT", "FRAMES"))
    if raw_frames is not None:
        claims.append(("POINT:FRAMES", int(raw_frames[0])))
    for who, n in claims:
        if n > available:
            need = n * frame_bytes
            raise fail(
                p,
                f"truncated C3D: {who} claims {n} frames of {n_points} points ({need} bytes of data), "
                f"the file holds {size - (dstart - 1) * _BLOCK} bytes ({available} frames)",
            )
    frames = max((n for _, n in claims), default=available)
    _check_long_take(p, params, frames, available, frame_bytes, saturated=last == 0xFFFF or frames >= 0xFFFF)
    if frames < 1:
        raise fail(p, f"expected at least one frame, got {frames}")
    rate = params.get(("POINT", "RATE"), [_float(buf[20:24], iend, dec=proc == 85)])[0]
    analog_rate = params.get(("ANALOG", "RATE"), [None])[0]
    # ezc3d takes the samples per frame as int(ANALOG:RATE / POINT:RATE) of the float32 values (as
    # doubles): 1198.8 / 199.8 is 6.00000015 so, but 5.9999... from the decimals read here, and
    # 239.99 / 60 is 3 (it then reads the frames at the wrong stride)
    if analog and analog_rate is not None and rate > 0 and int(float(np.float32(analog_rate)) / float(np.float32(rate))) != ratio:
        raise fail(p, f"corrupted C3D: ANALOG:RATE {analog_rate:g} Hz is not the header's {ratio} analog samples per "
                      f"frame at {rate:g} Hz (ezc3d would read the frames at the wrong stride)")
    start = params.get(("TRIAL", "ACTUAL_START_FIELD"))
    return C3DLayout(
        n_points, frames, first, negative, _PROCESSORS[proc], (dstart - 1) * _BLOCK, 4 * n_points + analog,
        float(scale), float(rate), None if start is None else start[0],
    )


def _check_long_take(p: Path, params: dict, frames: int, available: int, frame_bytes: int, *, saturated: bool) -> None:
    """Refuse a take of more than 65535 frames, or with frame numbers above 65535, in one line.

    The header counts frames in 16 bits; such takes keep their 32-bit first and last frame in
    ``TRIAL:ACTUAL_START_FIELD``/``ACTUAL_END_FIELD`` (two 16-bit words each), or only in the size
    of the data block. ezc3d reads the first 65535 frames of them, so they would be cut short
    without a word.
    """
    start, end = params.get(("TRIAL", "ACTUAL_START_FIELD")), params.get(("TRIAL", "ACTUAL_END_FIELD"))
    if start is not None and end is not None:
        first32, last32 = start[0], end[0]
        if last32 - first32 + 1 > 0xFFFF or last32 > 0xFFFF:
            raise fail(p, f"unsupported C3D: TRIAL:ACTUAL_START_FIELD/END_FIELD give frames {first32}..{last32}, and "
                          f"mimika reads C3D takes of at most 65535 frames numbered up to 65535 (ezc3d's limit); "
                          f"export the take as CSV or TRC, or in parts")
    # padding to the 512-byte block can hold a few whole frames more than the header counts; a
    # longer block with a count at the 16-bit ceiling, or holding more than 65535 frames (a count
    # that wrapped), is a take ezc3d would cut short
    longer = available > frames + (_BLOCK - 1) // frame_bytes
    if longer and (saturated or available > 0xFFFF):
        raise fail(p, f"unsupported C3D: its data block is longer than declared (room for {available} frames, its "
                      f"16-bit header and POINT:FRAMES say {frames}), as in a take over 65535 frames, which mimika "
                      f"does not read (ezc3d's limit): export the take as CSV or TRC, or in parts")


def _residual_words(buf: bytes, lay: C3DLayout) -> np.ndarray:
    """(F, m) float64: the fourth word of every point sample, as stored (one block read).

    ezc3d 1.7 swaps the two bytes of this word (it reports the camera mask as the residual),
    so mimika decodes it itself, as the C3D manual and the ``c3d`` package do.
    """
    F, m, n = lay.frames, lay.points, lay.frame_words
    if lay.float_storage:
        dt = ">f4" if lay.processor == "MIPS" else "<f4"
        raw = np.frombuffer(buf, dt if lay.processor != "DEC" else "<u2", F * n * (1 if lay.processor != "DEC" else 2), lay.data_offset)
        if lay.processor == "DEC":
            # VAX F floats: swap the two 16-bit words, then divide by 4.
            words = raw.reshape(-1, 2)[:, ::-1].copy().view("<f4").reshape(-1) / 4.0
        else:
            words = raw
        fourth = words.reshape(F, n)[:, : 4 * m].reshape(F, m, 4)[..., 3]
        return np.asarray(fourth, dtype=np.float64)
    dt = ">i2" if lay.processor == "MIPS" else "<i2"
    raw = np.frombuffer(buf, dt, F * n, lay.data_offset)
    return raw.reshape(F, n)[:, : 4 * m].reshape(F, m, 4)[..., 3].astype(np.float64)


def _decode_residuals(fourth: np.ndarray, scale: float) -> np.ndarray:
    """Residuals in file units from the fourth words: low byte x ``|POINT:SCALE|``; -1 invalid."""
    word = np.clip(np.where(np.isfinite(fourth), fourth, -1.0), -1.0, 65535.0).astype(np.int64)
    res = (word & 0xFF).astype(np.float64) * abs(scale)
    res[word < 0] = -1.0
    return res


def _values(group: dict, name: str) -> list:
    entry = group.get(name)
    if entry is None:
        return []
    return list(np.atleast_1d(entry["value"]))


def _labels(point: dict, used: int) -> list[str]:
    """``POINT:LABELS`` followed by ``LABELS2``, ``LABELS3``... (files with over 255 markers)."""
    labels = [_text(s) for s in _values(point, "LABELS")]
    k = 2
    while f"LABELS{k}" in point:
        labels += [_text(s) for s in _values(point, f"LABELS{k}")]
        k += 1
    return subject_labels(labels[:used])


def _text(value) -> str:
    """A C3D string as text: UTF-8, else Windows-1252 (else Latin-1), as Windows tools write them.

    ezc3d hands over bytes that are not UTF-8 as surrogate escapes, which no writer can encode.
    """
    s = str(value)
    try:
        s.encode("utf-8")
        return s
    except UnicodeEncodeError:
        raw = s.encode("utf-8", "surrogateescape")
    try:
        return raw.decode("cp1252")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


#: What ezc3d raises on a file it cannot read (the checks of :func:`_check` come first).
_EZC3D_ERRORS = (RuntimeError, ValueError, OSError, KeyError, IndexError, TypeError, MemoryError, OverflowError)


def _open(p: Path):
    """``(bytes, C3DLayout, ezc3d.c3d)`` of a C3D: checked by :func:`_check` before ezc3d sees it."""
    with open(p, "rb") as fh:
        buf = fh.read()
    layout = _check(buf, p)
    try:
        return buf, layout, ezc3d.c3d(str(p), extract_forceplat_data=False)
    except _EZC3D_ERRORS as exc:
        raise fail(p, f"expected a readable C3D file, ezc3d says: {exc}") from None


def read_c3d(path: str | os.PathLike, *, units: str | None = None) -> Take:
    """Read a C3D marker file into a :class:`~mimika.engine.Take` (positions in mm).

    Parameters
    ----------
    path : path-like
    units : {"mm", "cm", "m"}, optional
        Override the file's ``POINT:UNITS`` when it is wrong.

    Returns
    -------
    Take
        ``positions (F, m, 3) float64`` mm, NaN where the residual is negative or the sample is
        NaN; ``residuals (F, m) float64`` in the file's units scaled to mm, NaN where missing.

    Raises
    ------
    TakeFormatError
        Not C3D, truncated, corrupted header fields, zero markers, missing or zero rate,
        duplicate or empty labels, unknown units.
    """
    p = Path(path)
    buf, layout, c = _open(p)
    try:
        point = c["parameters"]["POINT"]
        raw = np.asarray(c["data"]["points"], dtype=np.float64)
    except _EZC3D_ERRORS as exc:
        raise fail(p, f"expected a readable C3D file, ezc3d says: {exc}") from None
    if raw.ndim != 3 or raw.shape[0] < 3 or raw.shape[1] == 0 or raw.shape[2] == 0:
        raise fail(p, f"expected point data of shape (4, m>0, F>0), got {raw.shape}")
    m = raw.shape[1]
    labels = _labels(point, m)
    if len(labels) < m:
        raise fail(p, f"expected {m} labels in POINT:LABELS (and LABELS2...), got {len(labels)}")
    labels = list(check_labels(p, labels, where="columns"))
    # POINT:RATE as stored (ezc3d replaces it by the header's rate).
    rate = layout.rate
    if not np.isfinite(rate) or rate <= 0:
        raise fail(p, f"expected a positive POINT:RATE in Hz, got {rate}")
    scale = _unit_scale(p, [str(v) for v in _values(point, "UNITS")], units)
    # (4, m, F) -> (F, m, 3); residuals (1, m, F) -> (F, m)
    pos = np.ascontiguousarray(raw[:3].transpose(2, 1, 0)) * scale
    if raw.shape[1:] != (layout.points, layout.frames):
        raise fail(p, f"expected {layout.points} points x {layout.frames} frames as the header says, ezc3d read {raw.shape[1:]}")
    resid = _decode_residuals(_residual_words(buf, layout), layout.point_scale)
    bad = np.isnan(pos).any(axis=-1) | ~(resid >= 0)
    pos[bad] = np.nan
    resid = resid * scale
    resid[bad] = np.nan
    if np.isinf(pos).any():
        raise fail(p, "expected finite marker coordinates, got infinite values")
    if layout.trial_first_frame not in (None, layout.first_frame):
        warnings.warn(MimikaWarning(
            f"{p}: TRIAL:ACTUAL_START_FIELD says the first frame is {layout.trial_first_frame}, the header "
            f"{layout.first_frame}; the frames are numbered from the header's, as ezc3d reads them"), stacklevel=2)
    try:
        return Take(tuple(labels), pos, rate, first_frame=layout.first_frame, residuals=resid, source=str(p))
    except RecordError as exc:
        raise fail(p, str(exc)) from None


#: Most analog channels or events :func:`write_c3d` carries (one parameter record each; beyond,
#: ezc3d writes a parameter section that no reader takes).
_MAX_ENTRIES = 255
#: EVENT parameters :func:`write_c3d` carries over, as the C3D manual names them.
_EVENT_KEYS = ("CONTEXTS", "LABELS", "DESCRIPTIONS", "SUBJECTS", "TIMES", "ICON_IDS", "GENERIC_FLAGS")


@dataclass(frozen=True, eq=False)
class C3DExtras:
    """What a C3D holds besides its points, for ``mimika clean``, ``retarget`` and jobs to carry
    into the C3D they write.

    Attributes
    ----------
    frames, rate : int, float
        Point frames and rate of the file the analog samples and event times belong to.
    analog_rate : float
        Analog samples per second (a whole multiple of the point rate); 0 without analogs.
    analog_labels, analog_units, analog_descriptions : tuple of str, one per channel
    analogs : (channels, frames * ratio) float64
        The channels' values as ezc3d reads them (offset removed, scale and general scale applied).
    events : mapping
        The ``EVENT`` group's parameters (``LABELS``, ``CONTEXTS``, ``TIMES`` (2, n) minutes and
        seconds, ...), as lists; empty without events. Read-only, its lists too, as the
        engine's records' mappings (CONVENTIONS.md), and ``analogs`` is a read-only array.
    """

    frames: int
    rate: float
    analog_rate: float
    analog_labels: tuple[str, ...]
    analog_units: tuple[str, ...]
    analog_descriptions: tuple[str, ...]
    analogs: np.ndarray
    events: Mapping[str, object]

    def __post_init__(self) -> None:
        freeze_arrays(self, "analogs")
        object.__setattr__(self, "events", read_only(dict(self.events)))

    @property
    def n_channels(self) -> int:
        return int(self.analogs.shape[0])

    @property
    def n_events(self) -> int:
        return len(self.events.get("LABELS", ()))

    def _why_not(self, take: Take) -> tuple[str | None, str | None]:
        """Why the analogs and why the events cannot go into a C3D of ``take`` (None: they can)."""
        same = take.rate == self.rate and take.n_frames == self.frames
        analogs = events = None
        if self.n_channels and not same:
            analogs = "the points were resampled; analog samples are not"
        elif self.n_channels > _MAX_ENTRIES:
            analogs = f"more than {_MAX_ENTRIES}, which the writer cannot store"
        if self.n_events and take.rate != self.rate:
            events = "the points were resampled; event times are kept only at the source's rate"
        elif self.n_events > _MAX_ENTRIES:
            events = f"more than {_MAX_ENTRIES}, which the writer cannot store"
        return analogs, events

    def lines(self, take: Take) -> list[str]:
        """What of these a C3D of ``take`` carries (:func:`write_c3d`): the lines to print, none
        when the source had neither analogs nor events."""
        why_a, why_e = self._why_not(take)
        analogs = f"{self.n_channels} analog channel{'s' * (self.n_channels != 1)} at {self.analog_rate:g} Hz"
        events = f"{self.n_events} event{'s' * (self.n_events != 1)}"
        carried = ([analogs] if self.n_channels and why_a is None else []) + ([events] if self.n_events and why_e is None else [])
        out = [f"carried over from the source C3D: {', '.join(carried)}"] if carried else []
        out += [f"left out: {what} ({why})" for what, why in ((analogs, why_a), (events, why_e)) if why]
        return out


def read_c3d_extras(path: str | os.PathLike) -> C3DExtras:
    """The analog channels and events of a C3D (:class:`C3DExtras`), checked like :func:`read_c3d`."""
    p = Path(path)
    _, layout, c = _open(p)
    try:
        groups = c["parameters"]
        analogs = np.asarray(c["data"]["analogs"], dtype=np.float64)
    except _EZC3D_ERRORS as exc:
        raise fail(p, f"expected a readable C3D file, ezc3d says: {exc}") from None
    analog = groups.get("ANALOG", {})
    channels = int(_values(analog, "USED")[0]) if _values(analog, "USED") else 0
    analogs = analogs.reshape(-1, analogs.shape[-1]) if analogs.size else np.zeros((0, 0))
    if channels == 0 or analogs.shape[0] != channels:
        channels, analogs = 0, np.zeros((0, 0))

    def texts(name: str) -> tuple[str, ...]:
        got = [_text(s).strip() for s in _values(analog, name)][:channels]
        return tuple(got + [""] * (channels - len(got)))

    rate = float(_values(analog, "RATE")[0]) if channels and _values(analog, "RATE") else 0.0
    event = groups.get("EVENT", {})
    events = {}
    if _values(event, "LABELS"):
        for key in _EVENT_KEYS:
            if key in event:
                v = np.asarray(event[key]["value"])
                events[key] = [_text(s).strip() for s in v.ravel()] if v.dtype.kind in "US" else v.tolist()
    if _values(event, "USED"):
        events["USED"] = [int(_values(event, "USED")[0])]
    return C3DExtras(layout.frames, float(layout.rate), rate, texts("LABELS"), texts("UNITS"), texts("DESCRIPTIONS"),
                     analogs, events)


def _unit_scale(path, values: list[str], override: str | None) -> float:
    if override is not None:
        key = override.strip().lower()
        if key not in UNIT_SCALE:
            raise TakeFormatError(f"units must be one of {sorted(UNIT_SCALE)}, got {override!r}")
        return UNIT_SCALE[key]
    unit = file_unit(values[0]) if values else ""
    if not unit:
        warnings.warn(f"{path}: POINT:UNITS is missing; taking millimetres", MimikaWarning, stacklevel=3)
        return 1.0
    if unit not in UNIT_SCALE:
        raise fail(path, f"expected POINT:UNITS one of {sorted(UNIT_SCALE)}, got {unit!r} (override with units=, or mimika clean --units)")
    return UNIT_SCALE[unit]


def c3d_frames_problem(first_frame: int, n_frames: int) -> str | None:
    """Why frames ``first_frame .. first_frame + n_frames - 1`` do not fit a C3D header (1..65535),
    or None when they do."""
    last = first_frame + n_frames - 1
    if first_frame < 1 or last > 0xFFFF:
        return f"C3D frame numbers must lie in 1..65535, got {first_frame}..{last}"
    return None


def check_c3d_frames(first_frame: int, n_frames: int, *, other_way: str = "") -> None:
    """Raise :class:`TakeFormatError` unless the frames fit a C3D header
    (:func:`c3d_frames_problem`): for commands that check before the work what they will write.
    ``other_way`` (", or ...") follows the advice to write CSV instead."""
    problem = c3d_frames_problem(first_frame, n_frames)
    if problem:
        raise TakeFormatError(f"{problem}; write the take as CSV instead{other_way}")


def write_c3d(take: Take, path: str | os.PathLike, *, extras: C3DExtras | None = None) -> Path:
    """Write a take as a float C3D (mm, ``POINT:SCALE = -WRITE_SCALE``) atomically, through ezc3d.

    ``extras`` (:func:`read_c3d_extras` of the source) adds its analog channels and events when
    the take keeps the source's point rate and frames (not after resampling), at most 255 of each
    (:meth:`C3DExtras.lines` says what went in and what was left out).

    Missing samples are written as NaN coordinates with residual -1 (the format's "invalid"),
    so other tools (Vicon, Motive, the ``c3d`` package) see them as gaps. Residuals are kept
    where the take has them, in steps of ``|POINT:SCALE|`` (0.1 mm, up to 25.5 mm: the format
    keeps one byte; float coordinates are not scaled); valid samples without a residual get 0.
    The header first frame is ``take.first_frame``.

    Returns the written path.
    """
    p = Path(path)
    check_c3d_frames(take.first_frame, take.n_frames)
    c = ezc3d.c3d()
    point = c["parameters"]["POINT"]
    point["RATE"]["value"] = [float(take.rate)]
    point["LABELS"]["value"] = list(take.labels)
    point["UNITS"]["value"] = ["mm"]
    point["SCALE"]["value"] = [-WRITE_SCALE]
    missing = take.missing
    # (F, m, 3) -> (4, m, F)
    pts = np.ones((4, take.n_markers, take.n_frames), dtype=np.float64)
    pts[:3] = take.positions.transpose(2, 1, 0)
    res = np.zeros((take.n_frames, take.n_markers)) if take.residuals is None else np.nan_to_num(take.residuals, nan=0.0)
    steps = np.clip(np.round(res / WRITE_SCALE), 0, 255)  # the residual byte
    c["data"]["points"] = pts
    c["data"]["meta_points"] = {"residuals": np.where(missing, -1.0, 0.0).T[None].copy()}
    if extras is not None:
        _add_extras(c, extras, take)
    c["header"]["points"]["first_frame"] = int(take.first_frame) - 1  # ezc3d counts from 0
    with atomic_path(p, suffix=".c3d") as tmp:  # ezc3d appends .c3d to any other spelling (x.C3D)
        try:
            c.write(str(tmp))
        except (RuntimeError, ValueError, OSError) as exc:
            raise TakeFormatError(f"{p}: ezc3d could not write the C3D: {exc}") from None
        try:
            _patch_residual_words(tmp, np.where(missing, -1.0, steps))
        except TakeFormatError:  # ezc3d does not report a short write: what it left cannot be read back
            raise OutputError(f"{p}: the C3D could not be written whole (is the disk full?)") from None
        except OSError as exc:
            raise OutputError(f"{p}: the C3D could not be written ({exc.strerror or exc})") from None
    return p


def _add_extras(c, extras: C3DExtras, take: Take) -> None:
    """Put ``extras``' analog channels and events into ezc3d's ``c`` where they fit the take
    (:meth:`C3DExtras.lines` says which)."""
    why_a, why_e = extras._why_not(take)
    if extras.n_channels and why_a is None:
        analog = c["parameters"]["ANALOG"]
        # whole samples per frame at the points' rate: what ezc3d checks and every reader assumes
        analog["RATE"]["value"] = [float(take.rate) * (extras.analogs.shape[1] // max(extras.frames, 1))]
        analog["LABELS"]["value"] = list(extras.analog_labels)
        analog["UNITS"]["value"] = list(extras.analog_units)
        analog["DESCRIPTIONS"]["value"] = list(extras.analog_descriptions)
        c["data"]["analogs"] = extras.analogs[None].copy()  # scale 1, offset 0: values as read
    if extras.n_events and why_e is None:
        for key, value in extras.events.items():
            c.add_parameter("EVENT", key, np.asarray(value, dtype=np.float64) if key == "TIMES" else value)
        if "USED" not in extras.events:
            c.add_parameter("EVENT", "USED", [extras.n_events])


def _patch_residual_words(path: Path, words: np.ndarray) -> None:
    """Write ``(F, m)`` fourth words (residual in the low byte, -1 invalid) into a float C3D.

    ezc3d 1.7 puts the residual in the camera-mask byte; this puts it where the C3D manual
    (and Vicon, Motive, the ``c3d`` package) read it.
    """
    buf = bytearray(path.read_bytes())
    buf[12:16] = struct.pack("<f", -WRITE_SCALE)  # ezc3d writes -1 in the header whatever POINT:SCALE says
    lay = _check(bytes(buf), path)
    block = np.frombuffer(buf, "<f4", lay.frames * lay.frame_words, lay.data_offset).copy()
    # (F * n,) -> (F, n) -> (F, m, 4): the fourth word of each point
    view = block.reshape(lay.frames, lay.frame_words)[:, : 4 * lay.points].reshape(lay.frames, lay.points, 4)
    view[..., 3] = words
    buf[lay.data_offset : lay.data_offset + block.nbytes] = block.tobytes()
    path.write_bytes(bytes(buf))
