"""Synthetic surfaces and the ICT neutral face for the triangulation and association tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from mimika.engine.meshgraph import nearest_vertices

ICT = Path(__file__).resolve().parents[2] / "samples" / "ict-facekit" / "ict_expressions_53.npz"


def grid(n: int = 61, half: float = 60.0, *, alternate: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A flat square grid in z = 0 (mm), triangles facing +Z; (vertices (n*n, 3), faces)."""
    g = np.linspace(-half, half, n)
    X, Y = np.meshgrid(g, g)
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    idx = np.arange(X.size).reshape(X.shape)
    q = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]], axis=-1).reshape(-1, 4)
    if alternate:  # flip the diagonal of every other quad
        flip = (np.arange(len(q)) + np.arange(len(q)) // (n - 1)) % 2 == 1
        q[flip] = q[flip][:, [1, 2, 3, 0]]
    f = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return v, f


def cylinder(radius: float = 80.0, n_around: int = 120, n_up: int = 61, height: float = 160.0):
    """A closed-around open-ended cylinder about +Y, outward faces; (vertices, faces)."""
    th = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    y = np.linspace(-height / 2, height / 2, n_up)
    T, Y = np.meshgrid(th, y)
    v = np.stack([radius * np.sin(T).ravel(), Y.ravel(), radius * np.cos(T).ravel()], axis=1)
    idx = np.arange(T.size).reshape(T.shape)
    nxt = np.roll(idx, -1, axis=1)
    q = np.stack([idx[:-1], nxt[:-1], nxt[1:], idx[1:]], axis=-1).reshape(-1, 4)
    f = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return v, f


def sphere(radius: float = 90.0, subdivisions: int = 4):
    """An icosphere (trimesh), outward faces; (vertices, faces)."""
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def ict_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ICT neutral in mm (cm x 10), quads split into triangles; (vertices, faces, landmarks68)."""
    d = np.load(ICT, allow_pickle=False)
    v = d["neutral"].astype(np.float64) * 10.0
    fq = d["faces_quad"].astype(np.int64)
    tri = fq[fq[:, 3] < 0][:, :3]
    q = fq[fq[:, 3] >= 0]
    f = np.concatenate([tri, q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return v, f, d["landmarks_multipie68"].astype(np.int64)


#: Multi-PIE landmarks used as markers on ICT: brows, nose, eyes (upper/lower lid), outer lips, jaw.
ICT_LANDMARKS = (17, 19, 21, 22, 24, 26, 27, 30, 31, 33, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47,
                 48, 50, 51, 52, 54, 56, 57, 58, 2, 4, 6, 8, 10, 12, 14)  # fmt: skip

ICT_GROUPS = {
    "upper_lip": ("lm50", "lm51", "lm52"),
    "lower_lip": ("lm56", "lm57", "lm58"),
    "upper_eyelid_R": ("lm37", "lm38"),
    "lower_eyelid_R": ("lm40", "lm41"),
    "upper_eyelid_L": ("lm43", "lm44"),
    "lower_eyelid_L": ("lm46", "lm47"),
}


def ict_markers(v: np.ndarray, lm: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """Marker labels and marker vertices on ICT: landmarks, cheeks between jaw and nose/mouth, forehead."""
    names = [f"lm{i}" for i in ICT_LANDMARKS]
    mv = [int(lm[i]) for i in ICT_LANDMARKS]
    face = v[:9409]
    extra = {"cheek_R1": (1, 31), "cheek_R2": (3, 48), "cheek_R3": (2, 39), "cheek_L1": (15, 35), "cheek_L2": (13, 54), "cheek_L3": (14, 42)}
    pts = [(v[lm[i]] + v[lm[j]]) / 2 for i, j in extra.values()]
    pts += [v[lm[i]] + np.array([0.0, 25.0, -3.0]) for i in (19, 24, 21)]
    mv += [int(k) for k in nearest_vertices(face, np.array(pts))]
    names += list(extra) + ["fh0", "fh1", "fh2"]
    return tuple(names), np.asarray(mv, dtype=np.int64)
