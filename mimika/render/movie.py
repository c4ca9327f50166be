"""MP4 previews through ``ffmpeg``: the one on PATH, else the binary of the optional
``imageio-ffmpeg`` package (``pip install mimika[preview]``); never a dependency."""

from __future__ import annotations

import functools
import numbers
import os
import re
import shutil
import subprocess
from pathlib import Path

from mimika._atomic import atomic_path
from mimika.errors import ExportError

__all__ = ["ffmpeg_path", "write_mp4", "FFMPEG_MISSING"]

FFMPEG_MISSING = ("no ffmpeg with the libx264 encoder is on PATH, nor is imageio-ffmpeg installed: no MP4 preview "
                  "written (install ffmpeg with libx264, or pip install imageio-ffmpeg, to get one)")


#: x264's constant-rate factor: 18, "visually lossless", for dailies. At the default 23 a 127x96
#: render of the Jaw take lost 3 of 12 frames' jaw poses to skipped blocks (decoded as an earlier
#: frame); at 18 each decodes nearest its own PNG, 1.7 levels of 255 off on average.
CRF = 18


@functools.lru_cache(maxsize=8)
def _encodes_h264(exe: str, mtime: float) -> bool:
    """Whether the ffmpeg ``exe`` lists the libx264 encoder (``mtime``: a replaced binary is asked again)."""
    try:
        res = subprocess.run([exe, "-hide_banner", "-encoders"], capture_output=True, text=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError):
        return False
    return res.returncode == 0 and re.search(r"^\s*V\S*\s+libx264\s", res.stdout, re.M) is not None


def ffmpeg_path() -> str | None:
    """The ``ffmpeg`` on PATH if it has the libx264 encoder (some distributions' builds do not),
    else imageio-ffmpeg's (which honours its ``IMAGEIO_FFMPEG_EXE``), or None."""
    exe = shutil.which("ffmpeg")
    if exe is not None and _encodes_h264(exe, os.path.getmtime(exe)):
        return exe
    try:
        import imageio_ffmpeg  # optional: a static ffmpeg binary from the package registry
    except ImportError:
        return None
    try:
        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:  # the package without a binary for this platform
        return None
    return exe if exe and os.path.isfile(exe) and os.access(exe, os.X_OK) else None


def write_mp4(pattern: str, out: str | os.PathLike, *, rate: float, start: int, step: int = 1,
              n_frames: int | None = None) -> Path:
    """Encode frames ``pattern`` (``frame.####.png``) from ``start`` into an H.264 MP4.

    The frames must be consecutive numbers (``step`` 1) for ffmpeg's image-sequence reader;
    another step is refused. ``n_frames`` frames are encoded (None: up to the first number
    missing on disk, so a later frame left from another run would be taken in too). The pattern
    is taken literally apart from its run of ``#`` (a ``%`` or glob character in a folder name
    is a character). The movie is H.264 (yuv420p, :data:`CRF`) at ``rate``; an odd width or height is padded by
    one black row or column (H.264 in yuv420p needs even ones). Raises :class:`ExportError`
    when ffmpeg is missing or fails.
    """
    exe = ffmpeg_path()
    if exe is None:
        raise ExportError(FFMPEG_MISSING)
    m = re.search(r"#+", pattern)
    if m is None:
        raise ExportError(f"an MP4 needs a numbered frame pattern like out.####.png, got {pattern!r}")
    if step != 1:
        raise ExportError(f"an MP4 preview needs consecutive frames (step 1), got step {step}")
    if n_frames is not None and (isinstance(n_frames, bool) or not isinstance(n_frames, numbers.Integral) or n_frames < 1):
        raise ExportError(f"an MP4 needs n_frames >= 1 (a whole number), got {n_frames!r}")
    # ffmpeg's image-sequence pattern: a literal % is %%; -pattern_type sequence, not glob
    ff = (pattern[: m.start()].replace("%", "%%") + f"%0{len(m.group(0))}d" + pattern[m.end():].replace("%", "%%"))
    out = Path(out)
    with atomic_path(out) as tmp:
        cmd = [exe, "-y", "-loglevel", "error", "-framerate", f"{rate:g}", "-start_number", str(start),
               "-pattern_type", "sequence", "-i", ff, *(() if n_frames is None else ("-frames:v", str(int(n_frames)))),
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-pix_fmt", "yuv420p", "-c:v", "libx264", "-crf", str(CRF), str(tmp)]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise ExportError(f"ffmpeg failed with status {res.returncode}: {res.stderr.strip()[:300]}")
    return out
