"""Frame ranges (``1:240x2``): one parser for the command line and job files.

Frames are the file's own frame numbers (``Take.first_frame`` onward), ``START:STOP``
inclusive, ``xSTEP`` for a step: ``1:240x2``, ``10:``, ``:100``, ``42``, ``x4``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["FrameRange", "parse_frame_range"]

_RANGE = re.compile(r"^\s*(-?\d+)?\s*(:\s*(-?\d+)?)?\s*(?:x\s*(\d+))?\s*$")


@dataclass(frozen=True, slots=True)
class FrameRange:
    """File frames ``start..stop`` inclusive, every ``step``; None means the take's own end."""

    start: int | None = None
    stop: int | None = None
    step: int = 1

    @classmethod
    def parse(cls, text: str) -> "FrameRange":
        """Parse ``"1:240x2"``, ``"10:"``, ``":100"``, ``"42"`` (one frame) or ``"x4"``.

        Raises ValueError with what was expected and what came.
        """
        m = _RANGE.match(text)
        if not m or not text.strip():
            raise ValueError(f"expected a frame range like 1:240x2, 10:, :100, 42 or x4; got {text!r}")
        a = None if m.group(1) is None else int(m.group(1))
        b = None if m.group(3) is None else int(m.group(3))
        if m.group(2) is None:
            b = a
        step = int(m.group(4) or 1)
        if step < 1:
            raise ValueError(f"expected a frame step >= 1, got {step}")
        if a is not None and b is not None and b < a:
            raise ValueError(f"expected a frame range that does not run backwards, got {text!r}")
        return cls(a, b, step)

    def resolve(self, first: int, last: int) -> list[int]:
        """The selected frames of a take with frames ``first..last``; refuses a range outside it."""
        a = first if self.start is None else self.start
        b = last if self.stop is None else self.stop
        if a < first or b > last or a > b:
            raise ValueError(f"frame range {self} must lie within the take's frames {first}:{last}")
        return list(range(a, b + 1, self.step))

    def clip(self, first: int, last: int) -> list[int]:
        """The selected frames within ``first..last``, clipped to it (may be empty)."""
        a = first if self.start is None else max(self.start, first)
        b = last if self.stop is None else min(self.stop, last)
        return list(range(a, b + 1, self.step)) if a <= b else []

    def __str__(self) -> str:
        a = "" if self.start is None else str(self.start)
        b = "" if self.stop is None else str(self.stop)
        return f"{a}:{b}x{self.step}"


def parse_frame_range(text: str) -> FrameRange:
    """:meth:`FrameRange.parse` as a function."""
    return FrameRange.parse(text)
