"""Text helpers the CSV take readers share (wide, Vicon and Motive CSV): decoding, fast numeric
parsing of comma-separated rows, and the rate from a time column. Errors name the file, the line
and the column."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from mimika.io._takecheck import fail

__all__ = ["numbers", "rate_from_times", "read_text", "is_number_text"]

_EMPTY = re.compile(r"(?:(?<=,)|^)[ \t]*(?=,|$)", re.MULTILINE)
_ROWCOL = re.compile(r"at row (\d+), column (\d+)")


def is_number_text(text: str) -> bool:
    """Whether a cell's text is a number as ``float`` reads it (a header cell is not)."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def numbers(path, text: str, ncols: int, first_line: int, columns=None) -> np.ndarray:
    """Parse comma-separated numeric rows into a ``(rows, ncols)`` float64 array at once.

    Empty cells become NaN. Ragged rows and non-numeric cells raise :class:`TakeFormatError`
    naming the line and column: ``columns`` gives the file's column number (1-based) of each of
    the ``ncols`` columns, for rows cut from wider ones (default ``1..ncols``).
    """
    col = (lambda c: c) if columns is None else (lambda c: int(columns[c - 1]))
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise fail(path, "expected at least one row of marker data, got none")
    counts = np.fromiter((ln.count(",") for ln in lines), dtype=np.int64, count=len(lines))
    ragged = np.flatnonzero(counts != ncols - 1)
    if ragged.size:
        i = int(ragged[0])
        raise fail(path, f"line {first_line + i}: expected {ncols} cells like the header, got {counts[i] + 1}")
    body = _EMPTY.sub("nan", "\n".join(lines))
    try:
        data = np.loadtxt(io.StringIO(body), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except ValueError as exc:
        m = _ROWCOL.search(str(exc))
        where = f"line {first_line + int(m.group(1))}, column {col(int(m.group(2)))}" if m else "a data row"
        cell = re.search(r"string '([^']*)'", str(exc))
        got = repr(cell.group(1)) if cell else str(exc)
        raise fail(path, f"{where}: expected a number or an empty cell, got {got}") from None
    if np.isinf(data).any():
        r, c = np.argwhere(np.isinf(data))[0]
        raise fail(path, f"line {first_line + r}, column {col(c + 1)}: expected a finite number, got {data[r, c]}")
    return data


def rate_from_times(path, times: np.ndarray, decimals: int) -> float:
    """Rate in Hz from a ``Time_s`` column ``(F,)`` printed with ``decimals`` digits."""
    if times.size < 2:
        raise fail(path, f"expected at least 2 rows to find the rate from Time_s, got {times.size}")
    if np.isnan(times).any():
        raise fail(path, "expected a time in every Time_s cell, got empty cells")
    span = times[-1] - times[0]
    steps = np.diff(times)
    if not span > 0 or (steps <= 0).any():
        raise fail(path, f"expected Time_s to increase (a positive rate), got steps from {steps.min()} to {steps.max()} s")
    rate = (times.size - 1) / span
    # Snap to a round rate when it reproduces every printed time (60.0 rather than 59.99998).
    tol = 0.5 * 10.0 ** -max(decimals, 0) + 1e-9
    for nd in (0, 1, 2, 3):
        cand = round(rate, nd)
        if cand > 0 and np.abs(times - times[0] - np.arange(times.size) / cand).max() <= tol:
            return float(cand)
    if np.abs(steps - 1.0 / rate).max() > max(2 * tol, 1e-3 / rate):
        raise fail(path, f"expected evenly spaced Time_s, got steps from {steps.min():.6g} to {steps.max():.6g} s")
    return float(rate)


def read_text(p: Path, max_lines: int | None = None) -> str:
    """The file as text, BOM dropped, line ends made ``\\n``; only its first ``max_lines`` lines
    when given (a header, not a long take's rows). Bytes that are not UTF-8 are refused."""
    if max_lines is None:
        raw = p.read_bytes()
    else:
        with open(p, "rb") as fh:
            raw = b"".join(fh.readline() for _ in range(max_lines))
    try:
        return raw.decode("utf-8-sig").replace("\r\n", "\n").replace("\r", "\n")
    except UnicodeDecodeError as exc:
        raise fail(p, f"expected a UTF-8 text CSV, got undecodable bytes at byte {exc.start}") from None
