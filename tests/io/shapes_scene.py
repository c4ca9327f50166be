"""The blend-shape test scene (tests/io/test_usd_shapes.py and the Blender tier): a real solve.

Six of the ICT face's expressions (9,409 vertices, mm) are the blendshape rig, one of them
zeroed (a shape that moves nothing), under names that USD must sanitise (spaces, a leading digit,
a case-only clash, a hyphen). A synthetic take of the rig's 40 markers (random weights; frames
``BLIND`` with no marker visible) is solved by :func:`mimika.engine.solve.solve_shapes`, and the
head moves rigidly (random transforms).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "engine"))
from _rigdata import ict_face, ict_markers  # noqa: E402

from mimika.engine import ExampleShapes, build_rig  # noqa: E402
from mimika.engine.solve import shape_points, solve_shapes  # noqa: E402

#: ICT expressions used, and the names they get
PICK = (0, 3, 10, 20, 30, 45)
NAMES = ("brow Down L", "3innerUp", "eyeBlink_L", "EyeBlink_L", "mouth-dimple", "mouthSmile_L")
EMPTY = 4  # the shape zeroed
F = 24
FIRST_FRAME = 101
RATE = 60.0
BLIND = (0, 7, 8)  # frames where no marker is visible: NaN weights


def rigid(rng, n):
    """(n, 4, 4) random rigid transforms: rotations of about 20 degrees, translations ~50 mm."""
    H = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        a = rng.normal(0, 0.2, 3)
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        th = np.linalg.norm(a)
        H[i, :3, :3] = np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * K @ K
        H[i, :3, 3] = rng.normal(0, 50, 3)
    return H


@functools.lru_cache(maxsize=1)
def blendshape_case():
    """(shapes, faces, curves, head transforms (F, 4, 4))."""
    mesh, _, deltas = ict_face()
    markers, ids, layout = ict_markers()
    rig = build_rig(mesh, markers, layout)
    d = deltas[list(PICK)].copy()
    d[EMPTY] = 0.0
    shapes = ExampleShapes(mesh.vertices, d, NAMES)
    rng = np.random.default_rng(5)
    truth = rng.uniform(0.0, 0.9, (F, len(PICK)))
    take = shape_points(shapes, truth)[:, ids]  # the markers sit on mesh vertices
    take[list(BLIND)] = np.nan
    curves = dataclasses.replace(solve_shapes(rig, shapes, take), rate=RATE, first_frame=FIRST_FRAME)
    assert np.isnan(curves.weights[list(BLIND)]).all() and np.isfinite(np.delete(curves.weights, BLIND, axis=0)).all()
    return shapes, rig.faces, curves, rigid(rng, F)
