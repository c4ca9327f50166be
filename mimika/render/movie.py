"""MP4 previews through ``ffmpeg`` when it is on PATH (it is optional, never a dependency)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

from mimika._atomic import atomic_path
from mimika.errors import ExportError

__all__ = ["ffmpeg_path", "write_mp4", "FFMPEG_MISSING"]

FFMPEG_MISSING = "ffmpeg is not on PATH: no MP4 preview written (install ffmpeg to get one)"


def ffmpeg_path() -> str | None:
    """The ``ffmpeg`` executable on PATH, or None."""
    return shutil.which("ffmpeg")


def write_mp4(pattern: str, out: str | os.PathLike, *, rate: float, start: int, step: int = 1) -> Path:
    """Encode frames ``pattern`` (``frame.####.png``) from ``start`` into an H.264 MP4.

    The frames must be consecutive numbers (``step`` 1) for ffmpeg's image-sequence reader;
    with a step the movie plays at ``rate / step``. Raises :class:`ExportError` when ffmpeg is
    missing or fails.
    """
    exe = ffmpeg_path()
    if exe is None:
        raise ExportError(FFMPEG_MISSING)
    m = re.search(r"#+", pattern)
    if m is None:
        raise ExportError(f"an MP4 needs a numbered frame pattern like out.####.png, got {pattern!r}")
    if step != 1:
        raise ExportError(f"an MP4 preview needs consecutive frames (step 1), got step {step}")
    ff = pattern[: m.start()] + f"%0{len(m.group(0))}d" + pattern[m.end():]
    out = Path(out)
    with atomic_path(out) as tmp:
        cmd = [exe, "-y", "-loglevel", "error", "-framerate", f"{rate:g}", "-start_number", str(start), "-i", ff,
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", "-c:v", "libx264", str(tmp)]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise ExportError(f"ffmpeg failed with status {res.returncode}: {res.stderr.strip()[:300]}")
    return out
