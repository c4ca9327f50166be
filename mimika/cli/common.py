"""Argument types and helpers shared by the subcommands (frame ranges, output patterns, progress)."""

from __future__ import annotations

import argparse
import re
import sys
import time
from dataclasses import dataclass

__all__ = ["FrameRange", "parse_frame_range", "frame_range_type", "OutputPattern", "output_pattern_type", "Progress"]

_RANGE = re.compile(r"^\s*(-?\d+)?\s*(?::\s*(-?\d+)?\s*)?(?:x\s*(\d+))?\s*$")


@dataclass(frozen=True, slots=True)
class FrameRange:
    """Frames ``start..stop`` inclusive, every ``step``; None means the take's own end."""

    start: int | None
    stop: int | None
    step: int = 1

    def resolve(self, first: int, last: int) -> list[int]:
        """The file frame numbers selected within a take's ``first..last`` (inclusive)."""
        a = first if self.start is None else self.start
        b = last if self.stop is None else self.stop
        if a < first or b > last or a > b:
            raise ValueError(f"frame range {self} must lie within the take's frames {first}:{last}")
        return list(range(a, b + 1, self.step))

    def __str__(self) -> str:
        a = "" if self.start is None else str(self.start)
        b = "" if self.stop is None else str(self.stop)
        return f"{a}:{b}x{self.step}"


def parse_frame_range(text: str) -> FrameRange:
    """Parse ``"1:240x2"``, ``"10:"``, ``":100"``, ``"42"`` (one frame) or ``"x4"`` (every 4th).

    Raises ValueError with what was expected and what came.
    """
    m = _RANGE.match(text)
    if not m or not text.strip():
        raise ValueError(f"expected a frame range like 1:240x2, 10:, :100, 42 or x4; got {text!r}")
    a, b, step = m.group(1), m.group(2), m.group(3)
    has_colon = ":" in text
    start = int(a) if a is not None else None
    stop = int(b) if b is not None else (None if has_colon else start)
    st = int(step) if step else 1
    if st < 1:
        raise ValueError(f"frame step must be >= 1, got {st}")
    if start is not None and stop is not None and stop < start:
        raise ValueError(f"frame range must not run backwards, got {text!r}")
    return FrameRange(start, stop, st)


def frame_range_type(text: str) -> FrameRange:
    try:
        return parse_frame_range(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


@dataclass(frozen=True, slots=True)
class OutputPattern:
    """An output file pattern like ``out.####.png``: a run of ``#`` is the zero-padded frame.

    A pattern without ``#`` gets ``.####`` before the suffix when several frames are written.
    """

    pattern: str

    def path(self, frame: int) -> str:
        m = re.search(r"#+", self.pattern)
        if m is None:
            stem, dot, ext = self.pattern.rpartition(".")
            if not dot:
                return f"{self.pattern}.{frame:04d}"
            return f"{stem}.{frame:04d}.{ext}"
        width = len(m.group(0))
        return self.pattern[: m.start()] + f"{frame:0{width}d}" + self.pattern[m.end() :]

    @property
    def suffix(self) -> str:
        return self.pattern.rpartition(".")[2].lower()


def output_pattern_type(text: str) -> OutputPattern:
    if len(re.findall(r"#+", text)) > 1:
        raise argparse.ArgumentTypeError(f"expected one run of # in the output pattern, got {text!r}")
    return OutputPattern(text)


class Progress:
    """A progress bar on stderr; silent when stderr is not a terminal or ``quiet`` is set."""

    def __init__(self, total: int, label: str = "", *, quiet: bool = False, stream=None):
        self.total = max(int(total), 1)
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.enabled = not quiet and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = 0
        self.t0 = time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        frac = min(self.done / self.total, 1.0)
        bar = "#" * int(frac * 30)
        rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
        self.stream.write(f"\r{self.label} [{bar:<30}] {self.done}/{self.total} {rate:.1f}/s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
