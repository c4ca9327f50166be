"""Curvature by paraboloid fitting over a Euclidean neighbourhood (METHOD.md §3; paper §3.1).

After Surazhsky, Magid, Soldea, Elber, Rivlin (2003), "A comparison of Gaussian and mean
curvature estimation methods on triangular meshes": at each vertex a local frame is built from
its normal, the neighbours within a radius (several rings, not one) are expressed as heights
``w`` over the tangent plane ``(u, v)``, and ``w = a u^2 + b u v + c v^2 + d u + e v`` is fitted
by weighted least squares.  All vertices are fitted at once (batched 5x5 normal equations).

Signs: curvatures are positive where the surface bulges toward its normal (outward on a face),
so the nose tip has ``k1 >= k2 > 0``, shape index near +1; an eye corner is concave (negative
mean curvature), a saddle has ``K < 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from mimika.engine._checks import check_positive, frozen_array, index_array, is_whole
from mimika.engine.surface import vertex_normals
from mimika.errors import RecordError

__all__ = ["Curvature", "paraboloid_curvature"]


@dataclass(frozen=True, slots=True, eq=False)
class Curvature:
    """Per-vertex curvature estimates, all ``(q,)`` float64 (1/mm, 1/mm² for ``gaussian``).

    ``k1 >= k2`` are the principal curvatures, ``mean = (k1 + k2) / 2``, ``gaussian = k1 k2``,
    ``shape_index = (2 / pi) arctan((k1 + k2) / (k1 - k2))`` in [-1, 1] (+1 cap, -1 cup, 0
    saddle), ``curvedness = sqrt((k1² + k2²) / 2)``.  NaN where a vertex has fewer than 6
    neighbours in its radius.
    """

    k1: np.ndarray
    k2: np.ndarray

    def __post_init__(self) -> None:
        k1 = frozen_array(self.k1, name="k1", dtype=np.float64, shape=(None,))
        object.__setattr__(self, "k1", k1)
        object.__setattr__(self, "k2", frozen_array(self.k2, name="k2", dtype=np.float64, shape=k1.shape))

    @property
    def mean(self) -> np.ndarray:
        return 0.5 * (self.k1 + self.k2)

    @property
    def gaussian(self) -> np.ndarray:
        return self.k1 * self.k2

    @property
    def shape_index(self) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return (2.0 / np.pi) * np.arctan2(self.k1 + self.k2, self.k1 - self.k2)

    @property
    def curvedness(self) -> np.ndarray:
        return np.sqrt(0.5 * (self.k1**2 + self.k2**2))


def paraboloid_curvature(
    vertices, faces, *, radius: float = 6.0, at=None, max_neighbours: int = 48, normals=None, min_neighbours: int = 0
) -> Curvature:
    """Principal curvatures at mesh vertices by weighted paraboloid fitting (Surazhsky et al. 2003).

    Parameters
    ----------
    vertices : (n, 3) float, mm
    faces : (f, 3) int
    radius : float, mm
        Neighbourhood radius (Euclidean); a few mm spans more than one ring on a face scan.
    at : (q,) int or None
        Vertices to estimate at (default: all).
    max_neighbours : int
        At most this many nearest neighbours inside the radius are used per vertex.
    normals : (n, 3) float or None
        Vertex normals (default: area-weighted, from the faces).
    min_neighbours : int
        Adaptive radius: where fewer than this many vertices lie inside ``radius`` (a coarse
        part of the mesh), the radius of that vertex grows to its ``min_neighbours``-th nearest
        neighbour (times 1.01).  0 (default): a fixed radius, NaN below 6 neighbours.

    Returns
    -------
    Curvature
        ``k1, k2`` of shape ``(q,)`` in 1/mm.

    Notes
    -----
    Neighbours are weighted by ``(1 - (d / radius)^2)^2``.  The fit includes the linear terms
    ``d u + e v`` so an imperfect vertex normal does not bias the curvature; the principal
    curvatures are those of the fitted graph surface at the origin (first and second
    fundamental forms).  Vertices with fewer than 6 neighbours in the radius give NaN.
    """
    check_positive(radius, name="curvature radius (mm)")
    if not is_whole(max_neighbours, 6) or not is_whole(min_neighbours, 0):
        raise RecordError(f"max_neighbours must be a whole number >= 6 and min_neighbours >= 0, got {max_neighbours!r} "
                          f"and {min_neighbours!r}")
    v = np.asarray(vertices, dtype=np.float64)
    idx_at = np.arange(len(v)) if at is None else index_array(at, name="vertex indices").reshape(-1)
    if idx_at.size and (idx_at.min() < -len(v) or idx_at.max() >= len(v)):
        raise RecordError(f"vertex indices must lie in [-{len(v)}, {len(v)}), got range [{idx_at.min()}, {idx_at.max()}]")
    idx_at = idx_at % max(len(v), 1)  # negative ones count from the end, as numpy's do
    nrm = vertex_normals(v, faces) if normals is None else np.asarray(normals, dtype=np.float64)
    q = len(idx_at)
    if q == 0:
        return Curvature(np.zeros(0), np.zeros(0))
    kk = int(min(max_neighbours, len(v)))
    kmin = int(min(max(min_neighbours, 0), kk - 1))
    rad = np.full(q, float(radius))  # (q,) per-vertex radius, mm
    if kmin > 0:
        dist, nb = cKDTree(v).query(v[idx_at], k=kk)
        dist = np.asarray(dist).reshape(q, kk)
        rad = np.maximum(rad, 1.01 * dist[:, kmin])  # column 0 is the vertex itself
        dist = np.where(dist <= rad[:, None], dist, np.inf)
    else:
        dist, nb = cKDTree(v).query(v[idx_at], k=kk, distance_upper_bound=float(radius))
    dist = np.asarray(dist).reshape(q, kk)
    nb = np.asarray(nb).reshape(q, kk)
    valid = np.isfinite(dist) & (nb != idx_at[:, None]) & (nb < len(v))
    nb = np.where(valid, nb, 0)
    n = nrm[idx_at]  # (q, 3)
    # tangent frame (t1, t2, n) per vertex
    helper = np.where(np.abs(n[:, [0]]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    t1 = np.cross(n, helper)
    t1 /= np.maximum(np.linalg.norm(t1, axis=1, keepdims=True), 1e-300)
    t2 = np.cross(n, t1)
    d = v[nb] - v[idx_at][:, None]  # (q, k, 3)
    u = np.einsum("qkj,qj->qk", d, t1)
    w2 = np.einsum("qkj,qj->qk", d, t2)
    h = np.einsum("qkj,qj->qk", d, n)
    r = np.where(valid, dist / rad[:, None], 1.0)
    wt = np.where(valid, (1.0 - r**2) ** 2, 0.0)  # (q, k)
    A = np.stack([u * u, u * w2, w2 * w2, u, w2], axis=2)  # (q, k, 5)
    M = np.einsum("qk,qki,qkj->qij", wt, A, A)  # (q, 5, 5) normal equations
    rhs = np.einsum("qk,qki,qk->qi", wt, A, h)
    enough = valid.sum(axis=1) >= 6
    scale = np.maximum(np.trace(M, axis1=1, axis2=2), 1e-280)[:, None, None]  # no underflow below
    M = M + np.eye(5)[None] * (1e-10 * scale)  # (q, 5, 5), keeps degenerate rows solvable
    coef = np.linalg.solve(M, rhs[..., None])[..., 0]  # (q, 5)
    a, b, c, du, dv = coef.T
    # graph surface h(u, v): first fundamental form E, F, G; second L, M, N (normal ~ +n)
    E, F, G = 1 + du * du, du * dv, 1 + dv * dv
    den = np.sqrt(1 + du * du + dv * dv)
    L, Mm, N = 2 * a / den, b / den, 2 * c / den
    EG = E * G - F * F
    K = (L * N - Mm * Mm) / EG
    H = (E * N - 2 * F * Mm + G * L) / (2 * EG)
    disc = np.sqrt(np.maximum(H * H - K, 0.0))
    # h grows along the normal, so a cap (bulging outward) has h < 0: flip to make caps positive
    k1, k2 = -H + disc, -H - disc
    k1 = np.where(enough, k1, np.nan)
    k2 = np.where(enough, k2, np.nan)
    return Curvature(k1, k2)
