"""Overlay geometry and colours: marker spheres by group, marker-triangle lines, weight maps.

Pure numpy; the renderer draws what these return. Colours are linear RGB in [0, 1] and are
chosen deterministically (a fixed palette indexed by sorted group names or marker index).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import trimesh

from mimika.render.images import srgb_to_linear

__all__ = ["PALETTE", "sphere", "group_colors", "triangle_edges", "weight_map_colors", "STATIC_COLOR", "BODY_COLOR"]

#: 12 distinct sRGB colours (a Tableau-like palette), stored linear.
PALETTE = srgb_to_linear(
    np.array(
        [
            [0.12, 0.47, 0.71], [1.00, 0.50, 0.05], [0.17, 0.63, 0.17], [0.84, 0.15, 0.16],
            [0.58, 0.40, 0.74], [0.55, 0.34, 0.29], [0.89, 0.47, 0.76], [0.50, 0.50, 0.50],
            [0.74, 0.74, 0.13], [0.09, 0.75, 0.81], [0.98, 0.75, 0.00], [0.40, 0.76, 0.65],
        ]
    )
)
#: Colour of vertices outside the expressive area in a weight map (linear).
STATIC_COLOR = srgb_to_linear(np.array([0.35, 0.35, 0.37]))
#: Colour of a neck blend's body in a weight map (linear, the GLB views' dark teal); the band
#: blends from STATIC_COLOR.
BODY_COLOR = srgb_to_linear(np.array([40, 120, 110]) / 255.0)


def sphere(subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A unit icosphere: (k, 3) float32 vertices (also its normals) and (t, 3) int32 faces."""
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices, dtype=np.float32), np.asarray(s.faces, dtype=np.int32)


def group_colors(labels, groups: Mapping[str, tuple[str, ...]] | None = None) -> np.ndarray:
    """(m, 3) float32 linear colour per marker: its first group (in sorted order) from the palette.

    Markers in no group (or with no ``groups`` given) are coloured by their own index.
    Groups named ``rigid`` are skipped when a marker has another group, so regions show.
    """
    labels = list(labels)
    groups = dict(groups or {})
    names = sorted(groups)
    out = np.empty((len(labels), 3), dtype=np.float32)
    for i, lab in enumerate(labels):  # m labels (a few dozen), not vertices
        mine = [g for g in names if lab in groups[g]]
        if len(mine) > 1 and "rigid" in mine:
            mine.remove("rigid")
        k = names.index(mine[0]) if mine else i
        out[i] = PALETTE[k % len(PALETTE)]
    return out


def triangle_edges(triangles) -> np.ndarray:
    """(e, 2) int32 unique undirected edges of (T, 3) marker triangles, sorted."""
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0).astype(np.int32)


def weight_map_colors(influences, weights, static, body=None) -> np.ndarray:
    """(n, 3) float32 linear colour per vertex: its dominant marker's palette colour.

    The dominant marker is the one with the largest weight (``influences[:, 0]``, the rig's
    sort order); the colour is shaded by that weight so blends show; static vertices are grey,
    toward teal with ``body`` (a neck blend's (n,) body weights, optional).
    """
    infl = np.asarray(influences)
    w = np.asarray(weights, dtype=np.float32)
    st = np.asarray(static, dtype=bool)
    dom = infl[:, 0]
    col = PALETTE[dom % len(PALETTE)].astype(np.float32)  # (n, 3)
    strength = np.clip(w[:, 0], 0.0, 1.0)[:, None]
    col = col * (0.35 + 0.65 * strength)
    col[st] = STATIC_COLOR
    if body is not None:
        b = np.asarray(body, dtype=np.float32)[st, None]
        col[st] = (1 - b) * STATIC_COLOR + b * BODY_COLOR
    return col.astype(np.float32)
