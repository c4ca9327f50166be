"""Frame ranges (``1:240x2``): one parser for the command line and job files.

Frames are the file's own frame numbers (``Take.first_frame`` onward), ``START:STOP``
inclusive, ``xSTEP`` for a step: ``1:240x2``, ``10:``, ``:100``, ``42``, ``x4``; and comma lists
of those, their union in order: ``1,442,801,1211``, ``1:100,200:300x2``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["FrameRange", "parse_frame_range"]

_RANGE = re.compile(r"^\s*(-?\d+)?\s*(:\s*(-?\d+)?)?\s*(?:x\s*(\d+))?\s*$")
_EXPECTED = "a frame range like 1:240x2, 10:, :100, 42 or x4, or a comma list of them like 1,442,801"


@dataclass(frozen=True, slots=True)
class FrameRange:
    """File frames ``start..stop`` inclusive, every ``step``; None means the take's own end.
    ``rest`` holds the further parts of a comma list (``1,442,801``): the frames are the union."""

    start: int | None = None
    stop: int | None = None
    step: int = 1
    rest: tuple["FrameRange", ...] = ()

    @classmethod
    def parse(cls, text: str) -> "FrameRange":
        """Parse ``"1:240x2"``, ``"10:"``, ``":100"``, ``"42"`` (one frame), ``"x4"``, or a comma
        list of them (``"1,442,801:811"``).

        Raises ValueError with what was expected and what came.
        """
        if not isinstance(text, str) or not text.strip():
            raise ValueError(f"expected {_EXPECTED}; got {text!r}")
        first, *more = [cls._parse_one(part, text) for part in text.split(",")]
        return cls(first.start, first.stop, first.step, tuple(more))

    @classmethod
    def _parse_one(cls, part: str, text: str) -> "FrameRange":
        m = _RANGE.match(part)
        if not m or not part.strip():
            raise ValueError(f"expected {_EXPECTED}; got {text!r}")
        a = None if m.group(1) is None else int(m.group(1))
        b = None if m.group(3) is None else int(m.group(3))
        if m.group(2) is None:
            b = a
        step = int(m.group(4) or 1)
        if step < 1:
            raise ValueError(f"expected a frame step >= 1, got {step}")
        if a is not None and b is not None and b < a:
            raise ValueError(f"expected a frame range that does not run backwards, got {part.strip()!r}")
        return cls(a, b, step)

    def parts(self) -> tuple["FrameRange", ...]:
        """Each part of the list as a one-part range (one part for a plain range)."""
        return (FrameRange(self.start, self.stop, self.step),) + self.rest

    @property
    def bounded(self) -> bool:
        """True when some part names a start or a stop (the take's frames matter)."""
        return any(p.start is not None or p.stop is not None for p in self.parts())

    def resolve(self, first: int, last: int) -> list[int]:
        """The selected frames of a take with frames ``first..last``, increasing, each once;
        refuses a part outside it."""
        out: set[int] = set()
        for p in self.parts():
            a = first if p.start is None else p.start
            b = last if p.stop is None else p.stop
            if a < first or b > last or a > b:
                raise ValueError(f"frame range {p} must lie within the take's frames {first}:{last}")
            out.update(range(a, b + 1, p.step))
        return sorted(out)

    def clip(self, first: int, last: int) -> list[int]:
        """The selected frames within ``first..last``, clipped to it (may be empty)."""
        out: set[int] = set()
        for p in self.parts():
            a = first if p.start is None else max(p.start, first)
            b = last if p.stop is None else min(p.stop, last)
            if a <= b:
                out.update(range(a, b + 1, p.step))
        return sorted(out)

    def __str__(self) -> str:
        return ",".join(f"{'' if p.start is None else p.start}:{'' if p.stop is None else p.stop}x{p.step}"
                        for p in self.parts())


def parse_frame_range(text: str) -> FrameRange:
    """:meth:`FrameRange.parse` as a function."""
    return FrameRange.parse(text)
