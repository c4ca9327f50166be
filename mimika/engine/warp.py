"""The thin-plate warp through fiducials, and its Jacobian (METHOD.md §9 steps 4-5).

``scipy.interpolate.RBFInterpolator(kernel="thin_plate_spline", degree=1)`` maps the source
fiducials exactly onto the target fiducials; its degree-1 polynomial part makes it reproduce any
affine map exactly (so a uniformly scaled target gives a uniform scale, and identical fiducials
give the identity).  The Jacobian is taken by central differences, vectorised over points.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import RBFInterpolator

from mimika.engine._checks import check_positive, frozen_array
from mimika.engine.rigid import umeyama
from mimika.errors import RetargetError

__all__ = ["FiducialWarp"]


@dataclass(frozen=True, eq=False)
class FiducialWarp:
    """Thin-plate spline warp ``R^3 -> R^3`` with ``warp(source[i]) == target[i]``.

    Attributes
    ----------
    source, target : (k, 3) float64, mm
        Corresponding fiducials (k >= 4, not coplanar).
    """

    source: np.ndarray
    target: np.ndarray

    def __post_init__(self) -> None:
        src = frozen_array(self.source, name="source fiducials", dtype=np.float64, shape=(None, 3), allow_nan=False)
        dst = frozen_array(self.target, name="target fiducials", dtype=np.float64, shape=src.shape, allow_nan=False)
        if len(src) < 4:
            raise RetargetError(f"a fiducial warp needs >= 4 shared fiducials, got {len(src)}")
        centred = src - src.mean(axis=0)
        sv = np.linalg.svd(centred, compute_uv=False)
        gap = np.where(np.eye(len(src), dtype=bool), np.inf, np.linalg.norm(src[:, None] - src[None], axis=-1))  # k <= 14
        i, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
        if gap[i, j] < 1e-6 * max(sv[0], 1e-12):
            raise RetargetError(f"source fiducials {int(min(i, j))} and {int(max(i, j))} are at one point "
                                f"({float(gap[i, j]):.2g} mm apart); a warp needs distinct fiducials")
        if sv[-1] < 1e-6 * max(sv[0], 1e-12):
            raise RetargetError("the source fiducials are coplanar; a 3-D warp needs them spread in depth")
        object.__setattr__(self, "source", src)
        object.__setattr__(self, "target", dst)

    @cached_property
    def _rbf(self) -> RBFInterpolator:
        return RBFInterpolator(self.source, self.target, kernel="thin_plate_spline", degree=1)

    @cached_property
    def similarity(self) -> np.ndarray:
        """(4, 4) the best similarity source -> target (Umeyama), for head motion and reports."""
        return umeyama(self.source, self.target)

    @property
    def scale(self) -> float:
        """Uniform scale of :attr:`similarity`."""
        return float(np.cbrt(np.linalg.det(self.similarity[:3, :3])))

    @cached_property
    def size(self) -> float:
        """RMS distance of the source fiducials from their centroid (mm): the step scale."""
        return float(np.sqrt(((self.source - self.source.mean(0)) ** 2).sum(1).mean()))

    def __call__(self, points) -> np.ndarray:
        """Warp ``(q, 3)`` points (mm) to ``(q, 3)``."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise RetargetError(f"points to warp must be (q, 3), got {p.shape}")
        return self._rbf(p)

    def jacobian(self, points, *, step: float | None = None) -> np.ndarray:
        """``(q, 3, 3)`` Jacobians ``J[i, a, b] = d warp_a / d x_b`` at ``(q, 3)`` points.

        Central differences with ``step`` (default 1e-4 of the fiducials' size); exact for the
        affine part, O(step^2) for the spline part.
        """
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise RetargetError(f"Jacobian points must be (q, 3), got {p.shape}")
        h = self.size * 1e-4 if step is None else check_positive(step, name="Jacobian step (mm)", error=RetargetError)
        eye = np.eye(3) * h  # (3, 3) offsets along x, y, z
        probes = np.concatenate([p[:, None, :] + eye, p[:, None, :] - eye], axis=1)  # (q, 6, 3)
        vals = self(probes.reshape(-1, 3)).reshape(len(p), 2, 3, 3)  # (q, +/-, b, a)
        J = (vals[:, 0] - vals[:, 1]) / (2 * h)  # (q, b, a)
        return J.transpose(0, 2, 1)  # (q, a, b)
