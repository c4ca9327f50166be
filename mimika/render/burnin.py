"""Burn-ins: a line of text on each PNG frame (take, frame number, time), as review dailies carry.

The text is a template with the fields ``{take}`` (the take's name), ``{frame}`` (its file frame
number), ``{time}`` (seconds from the take's first frame) and ``{rate}`` (Hz), each with an
optional format spec (``{frame:05d}``, ``{time:.2f}``); :data:`DEFAULT_TEMPLATE` by default.
It is drawn with Pillow's default font (FreeType's where Pillow has it; printable ASCII glyphs
only, any other character is drawn as an empty box), or with a TrueType/OpenType font file given
as ``font`` (a studio's house font, or one with the glyphs a take's name needs), white on a box of 60 %
black at the bottom left, its height 1/28 of the frame's (at least 8 px), and the box opaque in
alpha, so that it shows on a transparent background. Only PNG frames get it: EXRs are data
(depth, normals) and stay clean. The same template, font, frame and Pillow give the same pixels.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import os
import re
import string
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from mimika.errors import RenderError

__all__ = ["BurnIn", "DEFAULT_TEMPLATE", "FIELDS"]

#: What ``--burn-in`` draws when it is given no template.
DEFAULT_TEMPLATE = "{take}  frame {frame}  {time:.3f} s"
#: The fields a template may use.
FIELDS = ("take", "frame", "time", "rate")
#: Box opacity over the picture.
BOX_ALPHA = 0.6
#: Longest line a template may give (for frame 1 of a take named ``take``): more than a frame
#: of the largest size (16384 px) shows at the smallest text height, and a format spec such as
#: ``{frame:20000000d}`` asked Pillow for a line it refuses (a traceback) or draws for minutes.
MAX_TEXT_LENGTH = 4096


@functools.lru_cache(maxsize=8)
def _font(size: int):
    """Pillow's default font at ``size`` px, loaded once per size (not once per frame)."""
    return ImageFont.load_default(size=size)


