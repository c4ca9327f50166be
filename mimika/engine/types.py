"""Shape-named array aliases used in signatures across the engine.

The names carry the shape in words; the docstrings give it exactly. Letters: n vertices,
m markers, F frames, T marker triangles, k fiducials.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "Points",
    "Frames",
    "Faces",
    "Triangles",
    "Influences",
    "Weights",
    "Mask",
    "Transforms",
]

Points = npt.NDArray[np.floating]  # (n, 3) or (m, 3), mm
Frames = npt.NDArray[np.floating]  # (F, m, 3), mm, NaN where a marker is missing
Faces = npt.NDArray[np.integer]  # (f, 3) vertex indices
Triangles = npt.NDArray[np.integer]  # (T, 3) marker indices
Influences = npt.NDArray[np.int32]  # (n, 6) marker indices, largest weight first
Weights = npt.NDArray[np.float32]  # (n, 6), rows sum to 1 on expressive vertices
Mask = npt.NDArray[np.bool_]  # (n,)
Transforms = npt.NDArray[np.floating]  # (F, 4, 4) rigid head transforms, column vectors
