"""Test scenes for the USD export: the scanned head driven by a real AnimFace take.

The take's markers are stabilised with the layout's rigid markers (METHOD.md §10), and their
neutral frame is put onto the scan by a similarity fit (Umeyama) of the layout's fiducial
markers onto the scan's landmarks (samples/lee-perry-smith-head/landmarks.json). Motion on the
head is that similarity applied to the stabilised markers; the head transforms are the
stabilisation's, composed with the rigid part of the fit's inverse (so they stay rigid).

Two rigs: the real one from :func:`mimika.engine.build.build_rig`, and a hand-made valid Rig
(six nearest markers with inverse-distance weights, static vertices far from every marker, a
few negative weights) for exercising static rows and weight handling independently of the
builder.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from mimika.engine.deform import apply_transforms
from mimika.engine.rig import Rig
from mimika.engine.records import Take
from mimika.engine.rigid import invert_transforms, umeyama
from mimika.engine.stabilize import stabilize
from mimika.io.c3d import read_c3d, write_c3d
from mimika.io.layout import read_layout
from mimika.io.mesh import read_mesh

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "samples"
HEAD = SAMPLES / "lee-perry-smith-head" / "LeePerrySmith.glb"
LANDMARKS = SAMPLES / "lee-perry-smith-head" / "landmarks.json"
LAYOUT = SAMPLES / "animface" / "animface41.layout.toml"


@dataclass(frozen=True)
class Motion:
    """A take placed on the head: positions (F, m, 3) head space in ``labels`` order, mm;
    head_transforms (F, 4, 4) rigid, head space -> capture space; rate Hz; first_frame."""

    labels: tuple[str, ...]
    positions: np.ndarray
    head_transforms: np.ndarray
    rate: float
    first_frame: int
    neutral: np.ndarray  # (m, 3) the neutral frame on the head, mm


@functools.lru_cache(maxsize=None)
def head_mesh():
    return read_mesh(HEAD)


@functools.lru_cache(maxsize=None)
def layout():
    return read_layout(LAYOUT)


@functools.lru_cache(maxsize=None)
def placed_take(name: str = "Jaw") -> Motion:
    lay = layout()
    take = read_c3d(SAMPLES / "animface" / f"{name}.c3d")
    head, T = stabilize(take, lay, neutral_frame=0)
    points = json.loads(LANDMARKS.read_text())["points"]
    fid = [(lab, fname) for lab, fname in lay.fiducials.items() if lab in take.labels and fname in points]
    src = np.array([head.positions[0, head.index(lab)] for lab, _ in fid])  # (k, 3) take head space
    dst = np.array([points[fname] for _, fname in fid])  # (k, 3) scan
    S = umeyama(src, dst)  # similarity, take head space -> scan
    pos = apply_transforms(head.positions, S)  # (F, m, 3) on the scan
    s = np.cbrt(np.linalg.det(S[:3, :3]))
    G = np.eye(4)
    G[:3, :3] = S[:3, :3].T / s  # rigid part of S^-1: scan -> take head space
    G[:3, 3] = -G[:3, :3] @ S[:3, 3]
    H = T @ G  # (F, 4, 4) scan head space -> capture space, rigid
    return Motion(take.labels, pos, H, take.rate, take.first_frame, pos[0])


@functools.lru_cache(maxsize=None)
def built_rig(name: str = "Jaw") -> Rig:
    """The real rig: build_rig on the scan with the take's neutral frame placed on it."""
    from mimika.engine.build import build_rig  # the rig builder (another engineer's module)

    mot = placed_take(name)
    return build_rig(head_mesh(), dict(zip(mot.labels, mot.neutral)), layout())


def handmade_rig(vertices, faces, rest_markers, labels, *, static_mm: float = 45.0, negative_every: int = 7) -> Rig:
    """A valid Rig: six nearest markers, inverse-distance weights, rows sorted, sum 1.

    Vertices farther than ``static_mm`` from every marker are static; every
    ``negative_every``-th vertex gets a negative sixth weight (none when 0).
    """
    V = np.asarray(vertices, dtype=np.float64)
    M = np.asarray(rest_markers, dtype=np.float64)
    d, idx = cKDTree(M).query(V, k=6)  # (n, 6)
    w = 1.0 / (d + 1.0)
    neg = np.zeros(len(V), dtype=bool)
    if negative_every:
        neg[::negative_every] = True
    w[neg, 5] *= -0.5
    w /= w.sum(axis=1, keepdims=True)
    static = d[:, 0] > static_mm
    order = np.argsort(-w, axis=1, kind="stable")
    w = np.take_along_axis(w, order, axis=1)
    idx = np.take_along_axis(idx, order, axis=1)
    w[static] = 0.0
    idx[static] = 0
    return Rig(
        labels=tuple(labels),
        rest_markers=M,
        vertices=V,
        faces=np.asarray(faces),
        triangles=np.zeros((0, 3), dtype=np.int32),
        owner=np.where(static, -1, 0).astype(np.int32),
        influences=idx.astype(np.int32),
        weights=w.astype(np.float32),
        static=static,
    )


@functools.lru_cache(maxsize=None)
def handmade_head_rig(name: str = "Jaw") -> Rig:
    mesh = head_mesh()
    mot = placed_take(name)
    return handmade_rig(mesh.vertices, mesh.faces, mot.neutral, mot.labels)


def take_files(d: Path, rows: slice):
    """The hand-made head rig saved in ``d`` and two C3D takes on the scan of the Jaw take's
    ``rows`` (first file frame 1): ``still`` in head space, ``moving`` with the head motion
    (identity at the first row). Returns (rig, rig_path, still, moving)."""
    jaw = placed_take("Jaw")
    rig = handmade_head_rig("Jaw")
    rig_path = rig.save(d / "head.rig.npz")
    still = write_c3d(Take(jaw.labels, jaw.positions[rows], jaw.rate, first_frame=1), d / "still.c3d")
    G = jaw.head_transforms[rows] @ invert_transforms(jaw.head_transforms[rows][0])
    moving = write_c3d(Take(jaw.labels, apply_transforms(jaw.positions[rows], G), jaw.rate, first_frame=1), d / "moving.c3d")
    return rig, rig_path, Path(still), Path(moving)


def assert_extents_bound_the_skinned_mesh(path, tol_mm: float = 1e-3):
    """The SkelRoot's extent at every time code is the bounds of the mesh as UsdSkel skins it;
    returns (time codes, skinned points) and the stage (kept open for more checks)."""
    from numpy.testing import assert_allclose
    from pxr import Usd, UsdGeom

    from mimika.io.usd import skinned_points

    times, P = skinned_points(path)
    stage = Usd.Stage.Open(str(path))
    ext = UsdGeom.Boundable(stage.GetPrimAtPath("/Face")).GetExtentAttr()
    E = np.stack([np.asarray(ext.Get(Usd.TimeCode(t))) for t in times])  # (F, 2, 3)
    assert_allclose(E[:, 0], P.min(axis=1), atol=tol_mm)
    assert_allclose(E[:, 1], P.max(axis=1), atol=tol_mm)
    return times, P, stage, ext
