"""Image files for rendered frames: PNG (8-bit sRGB) and OpenEXR (linear float + Z + normals).

Every writer is atomic (a temporary file beside the target, then a rename). OpenEXR is given
C-contiguous float32 arrays only: OpenEXR 3.5 writes a non-contiguous array as garbage without
an error (docs ENVIRONMENT.md).

EXR channels written by :func:`write_exr`:

``R, G, B, A``
    linear scene-referred colour (the ``RGBA`` group).
``Z``
    distance along the view axis in scene units (mm); ``inf`` where no surface.
``N.X, N.Y, N.Z``
    unit surface normal in scene (world) space; 0 where no surface.
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import os
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import OpenEXR
from PIL import Image

from mimika._atomic import PNG_COMPRESS_LEVEL, atomic_path
from mimika.errors import ExportError, RenderError

__all__ = [
    "srgb_to_linear",
    "linear_to_srgb",
    "write_png",
    "read_png",
    "write_exr",
    "read_exr",
    "read_image",
]


def srgb_to_linear(c) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear (IEC 61966-2-1), float32."""
    c = np.asarray(c, dtype=np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(c) -> np.ndarray:
    """Linear values -> sRGB encoding in [0, 1] (clamped), float32."""
    c = np.clip(np.asarray(c, dtype=np.float32), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055).astype(np.float32)


def write_png(path: str | os.PathLike, rgba) -> Path:
    """Write an (H, W, 4) or (H, W, 3) uint8 image as PNG, atomically. Returns the path.

    PNG has no timestamp chunk here, so equal pixels give byte-identical files.
    """
    a = np.asarray(rgba)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ExportError(f"a PNG frame must be (H, W, 3|4) uint8, got {a.shape} {a.dtype}")
    if 0 in a.shape[:2]:
        raise ExportError(f"a PNG frame must be at least 1x1 pixels, got {a.shape[1]}x{a.shape[0]}")
    path = Path(path)
    img = Image.fromarray(np.ascontiguousarray(a), mode="RGBA" if a.shape[2] == 4 else "RGB")
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return path


def read_png(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 4) uint8 RGBA of a PNG (RGB gets alpha 255; grey is expanded)."""
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode.startswith("I") or im.mode == "F":  # 16/32-bit grey: convert() would clip it to 8 bits
                raise RenderError(f"{path}: expected an 8-bit PNG (grey, RGB or RGBA), got mode {im.mode!r} (16-bit or more); "
                                  "compare EXRs, or 8-bit PNGs, instead")
            return np.asarray(im.convert("RGBA"), dtype=np.uint8).copy()
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as exc:
        raise RenderError(f"{path}: expected a readable PNG image, got {exc}") from None


def write_exr(path: str | os.PathLike, rgba, *, z=None, normals=None) -> Path:
    """Write linear float RGBA, optional Z and normals to OpenEXR, atomically.

    Parameters
    ----------
    rgba : (H, W, 4) float, linear
    z : (H, W) float, scene units, optional
    normals : (H, W, 3) float, optional (channels ``N.X``, ``N.Y``, ``N.Z``)
    """
    c = np.asarray(rgba)
    if c.ndim != 3 or c.shape[2] != 4:
        raise ExportError(f"EXR RGBA must be (H, W, 4), got {c.shape}")
    H, W = c.shape[:2]
    if 0 in (H, W):
        raise ExportError(f"an EXR image must be at least 1x1 pixels, got {W}x{H}")
    channels = {"RGBA": np.ascontiguousarray(c, dtype=np.float32)}
    if z is not None:
        zz = np.asarray(z)
        if zz.shape != (H, W):
            raise ExportError(f"EXR Z must be ({H}, {W}), got {zz.shape}")
        channels["Z"] = np.ascontiguousarray(zz, dtype=np.float32)
    if normals is not None:
        nn = np.asarray(normals)
        if nn.shape != (H, W, 3):
            raise ExportError(f"EXR normals must be ({H}, {W}, 3), got {nn.shape}")
        for i, axis in enumerate("XYZ"):
            channels[f"N.{axis}"] = np.ascontiguousarray(nn[..., i], dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    path = Path(path)
    with atomic_path(path) as tmp:
        try:
            with _held_c_output():
                OpenEXR.File(header, channels).write(str(tmp))
        except RuntimeError as exc:  # a full disk, a file-size limit: OpenEXR's message names the temporary
            reason = str(exc).rsplit(". ", 1)[-1].strip().rstrip(".") or type(exc).__name__
            raise ExportError(f"{path}: OpenEXR could not write it ({reason})") from None
    return path


#: One redirection of the process's file descriptors at a time (read_exr from several threads).
_FD_LOCK = threading.Lock()


def _flush_c_streams() -> None:
    with contextlib.suppress(OSError, AttributeError, TypeError):
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def _held_c_output() -> Iterator[Callable[[], str]]:
    """Hold back what OpenEXR prints besides raising: its C core's errors on file descriptor 2,
    its Python binding's warnings through ``sys.stdout``. So a bad file gives mimika's one line,
    not six. Yields a function that returns what was held back. Where a descriptor cannot
    be duplicated (closed), nothing is redirected."""
    with _FD_LOCK, tempfile.TemporaryFile() as sink:
        saved: list[tuple[int, int]] = []
        try:
            for fd, stream in ((1, sys.stdout), (2, sys.stderr)):  # the C library writes to 1 and 2
                with contextlib.suppress(AttributeError, OSError, ValueError):
                    stream.flush()  # Python's buffered text first, where it goes there
                try:
                    saved.append((fd, os.dup(fd)))
                except OSError:  # closed: nothing to hold back
                    continue
                os.dup2(sink.fileno(), fd)

            said = io.StringIO()  # the Python binding prints its warnings through sys.stdout

            def held() -> str:
                sink.seek(0)
                return said.getvalue() + sink.read().decode("utf-8", "replace")

            with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
                yield held
        finally:
            _flush_c_streams()  # C++ iostreams buffer in C's stdio: out before the descriptors go back
            for fd, keep in saved:
                os.dup2(keep, fd)
                os.close(keep)


def read_exr(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read an EXR into ``{"RGBA": (H, W, 4), "Z": (H, W), "N": (H, W, 3)}`` float32 (those present).

    Channels named otherwise are returned under their own names.
    """
    with _held_c_output() as held:
        try:
            f = OpenEXR.File(str(path))
            ch = {k: np.asarray(v.pixels) for k, v in f.channels().items()}
        except FileNotFoundError:
            raise
        except (OSError, RuntimeError, ValueError) as exc:
            said = next((ln.strip() for ln in held().splitlines() if "EXR_ERR" in ln or "rror" in ln), "")
            raise RenderError(f"{path}: expected a readable OpenEXR image, got {exc}" + (f" (OpenEXR: {said})" if said else "")) from None
    out: dict[str, np.ndarray] = {}
    if "RGBA" in ch:
        out["RGBA"] = ch.pop("RGBA").astype(np.float32)
    elif "RGB" in ch:
        rgb = ch.pop("RGB").astype(np.float32)
        out["RGBA"] = np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=2)
    if all(f"N.{a}" in ch for a in "XYZ"):
        out["N"] = np.stack([ch.pop(f"N.{a}") for a in "XYZ"], axis=-1).astype(np.float32)
    out.update({k: v.astype(np.float32) for k, v in ch.items()})
    return out


def _exr_rgba(channels: dict[str, np.ndarray], path) -> np.ndarray:
    """The ``RGBA`` of :func:`read_exr`'s ``channels`` (read from ``path``), or a RenderError."""
    if "RGBA" not in channels:
        raise RenderError(f"{path}: expected RGBA channels in the EXR, got {sorted(channels)}")
    return channels["RGBA"]


def read_image(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 4) pixels of a PNG (uint8) or the RGBA of an EXR (float32, linear)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".png":
        return read_png(path)
    if suffix == ".exr":
        return _exr_rgba(read_exr(path), path)
    raise RenderError(f"{path}: expected a .png or .exr image, got {suffix or 'no suffix'!r}")
