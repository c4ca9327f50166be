"""Test scenes for rendering: the scanned head (mesh contract) rigged and driven by a real take.

The head comes from ``mimika.io.read_mesh`` (the mesh contract): vertices welded by position,
in mm (scale 43 from its sidecar), per-corner UVs, the colour texture.

Marker placement (a documented simple placement until the retarget code replaces it): the
take is head-stabilised (``mimika.engine.stabilize``); its neutral frame (frame 0) is
translated so that the nose-tip marker (``NoseHead``) lands on the scan's nose tip (the vertex
with the largest z), without rotation or scale (both are in mm, both face +Z, +Y up), and each
marker is snapped to its nearest scan vertex.

Rig (a test fixture, not a product feature; ``mimika.engine.build_rig`` is the real one): each
vertex within 25 mm of a marker is expressive, with its six nearest markers and
inverse-square-distance weights normalised to 1; the rest is static. The golden images use this
fixture so that they do not change when the rig builder is tuned.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from scipy.spatial import Delaunay, cKDTree

from mimika.engine.records import Take
from mimika.engine.rig import Rig
from mimika.engine.stabilize import stabilize
from mimika.io.layout import read_layout
from mimika.io.mesh import read_mesh

ROOT = Path(__file__).resolve().parents[2]
HEAD = ROOT / "samples" / "lee-perry-smith-head" / "LeePerrySmith.glb"
LAYOUT = ROOT / "samples" / "animface" / "animface41.layout.toml"


@lru_cache(maxsize=1)
def head_mesh() -> trimesh.Trimesh:
    """The scanned head through ``mimika.io.read_mesh`` (welded, mm, per-corner UVs, texture)."""
    return read_mesh(HEAD)


def read_csv_take(path) -> Take:
    """A take from the AnimFace CSV (Frame, Time_s, <label>_X/Y/Z ...), mm, 60 Hz."""
    path = Path(path)
    header = path.read_text().split("\n", 1)[0].split(",")
    labels = tuple(h[:-2] for h in header[2::3])
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    pos = data[:, 2:].reshape(len(data), len(labels), 3)
    return Take(labels=labels, positions=pos, rate=60.0, first_frame=int(data[0, 0]), source=str(path))


@lru_cache(maxsize=1)
def layout():
    return read_layout(LAYOUT)


def place_on_head(neutral: np.ndarray, labels) -> dict[str, np.ndarray]:
    """Neutral marker positions (m, 3) of a stabilised take -> head-space positions near the scan."""
    mesh = head_mesh()
    v = np.asarray(mesh.vertices)
    tip = v[np.argmax(v[:, 2])]
    labels = list(labels)
    nose = neutral[labels.index("NoseHead")]
    offset = tip + np.array([0.0, 0.0, 4.0]) - nose
    return {lab: neutral[i] + offset for i, lab in enumerate(labels)}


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
def jaw_scene(take_name: str = "Jaw"):
    """(rig, head-space marker positions (F, m, 3) in rig order, head transforms (F, 4, 4), take).

    Frame 0 is the rest pose exactly (``pos[0] == rig.rest_markers``). The head transforms are
    the stabilisation's, relative to the neutral frame and conjugated into the scan's space, so
    the head moves about the scan as the performer's moved about the neutral pose.
    """
    take = read_csv_take(ROOT / "samples" / "animface" / f"{take_name}.csv")
    lay = layout()
    head, T = stabilize(take, lay)
    placed = place_on_head(head.positions[0], head.labels)
    v = np.asarray(head_mesh().vertices)
    _, near = cKDTree(v).query(np.array(list(placed.values())))
    markers = {lab: v[j] for lab, j in zip(placed, near)}
    rig = fixture_rig(head_mesh(), markers)
    order = rig.order_of(head.labels)
    pos = head.positions[:, order] - head.positions[:1, order] + rig.rest_markers  # (F, m, 3)
    offset = placed[head.labels[0]] - head.positions[0, 0]
    # x_capture = T x_head  =>  in scan space: S T0^-1 T S^-1 with S = translation by offset
    S = np.eye(4)
    S[:3, 3] = offset
    Si = np.eye(4)
    Si[:3, 3] = -offset
    T0 = np.linalg.inv(T[0])
    Hs = S @ (T0[None] @ T) @ Si  # (F, 4, 4)
    return rig, pos, Hs, take
