"""Coloured GLB views of a rig's weights (for a TD to look at in any glTF viewer).

Two views of one :class:`~mimika.engine.Rig`, written as the rig's rest mesh with per-vertex
colours (glTF ``COLOR_0``, 8-bit sRGB RGBA):

* dominant marker: each expressive vertex takes the colour of its largest-weight marker, from a
  fixed palette of distinct colours (marker i always has colour i); static vertices are grey;
* heat map of one marker's weight: white at 0, toward red at +1, toward blue for negative
  weights (full blue at ``-neg_scale``), so the small negative lobes of Eq. 7 are visible;
  static vertices grey.

With a neck blend (:mod:`mimika.engine.neck`) a static vertex goes from grey toward dark teal
with its body weight, so the band and the body show in both views.
"""

from __future__ import annotations

import colorsys
import os
from pathlib import Path

import numpy as np
import trimesh

from mimika._atomic import atomic_path
from mimika.engine.rig import Rig
from mimika.errors import ExportError

__all__ = ["marker_palette", "dominant_colors", "weight_heat_colors", "write_weight_glb", "STATIC_GREY", "BODY_TEAL"]

#: Colour of static vertices (RGBA, 8-bit).
STATIC_GREY = np.array([128, 128, 128, 255], dtype=np.uint8)
#: Colour of a neck blend's body (body weight 1; the band blends from grey), RGBA 8-bit: a dark
#: teal, apart from the heat map's white-red-blue scale (blue is a negative weight there).
BODY_TEAL = np.array([40, 120, 110, 255], dtype=np.uint8)


def _static_colors(rig: Rig) -> np.ndarray:
    """(s, 4) uint8 colours of the static vertices: grey, toward BODY_TEAL with a neck blend's body weight."""
    n = int(rig.static.sum())
    if not rig.has_neck:
        return np.broadcast_to(STATIC_GREY, (n, 4))
    b = rig.body_weight[rig.static].astype(np.float64)[:, None]
    return np.round((1 - b) * STATIC_GREY + b * BODY_TEAL).astype(np.uint8)


def marker_palette(m: int) -> np.ndarray:
    """(m, 4) uint8 RGBA: distinct colours, golden-ratio hue steps, two lightness bands."""
    out = np.empty((m, 4), dtype=np.uint8)
    for i in range(m):  # m markers, not vertices
        h = (i * 0.618033988749895) % 1.0
        lum = 0.5 if i % 2 == 0 else 0.38
        r, g, b = colorsys.hls_to_rgb(h, lum, 0.85)
        out[i] = (round(r * 255), round(g * 255), round(b * 255), 255)
    return out


def dominant_colors(rig: Rig) -> np.ndarray:
    """(n, 4) uint8: the palette colour of each vertex's largest-weight marker; static grey
    (toward teal with a neck blend's body weight)."""
    pal = marker_palette(rig.n_markers)
    col = pal[rig.influences[:, 0]]
    col[rig.static] = _static_colors(rig)
    return col


def weight_heat_colors(rig: Rig, label: str, *, neg_scale: float = 0.25) -> np.ndarray:
    """(n, 4) uint8 heat map of marker ``label``'s weight (white 0, red +1, blue -neg_scale)."""
    k = rig.index(label)
    w = np.where(rig.influences == k, rig.weights.astype(np.float64), 0.0).sum(axis=1)  # (n,)
    pos = np.clip(w, 0.0, 1.0)
    neg = np.clip(-w / neg_scale, 0.0, 1.0)
    rgb = np.ones((len(w), 3))
    rgb[:, 1] -= pos  # white -> red
    rgb[:, 2] -= pos
    rgb[:, 0] -= neg  # white -> blue
    rgb[:, 1] -= neg
    rgb = np.clip(rgb, 0.0, 1.0)
    col = np.empty((len(w), 4), dtype=np.uint8)
    col[:, :3] = np.round(rgb * 255).astype(np.uint8)
    col[:, 3] = 255
    col[rig.static] = _static_colors(rig)
    return col


def write_weight_glb(path: str | os.PathLike, rig: Rig, *, marker: str | None = None) -> Path:
    """Write the rig's rest mesh with weight colours as a binary glTF (``.glb``), atomically.

    Parameters
    ----------
    path : path ending in ``.glb``
    rig : Rig
    marker : str, optional
        A marker label: a heat map of its weight; default the dominant-marker view.

    Returns
    -------
    Path written. Units are the rig's (mm); glTF viewers assume metres, so the face looks
    large but unscaled geometry keeps vertex ids and positions exact.
    """
    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise ExportError(f"a weight view is written as .glb, got {path.name!r}")
    colors = dominant_colors(rig) if marker is None else weight_heat_colors(rig, marker)
    mesh = trimesh.Trimesh(rig.vertices, rig.faces, vertex_colors=colors, process=False)
    data = mesh.export(file_type="glb")
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return path
