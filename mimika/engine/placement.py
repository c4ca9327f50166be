"""Placing markers on a mesh: Eq. 2 as METHOD.md §4 makes it exact.

Eq. 2 as printed reduces to a signed distance and picks the wrong vertex.  Its intent, which
this module implements: the predicted marker position ``m_j`` (possibly off the surface) is
projected onto the surface along the direction ``N``: the intersection of the line
``m_j + t N`` with the mesh nearest to ``m_j``; where the line misses within a tolerance, the
closest surface point.  The vertex nearest that surface point is kept for the graph method.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mimika.engine._checks import check_positive, frozen_array
from mimika.engine.surface import closest_points, intersect_lines
from mimika.errors import RecordError

__all__ = ["Placement", "place_markers"]


@dataclass(frozen=True, slots=True, eq=False)
class Placement:
    """Markers placed on a mesh surface (METHOD.md §4).

    Attributes
    ----------
    points : (m, 3) float64, mm, the surface points
    faces : (m,) int64, the face each point lies on
    barycentric : (m, 3) float64, coordinates in that face (rows sum to 1)
    vertices : (m,) int64, the mesh vertex nearest each surface point (for the graph method)
    fallback : (m,) bool, True where the line missed and the closest point was used
    distance : (m,) float64, mm, from the predicted position to the placed point
    """

    points: np.ndarray
    faces: np.ndarray
    barycentric: np.ndarray
    vertices: np.ndarray
    fallback: np.ndarray
    distance: np.ndarray

    def __post_init__(self) -> None:
        pts = frozen_array(self.points, name="placed points", dtype=np.float64, shape=(None, 3), allow_nan=False)
        m = len(pts)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "faces", frozen_array(self.faces, name="placed faces", dtype=np.int64, shape=(m,)))
        object.__setattr__(self, "barycentric", frozen_array(self.barycentric, name="placed barycentric", dtype=np.float64, shape=(m, 3)))
        object.__setattr__(self, "vertices", frozen_array(self.vertices, name="placed vertices", dtype=np.int64, shape=(m,)))
        object.__setattr__(self, "fallback", frozen_array(self.fallback, name="fallback", dtype=bool, shape=(m,)))
        object.__setattr__(self, "distance", frozen_array(self.distance, name="placed distance", dtype=np.float64, shape=(m,)))


def place_markers(vertices, faces, predicted, normals=None, *, tolerance: float = 10.0, relative: float | None = None) -> Placement:
    """Project predicted marker positions onto a mesh along their normals (Eq. 2, METHOD.md §4).

    Parameters
    ----------
    vertices : (n, 3) float, mm
    faces : (f, 3) int
    predicted : (m, 3) float, mm, finite: the predicted marker positions ``m_j``
    normals : (m, 3) float or None
        The direction ``N`` per marker (the surface normal of the warped point or the
        template's normal; any length but zero).  None: every marker takes the closest
        surface point.
    tolerance : float, mm
        The line's hit must lie within this distance of ``m_j``; otherwise the marker falls
        back to the closest surface point.
    relative : float, optional
        Also accept a hit within ``relative`` times the marker's closest-surface distance (a
        marker 8 mm off the surface takes its line hit at 9 mm with ``relative=1.5``), so a
        far-off prediction still projects along ``N`` while a hit on another sheet (the other
        lip across a gap, much farther than the closest point) is refused.

    Returns
    -------
    Placement
        Surface points (face + barycentric), the nearest vertex of each, the fallback mask and
        the distance moved.

    Notes
    -----
    Of the line's intersections (both directions along ``N``), the one nearest ``m_j`` is
    used.  The nearest vertex is the vertex nearest the surface point (not the one nearest
    ``m_j``), so the graph method starts from where the marker actually sits.
    """
    tol = check_positive(tolerance, name="tolerance (mm)", zero=True)
    if relative is not None:
        check_positive(relative, name="relative placement tolerance", zero=True, inf=True)
    v = np.asarray(vertices, dtype=np.float64)
    p = np.asarray(predicted, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise RecordError(f"predicted markers must be (m, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise RecordError(f"predicted markers must be finite, got {int((~np.isfinite(p)).any(axis=1).sum())} bad rows")
    cp, cf, cb, cd = closest_points(v, faces, p)
    pts, fc, bary = cp.copy(), cf.copy(), cb.copy()
    fallback = np.ones(len(p), dtype=bool)
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != p.shape:
            raise RecordError(f"normals must match the predicted markers {p.shape}, got {n.shape}")
        allowed = np.full(len(p), tol) if relative is None else np.maximum(tol, float(relative) * cd)  # (m,)
        hp, hf, hb, _, hit = intersect_lines(v, faces, p, n, max_distance=float(allowed.max()))
        hit &= np.linalg.norm(hp - p, axis=1) <= allowed
        pts[hit], fc[hit], bary[hit] = hp[hit], hf[hit], hb[hit]
        fallback = ~hit
    near = np.asarray(cKDTree(v).query(pts)[1], dtype=np.int64)  # (m,) vertex nearest the surface point
    return Placement(pts, fc, bary, near, fallback, np.linalg.norm(pts - p, axis=1))
