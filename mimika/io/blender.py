"""A Blender import script for a USD export (docs/usd.md, "DCC notes").

Blender's USD importer takes the frame range from the file but keeps the scene at 24 fps, so a
60 Hz take plays at 40 % speed, and its Python has no ``pxr`` to read the rate. The script
:func:`write_blender_script` writes imports one export and sets the scene's rate, written into
it when the export is made::

    blender --python jaw_blender.py          # or: blender -b scene.blend --python jaw_blender.py

It finds the USD beside itself (by the relative path from the script's folder, also when run
from Blender's Text Editor; the absolute path is the fallback), imports it into the current
scene with its skeleton and blend shapes, and sets the scene's ``render.fps`` / ``fps_base`` (a
rate like 59.94 Hz keeps its fraction) and frame range: in a populated shot that retimes the
scene. File names enter the script as Python string literals only.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mimika import __version__
from mimika._atomic import atomic_open, check_output_path
from mimika.engine._checks import is_number, is_whole
from mimika.errors import ExportError

__all__ = ["write_blender_script", "blender_script", "check_script_path"]

_TEMPLATE = '''\
# Written by mimika {version}: imports a USD export into Blender with its rate ({rate:g} fps), which
# Blender's USD importer leaves at the scene's (24 fps); it sets the scene's rate and frame range.
# Run: blender --python {script!r}   (or from Blender's Text Editor, opened from its file)
import os

import bpy

USD = {relative!r}  # relative to this script's folder
USD_ABSOLUTE = {absolute!r}
SCRIPT = {script!r}
RATE = {rate!r}  # frames per second, the take's
FRAME_START, FRAME_END = {start!r}, {end!r}


def _usd_path():
    """The USD beside this script: by __file__, by the Text Editor's text block of this script
    (whose __file__ is the block's name), then the path it was written for."""
    folders = [os.path.dirname(os.path.abspath(__file__))] if "__file__" in globals() else []
    folders += [os.path.dirname(bpy.path.abspath(t.filepath)) for t in bpy.data.texts
                if t.filepath and os.path.basename(bpy.path.abspath(t.filepath)) == SCRIPT]
    for folder in folders:
        if os.path.exists(os.path.join(folder, USD)):
            return os.path.join(folder, USD)
    return USD_ABSOLUTE


path = _usd_path()
try:
    result = bpy.ops.wm.usd_import(filepath=path, import_skeletons=True, import_blendshapes=True, set_frame_range=True)
except RuntimeError as exc:
    raise RuntimeError(f"Blender's USD import of {{path}} failed: {{exc}}") from None
if "FINISHED" not in result:
    raise RuntimeError(f"Blender's USD import of {{path}} failed: {{result}}")
scene = bpy.context.scene
scene.render.fps = max(int(round(RATE)), 1)
scene.render.fps_base = scene.render.fps / RATE
scene.frame_start, scene.frame_end = FRAME_START, FRAME_END
'''


def blender_script(script_path, usd_path, *, rate: float, start: int, end: int) -> str:
    """The text of :func:`write_blender_script`'s script (see there)."""
    if not (is_number(rate) and 0 < float(rate) < np.inf):
        raise ExportError(f"rate must be a positive finite number of Hz, got {rate!r}")
    if not (is_whole(start) and is_whole(end)) or int(end) < int(start):
        raise ExportError(f"the frame range must be whole frame numbers, start <= end, got {start!r}..{end!r}")
    script, usd = Path(script_path).resolve(), Path(usd_path).resolve()
    try:
        relative = os.path.relpath(usd, script.parent)
    except ValueError:  # another drive (Windows): the absolute path alone
        relative = str(usd)
    return _TEMPLATE.format(version=__version__, script=script.name, relative=relative, absolute=str(usd),
                            rate=float(rate), start=int(start), end=int(end))


def check_script_path(path, *, name: str = "a Blender script") -> Path:
    """``path`` as a Path when it names a ``.py`` file; an :class:`ExportError` naming it as
    ``name`` (a command's ``--blender-script``) otherwise. Commands call it before any work."""
    p = Path(path)
    if p.suffix.lower() != ".py":
        raise ExportError(f"{name} must name a .py file, got {p.name!r}")
    return p


def write_blender_script(path, usd_path, *, rate: float, start: int, end: int) -> Path:
    """Write a Python script that imports ``usd_path`` into Blender at ``rate`` fps, atomically.

    Parameters
    ----------
    path : str or PathLike
        The script, ``.py``.
    usd_path : str or PathLike
        The USD export it imports.
    rate : float
        Frames per second (the take's).
    start, end : int
        The frame range (the export's first and last time codes).
    """
    path = check_output_path(check_script_path(path))
    text = blender_script(path, usd_path, rate=rate, start=start, end=end)
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return path
