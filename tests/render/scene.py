"""Test scenes for rendering: the scanned head rigged by the real pipeline and driven by a real take.

The head comes from ``mimika.io.read_mesh`` (the mesh contract): vertices welded by position,
in mm (scale 43 and the UV flip from its sidecar), per-corner UVs, the colour texture.

:func:`jaw_scene` is ``mimika.engine.retarget`` of an AnimFace take (C3D through
``mimika.io.read_take``) onto the head, with the target fiducials found through
``mimika.io.load_fiducial_template()``: the rig (``build_rig`` on the placed markers), the
retargeted markers in the head's space and the head motion (``Retarget.head_transforms``).
About 2.5 s, once per session. The golden images follow this pipeline: they change when the
retargeting or the rig builder changes (regenerate with ``--regen-golden`` and look at them).

:func:`fixture_rig` (a test fixture, not a product feature) rigs any mesh from given marker
positions: each vertex within 25 mm of a marker is expressive, with its six nearest markers and
inverse-square-distance weights normalised to 1. The benchmark uses it for the subdivided head.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from scipy.spatial import Delaunay, cKDTree

from mimika.engine.retarget import Retarget, retarget
from mimika.engine.rig import Rig
from mimika.io import load_fiducial_template, read_layout, read_mesh, read_take

ROOT = Path(__file__).resolve().parents[2]
HEAD = ROOT / "samples" / "lee-perry-smith-head" / "LeePerrySmith.glb"
LAYOUT = ROOT / "samples" / "animface" / "animface41.layout.toml"


@lru_cache(maxsize=1)
def head_mesh() -> trimesh.Trimesh:
    """The scanned head through ``mimika.io.read_mesh`` (welded, mm, per-corner UVs, texture)."""
    return read_mesh(HEAD)


@lru_cache(maxsize=1)
def layout():
    return read_layout(LAYOUT)


def fixture_rig(mesh: trimesh.Trimesh, markers: dict[str, np.ndarray], *, radius: float = 25.0) -> Rig:
    """A valid Rig: six nearest markers, inverse-square-distance weights (see module doc)."""
    labels = tuple(markers)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    rest = np.array([markers[k] for k in labels], dtype=np.float64)
    d, idx = cKDTree(rest).query(v, k=6)  # (n, 6) sorted nearest first
    static = d[:, 0] > radius
    w = 1.0 / np.maximum(d, 1e-3) ** 2
    w /= w.sum(axis=1, keepdims=True)
    order = np.argsort(-w, axis=1, kind="stable")
    w = np.take_along_axis(w, order, axis=1).astype(np.float32)
    idx = np.take_along_axis(idx, order, axis=1).astype(np.int32)
    w /= w.sum(axis=1, keepdims=True, dtype=np.float32)
    w[static] = 0.0
    idx[static] = 0
    from_xy = rest[:, :2]
    tris = Delaunay(from_xy).simplices.astype(np.int32)
    owner = np.where(static, -1, 0).astype(np.int32)
    return Rig(labels=labels, rest_markers=rest, vertices=v, faces=np.asarray(mesh.faces), triangles=tris,
               owner=owner, influences=idx, weights=w, static=static, provenance={"builder": "tests fixture"})


@lru_cache(maxsize=4)
def retargeted(take_name: str = "Jaw") -> Retarget:
    """``mimika.engine.retarget`` of ``samples/animface/<take_name>.c3d`` onto the scanned head."""
    take = read_take(ROOT / "samples" / "animface" / f"{take_name}.c3d")
    return retarget(take, layout(), head_mesh(), template=load_fiducial_template())


def jaw_scene(take_name: str = "Jaw"):
    """(rig, head-space marker positions (F, m, 3) in rig order, head transforms (F, 4, 4), take).

    Frame 0 is the neutral frame (``pos[0] == rig.rest_markers``); the head transforms take the
    target's head space to its capture space (identity at the neutral frame).
    """
    rt = retargeted(take_name)
    rig = rt.rig
    pos = rt.take.positions[:, rig.order_of(rt.take.labels)]
    return rig, pos, rt.head_transforms, rt.take
