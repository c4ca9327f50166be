"""Pinhole cameras for the offscreen renderer (METHOD.md §11).

A camera looks from ``position`` at ``target`` with a vertical field of view ``fov`` (degrees),
+Y up. Matrices are 4x4 column-vector (``x' = M x``), returned float32 row-major; pass them to
GL transposed (``M.T.tobytes()``) because GLSL reads column-major.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mimika.engine._checks import check_positive, is_number, real_array, short_repr
from mimika.errors import RenderError

__all__ = ["Camera", "frame_bounds", "parse_camera", "MAX_CAMERA_MM", "MIN_FOV_DEG"]


#: The narrowest field of view (degrees): narrower, the float32 projection loses the picture (a
#: field of 1e-12 degrees drew a garbled frame, 1e-6 still a right one).
MIN_FOV_DEG = 1e-3
#: How far from the origin a camera's position and target may lie (mm): farther, the view matrix
#: and the clip range lose the face to float rounding (a target at 1e300 made the view NaN).
MAX_CAMERA_MM = 1e6


@dataclass(frozen=True, slots=True)
class Camera:
    """A perspective camera, positions in scene units (mm).

    Attributes
    ----------
    position, target : (3,) float
    fov : float
        Vertical field of view in degrees, in (0, 180).
    up : (3,) float
    near, far : float or None
        Clip distances; None picks them from the scene's bounding sphere.
    """

    position: tuple[float, float, float]
    target: tuple[float, float, float]
    fov: float = 30.0
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    near: float | None = None
    far: float | None = None

    def __post_init__(self) -> None:
        for name in ("position", "target", "up"):
            v = real_array(getattr(self, name))
            if v is None or v.shape != (3,) or not np.isfinite(v).all():
                raise RenderError(f"camera {name} must be 3 finite numbers, got {short_repr(getattr(self, name))}")
            if name != "up" and np.abs(v).max() > MAX_CAMERA_MM:
                raise RenderError(f"camera {name} must lie within {MAX_CAMERA_MM:g} mm of the origin (a kilometre), "
                                  f"got {short_repr(getattr(self, name))}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if not (is_number(self.fov) and MIN_FOV_DEG <= float(self.fov) < 180.0):
            raise RenderError(f"camera fov must be a number in [{MIN_FOV_DEG:g}, 180) degrees, got {short_repr(self.fov)}")
        object.__setattr__(self, "fov", float(self.fov))
        for name in ("near", "far"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, check_positive(v, name=f"camera {name} (mm)", error=RenderError))
        if self.near is not None and self.far is not None and not self.near < self.far:
            raise RenderError(f"camera clip range must satisfy 0 < near < far, got near={self.near}, far={self.far}")
        d = np.subtract(self.target, self.position)
        if np.linalg.norm(d) == 0:
            raise RenderError("camera position and target must differ, got the same point")
        if np.linalg.norm(np.cross(d, self.up)) < 1e-9 * np.linalg.norm(d):
            raise RenderError(f"camera up {tuple(float(x) for x in self.up)} must not be parallel to the view direction "
                              f"{tuple(float(x) for x in d)}")

    def view(self) -> np.ndarray:
        """(4, 4) float64 world -> view matrix (camera looks down -Z of its own frame)."""
        eye = np.asarray(self.position)
        f = np.asarray(self.target) - eye
        f /= np.linalg.norm(f)
        s = np.cross(f, self.up)
        s /= np.linalg.norm(s)
        u = np.cross(s, f)
        M = np.eye(4)
        M[0, :3], M[1, :3], M[2, :3] = s, u, -f
        M[:3, 3] = -M[:3, :3] @ eye
        return M

    def projection(self, aspect: float, near: float, far: float) -> np.ndarray:
        """(4, 4) float64 OpenGL perspective projection."""
        t = 1.0 / np.tan(np.radians(self.fov) / 2.0)
        P = np.zeros((4, 4))
        P[0, 0] = t / aspect
        P[1, 1] = t
        P[2, 2] = (far + near) / (near - far)
        P[2, 3] = 2.0 * far * near / (near - far)
        P[3, 2] = -1.0
        return P

    def clip_range(self, center, radius: float) -> tuple[float, float]:
        """(near, far) that hold a sphere of ``radius`` about ``center``, unless given."""
        d = float(np.linalg.norm(np.subtract(center, self.position)))
        near = self.near if self.near is not None else max(d - 2.0 * radius, d * 1e-3, 1e-3)
        far = self.far if self.far is not None else d + 2.0 * radius
        if not 0 < near < far:
            raise RenderError(f"camera clip range must satisfy 0 < near < far, got near={near}, far={far}")
        return near, far


def frame_bounds(lo, hi, *, aspect: float, fov: float = 30.0, margin: float = 1.08) -> Camera:
    """A front camera (+Z, looking at -Z) that fits the box ``lo..hi`` in the picture.

    Parameters
    ----------
    lo, hi : (3,) float, scene units
        The box corners.
    aspect : float
        Width / height of the image.
    fov : float
        Vertical field of view, degrees.
    margin : float
        Extra room around the box (1 = tight).
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise RenderError(f"bounds must be two finite (3,) corners, got {lo} and {hi}")
    c = (lo + hi) / 2.0
    half = np.maximum((hi - lo) / 2.0, 1e-6)
    t = np.tan(np.radians(fov) / 2.0)
    dist = max(half[1] / t, half[0] / (t * aspect)) * margin + half[2]
    return Camera(position=(c[0], c[1], c[2] + dist), target=tuple(c), fov=fov)


def parse_camera(text: str) -> Camera:
    """Parse ``px,py,pz:tx,ty,tz:fov`` (fov optional, default 30) into a :class:`Camera`."""
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        pos = [float(x) for x in parts[0].split(",")]
        tgt = [float(x) for x in parts[1].split(",")]
        fov = float(parts[2]) if len(parts) == 3 else 30.0
        if len(pos) != 3 or len(tgt) != 3:
            raise ValueError
    except ValueError:
        raise RenderError(f"expected a camera like px,py,pz:tx,ty,tz:fov (mm, degrees), got {text!r}") from None
    return Camera(position=tuple(pos), target=tuple(tgt), fov=fov)
