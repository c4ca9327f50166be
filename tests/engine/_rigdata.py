"""Rig test data shared by tests/engine/test_weights.py, test_build.py and tests/cli/test_rig.py.

* :func:`curved_grid`: a smooth height-field surface (mm) as a triangle mesh.
* :func:`ict_face`: the ICT-FaceKit neutral face region (vertices 0..9408) in mm, with its
  expression deltas, and :func:`ict_markers`: 40 markers at chosen ICT vertices (Multi-PIE
  landmarks plus farthest-point fill) with a layout whose groups name the lips and eyelids.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from mimika.engine import MarkerLayout

ICT = Path(__file__).resolve().parents[2] / "samples" / "ict-facekit" / "ict_expressions_53.npz"
FACE_VERTICES = 9409  # ICT face region: vertices 0..9408
NARROW_FACE = 6706  # the narrow face area 0..6705

# Multi-PIE 68 landmark ids (0-based) used as markers, with groups
_LANDMARKS = {
    "BrowR_out": (17, ["brows"]), "BrowR_mid": (19, ["brows"]), "BrowR_in": (21, ["brows"]),
    "BrowL_in": (22, ["brows"]), "BrowL_mid": (24, ["brows"]), "BrowL_out": (26, ["brows"]),
    "Nasion": (27, ["rigid", "nose"]), "NoseTip": (30, ["nose"]), "AlarR": (31, ["nose"]),
    "Subnasale": (33, ["nose"]), "AlarL": (35, ["nose"]),
    "EyeR_out": (36, ["eyes"]), "EyeR_up": (37, ["upper_eyelid_R"]), "EyeR_in": (39, ["eyes"]),
    "EyeR_down": (41, ["lower_eyelid_R"]), "EyeL_in": (42, ["eyes"]), "EyeL_up": (44, ["upper_eyelid_L"]),
    "EyeL_out": (45, ["eyes"]), "EyeL_down": (46, ["lower_eyelid_L"]),
    "MouthR": (48, ["mouth"]), "UpLipR": (50, ["upper_lip"]), "UpLip": (51, ["upper_lip"]),
    "UpLipL": (52, ["upper_lip"]), "MouthL": (54, ["mouth"]), "LoLipL": (56, ["lower_lip"]),
    "LoLip": (57, ["lower_lip"]), "LoLipR": (58, ["lower_lip"]),
    "JawR2": (3, ["jaw"]), "JawR1": (5, ["jaw"]), "Chin": (8, ["jaw"]), "JawL1": (11, ["jaw"]),
    "JawL2": (13, ["jaw"]),
}
N_FILL = 8


def curved_grid(nx: int = 50, ny: int = 50, size: float = 100.0, amp: float = 8.0, bend: float = 0.002):
    """A smooth curved sheet: z = amp sin(pi x / size) cos(0.7 pi y / size) + bend (x - size/2)^2.

    Returns (vertices (nx*ny, 3) float64 mm, faces (f, 3) int64), normals toward +Z.
    """
    x = np.linspace(0.0, size, nx)
    y = np.linspace(0.0, size, ny)
    X, Y = np.meshgrid(x, y)
    Z = amp * np.sin(X / size * np.pi) * np.cos(Y / size * np.pi * 0.7) + bend * (X - size / 2) ** 2
    v = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)
    return v, f


def jittered_markers(vertices: np.ndarray, k: int, size: float, jitter: float, rng) -> np.ndarray:
    """(k*k,) vertex ids near a jittered k x k grid over [0, size]^2 (distinct)."""
    g = np.linspace(0.08 * size, 0.92 * size, k)
    gx, gy = np.meshgrid(g, g)
    pts = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(-jitter, jitter, (k * k, 2))
    d = ((vertices[None, :, :2] - pts[:, None, :]) ** 2).sum(-1)
    ids = np.argmin(d, axis=1)
    return np.unique(ids)


@lru_cache(maxsize=1)
def ict_face():
    """The ICT neutral face region in mm: (trimesh.Trimesh, expression_names, deltas (53, n, 3) mm)."""
    with np.load(ICT, allow_pickle=False) as z:
        neutral = z["neutral"][:FACE_VERTICES].astype(np.float64) * 10.0
        quads = z["faces_quad"]
        names = tuple(str(s) for s in z["expression_names"])
        deltas = z["expression_deltas"][:, :FACE_VERTICES].astype(np.float64) * 10.0
    q = quads[(quads[:, :3] < FACE_VERTICES).all(1) & ((quads[:, 3] < FACE_VERTICES))]
    tri = q[:, 3] < 0
    f = np.concatenate([q[tri, :3], q[~tri][:, [0, 1, 2]], q[~tri][:, [0, 2, 3]]]).astype(np.int64)
    mesh = trimesh.Trimesh(neutral, f, process=False)
    return mesh, names, deltas


@lru_cache(maxsize=1)
def _ict_marker_ids() -> tuple[tuple[str, ...], np.ndarray, dict]:
    mesh, _, _ = ict_face()
    with np.load(ICT, allow_pickle=False) as z:
        lm = z["landmarks_multipie68"]
    labels = list(_LANDMARKS)
    ids = [int(lm[_LANDMARKS[k][0]]) for k in labels]
    v = mesh.vertices[:NARROW_FACE]
    # farthest-point fill (forehead, cheeks) from the landmark markers, deterministic
    d = np.min(np.linalg.norm(v[:, None, :] - mesh.vertices[ids][None], axis=2), axis=1)
    groups = {k: list(g) for k, (_, g) in _LANDMARKS.items()}
    for i in range(N_FILL):
        j = int(np.argmax(d))
        ids.append(j)
        labels.append(f"Fill{i}")
        groups[f"Fill{i}"] = ["fill"]
        d = np.minimum(d, np.linalg.norm(v - v[j], axis=1))
    return tuple(labels), np.array(ids, dtype=np.int64), groups


def ict_markers():
    """(markers: label -> (3,) mm at ICT vertices, vertex ids (m,), MarkerLayout)."""
    mesh, _, _ = ict_face()
    labels, ids, groups = _ict_marker_ids()
    by_group: dict[str, list[str]] = {}
    for lab in labels:
        for g in groups[lab]:
            by_group.setdefault(g, []).append(lab)
    layout = MarkerLayout(labels=labels, groups={g: tuple(v) for g, v in by_group.items()}, name="ict-test")
    markers = {lab: mesh.vertices[i].copy() for lab, i in zip(labels, ids)}
    return markers, ids, layout