@dataclass(frozen=True)
class BurnIn:
    """A checked burn-in template; :meth:`text` fills it, :meth:`draw` draws it on a frame.
    ``font``: a TrueType/OpenType font file (``.ttf``, ``.otf``, ``.ttc``) to draw it with, or
    None for Pillow's default font."""

    template: str = DEFAULT_TEMPLATE
    font: str | os.PathLike | None = None
    # the font file's bytes as read when made, and its faces by size: a file changed or replaced
    # later changes neither this burn-in nor a later one's (no cache keyed by the path alone)
    _font_data: bytes | None = dataclasses.field(default=None, init=False, repr=False, compare=False)
    _faces: dict = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.font is not None:
            if not isinstance(self.font, (str, os.PathLike)):
                raise RenderError(f"a burn-in font must be the path of a font file, got {type(self.font).__name__}")
            path = Path(self.font).resolve()
            if not path.is_file():
                raise RenderError(f"a burn-in font must be a TrueType or OpenType font file, got {str(self.font)!r}, "
                                  f"{'a folder' if path.is_dir() else 'which does not exist'}")
            try:
                object.__setattr__(self, "_font_data", path.read_bytes())
                self._face(12)
            except OSError as exc:
                raise RenderError(f"a burn-in font must be a TrueType or OpenType font file (.ttf, .otf, .ttc), got "
                                  f"{str(self.font)!r}, which FreeType cannot read ({exc})") from None
            object.__setattr__(self, "font", str(path))
        if not isinstance(self.template, str):
            raise RenderError(f"a burn-in template must be text, got {type(self.template).__name__}")
        try:
            parsed = list(string.Formatter().parse(self.template))
        except ValueError as exc:
            raise RenderError(f"a burn-in template must have balanced braces ({{{{ for a brace}}), got "
                              f"{self.template!r}: {exc}") from None
        for _, field, spec, _ in parsed:
            if field is not None and field not in FIELDS:
                raise RenderError(f"a burn-in template's fields must be {', '.join('{' + f + '}' for f in FIELDS)}, "
                                  f"got {{{field}}} in {self.template!r}")
            if spec and "{" in spec:  # a field inside a format spec ({frame:{frame}d}) is not checked above
                raise RenderError(f"a burn-in template's format specs must be plain, like {{frame:05d}}, got "
                                  f"{{{field}:{spec}}} in {self.template!r}")
            # before formatting it; by its digits first: int() of over 4300 digits is a ValueError
            if spec and any(len(n.lstrip("0")) > len(str(MAX_TEXT_LENGTH)) or int(n) > MAX_TEXT_LENGTH
                            for n in re.findall(r"\d+", spec)):
                raise RenderError(f"a burn-in template must give a line of at most {MAX_TEXT_LENGTH} characters, got "
                                  f"the width or precision {{{field}:{spec}}} in {self.template!r}")
        try:
            sample = self.text("take", 1, 0.0, 60.0)
        except (ValueError, TypeError) as exc:
            raise RenderError(f"a burn-in template must format (take is text, frame a whole number, time and rate "
                              f"numbers), got {self.template!r}: {exc}") from None
        if len(sample) > MAX_TEXT_LENGTH:
            raise RenderError(f"a burn-in template must give a line of at most {MAX_TEXT_LENGTH} characters, got "
                              f"{len(sample)} from {self.template!r} (a format width too large?)")
        if "\n" in self.template or "\r" in self.template:
            raise RenderError(f"a burn-in template must be one line, got {self.template!r}")

    def text(self, take: str, frame: int, time: float, rate: float) -> str:
        """The template filled in for one frame."""
        take = " ".join(str(take).splitlines())  # one line, whatever the take's name holds
        return self.template.format(take=take, frame=int(frame), time=float(time), rate=float(rate))

    def _face(self, size: int):
        """The font at ``size`` px, made once per size (not once per frame)."""
        if self._font_data is None:
            return _font(size)
        if size not in self._faces:
            self._faces[size] = ImageFont.truetype(io.BytesIO(self._font_data), size)
        return self._faces[size]

    def draw(self, rgba: np.ndarray, text: str) -> np.ndarray:
        """A copy of the (H, W, 4) or (H, W, 3) uint8 frame with ``text`` burnt in at its bottom left."""
        a = np.asarray(rgba)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4):
            raise RenderError(f"a burn-in needs an (H, W, 3|4) uint8 frame, got {a.shape} {a.dtype}")
        h, w = a.shape[:2]
        size = max(8, round(h / 28))
        font = self._face(size)
        pad = max(2, size // 3)
        left, top, right, bottom = ImageDraw.Draw(Image.new("L", (1, 1))).textbbox((0, 0), text, font=font)
        box_w, box_h = right + 2 * pad, bottom + 2 * pad  # the text's own top offset stays inside the box
        x0, y0 = pad, h - pad - box_h
        mask = Image.new("L", (box_w, box_h), 0)
        ImageDraw.Draw(mask).text((pad, pad), text, fill=255, font=font)
        cov = np.asarray(mask, dtype=np.float32)[..., None] / 255.0  # the glyphs' anti-aliased coverage
        # the box where it falls inside the frame (a frame smaller than the text clips it)
        ya, xa = max(y0, 0), max(x0, 0)
        yb, xb = min(y0 + box_h, h), min(x0 + box_w, w)
        out = a.copy()
        if ya >= yb or xa >= xb:
            return out
        cov = cov[ya - y0: yb - y0, xa - x0: xb - x0]
        rgb = out[ya:yb, xa:xb, :3].astype(np.float32) * (1.0 - BOX_ALPHA)
        out[ya:yb, xa:xb, :3] = np.round(rgb * (1.0 - cov) + 255.0 * cov).astype(np.uint8)
        if a.shape[2] == 4:
            out[ya:yb, xa:xb, 3] = 255
        return out
