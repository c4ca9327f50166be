"""Surface queries on triangle meshes: closest points, line intersections, normals.

Vectorised numpy/scipy only (no rtree, no embree).  Used by marker placement (METHOD.md §4,
Eq. 2), fiducial snapping (§3) and retargeting (§9).  Every function takes plain arrays:
``vertices (n, 3)`` float mm and ``faces (f, 3)`` integer vertex indices.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mimika.engine._checks import check_positive, check_whole
from mimika.engine.meshgraph import point_triangle_closest
from mimika.errors import RecordError

__all__ = ["closest_points", "intersect_lines", "barycentric_of", "face_normals", "vertex_normals", "vertex_neighbours"]

_TINY = 1e-300
#: Largest coordinate (mm) of a vertex or a query point: beyond about 1e154 squared distances
#: overflow to inf, and the centroid trees then report no neighbour (an IndexError in
#: closest_points for a fiducial or a marker written 1e300).
MAX_COORDINATE = 1e150


def _mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise RecordError(f"mesh vertices must be (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and f.dtype.kind not in "iu"):
        raise RecordError(f"mesh faces must be (f, 3) integer triangles, got {f.shape} {f.dtype}")
    if len(f) == 0:
        raise RecordError("the mesh must have at least one face, got 0")
    if f.min() < 0 or f.max() >= len(v):
        raise RecordError(f"mesh faces must index the {len(v)} vertices, got range [{f.min()}, {f.max()}]")
    if not np.isfinite(v).all():
        raise RecordError(f"mesh vertices must be finite, got {int((~np.isfinite(v)).any(axis=1).sum())} bad rows")
    _check_extent(v, "mesh vertices")
    return v, f.astype(np.int64, copy=False)


def _points(points, name: str = "points") -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise RecordError(f"{name} must be (q, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise RecordError(f"{name} must be finite, got {int((~np.isfinite(p)).any(axis=1).sum())} non-finite rows")
    _check_extent(p, name)
    return p


def _check_extent(a: np.ndarray, name: str) -> None:
    far = (np.abs(a) > MAX_COORDINATE).any(axis=1)
    if far.any():
        raise RecordError(f"{name} must lie within {MAX_COORDINATE:g} mm of the origin (beyond, their squared "
                          f"distances overflow), got {int(far.sum())} rows farther, up to {float(np.abs(a).max()):.3g} mm")


def _plane_barycentric(points, triangles) -> tuple[np.ndarray, np.ndarray]:
    """Signed barycentric coordinates of ``points (q, 3)`` projected into ``triangles (q, 3, 3)``.

    The 3-D dot-product form of Eq. 5 (METHOD.md §7), pairwise. Returns ``(bary (q, 3), ok (q,))``;
    coordinates may be negative (the point lies outside), and ``ok`` is False for a degenerate
    triangle (whose row is then meaningless).
    """
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.float64)
    a = t[:, 0]
    e0, e1, ep = t[:, 1] - a, t[:, 2] - a, p - a
    d00 = np.einsum("ij,ij->i", e0, e0)
    d01 = np.einsum("ij,ij->i", e0, e1)
    d11 = np.einsum("ij,ij->i", e1, e1)
    d20 = np.einsum("ij,ij->i", ep, e0)
    d21 = np.einsum("ij,ij->i", ep, e1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-12 * np.maximum(d00 * d11, _TINY)
    safe = np.where(ok, den, 1.0)
    bv = (d11 * d20 - d01 * d21) / safe
    bw = (d00 * d21 - d01 * d20) / safe
    return np.stack([1.0 - bv - bw, bv, bw], axis=1), ok


def barycentric_of(points, triangles) -> np.ndarray:
    """(q, 3) barycentric coordinates of ``points (q, 3)`` in ``triangles (q, 3, 3)``, pairwise.

    The point is projected onto the triangle's plane; coordinates are clipped to [0, 1] and
    renormalised (callers pass points on the triangle).  A degenerate triangle gives the
    coordinates of its corner nearest the point.
    """
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.float64)
    bary, ok = _plane_barycentric(p, t)
    if not ok.all():
        corner = np.argmin(np.linalg.norm(t - p[:, None], axis=2), axis=1)
        bary[~ok] = np.eye(3)[corner[~ok]]
    bary = np.clip(bary, 0.0, 1.0)
    return bary / bary.sum(axis=1, keepdims=True)


def _radius_groups(rad: np.ndarray, max_groups: int = 6) -> list[np.ndarray]:
    """Faces grouped by their radius ``rad (f,)``: factor-2 bins above the median, at most ``max_groups``.

    Returns the face indices of each non-empty group, smallest radii first.
    """
    ref = float(np.median(rad))
    if not ref > 0:
        ref = float(rad.max()) if rad.max() > 0 else 1.0
    level = np.floor(np.log2(np.maximum(rad, ref) / ref)).astype(np.int64)  # 0 up to 2x the median
    top = int(level.max())
    if top >= max_groups:
        level = level * (max_groups - 1) // top
    order = np.argsort(level, kind="stable")
    cuts = np.flatnonzero(np.diff(level[order])) + 1
    return np.split(order, cuts)


def closest_points(vertices, faces, points, *, k: int = 8, name: str = "points") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closest surface point of a triangle mesh for many query points (exact).

    Parameters
    ----------
    vertices : (n, 3) float, mm
    faces : (f, 3) int, vertex indices
    points : (q, 3) float, mm, finite
    k : int
        Faces tried first per point and per radius group (the nearest by centroid, from a cKDTree).
    name : str
        What the points are, for the error on points that are not finite or lie beyond
        ``MAX_COORDINATE``.

    Returns
    -------
    closest : (q, 3) float64, mm, the nearest point on the surface
    face : (q,) int64, the face it lies on
    bary : (q, 3) float64, its barycentric coordinates in that face (rows sum to 1)
    dist : (q,) float64, mm, the distance from the query point

    Notes
    -----
    Exact point-triangle distances (Ericson's regions).  Faces are grouped by their
    centroid-to-corner radius (factor-2 bins, a handful of groups), each group with its own
    cKDTree on centroids and its own largest radius ``R``: a face of the group can be nearer
    than the best distance ``d`` so far only if its centroid lies within ``d + R``.  First the
    ``k`` faces of every group nearest by centroid give ``d``; then, in each group, every point
    whose ``k``-th centroid is not beyond ``d + R`` is retried with ``4 k`` faces within that
    bound until all of them have been tried.  On a scan whose largest face is ten times the
    median one, this keeps the bound of the many small faces small.  The result is the face of
    least distance; ties go to the lower face index.
    """
    k = check_whole(k, name="k (faces per point)", minimum=1)
    v, f = _mesh(vertices, faces)
    p = _points(points, name)
    q = len(p)
    tri = v[f]  # (f, 3, 3)
    cen = tri.mean(axis=1)  # (f, 3)
    rad = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)  # (f,) face radius
    # rounding slack on the bounds: only ever admits more candidates
    slack = 1e-9 * (1.0 + float(np.abs(cen).max()) + float(np.abs(p).max(initial=0.0)))
    out = np.zeros((q, 3))
    face = np.full(q, -1, dtype=np.int64)
    dist = np.full(q, np.inf)

    def try_faces(rows: np.ndarray, fi: np.ndarray) -> None:
        """Distances from points ``rows`` to faces ``fi`` (pairs); keep the least (distance, face)."""
        pts, d = point_triangle_closest(p[rows], tri[fi])
        o = np.lexsort((fi, d, rows))  # per point: least distance, then lowest face
        rows, fi, d, pts = rows[o], fi[o], d[o], pts[o]
        first = np.r_[True, rows[1:] != rows[:-1]]
        rows, fi, d, pts = rows[first], fi[first], d[first], pts[first]
        better = (d < dist[rows]) | ((d == dist[rows]) & (fi < face[rows]))
        rows, fi, d, pts = rows[better], fi[better], d[better], pts[better]
        out[rows], face[rows], dist[rows] = pts, fi, d

    groups = []
    for sel in _radius_groups(rad):  # a handful of radius groups, not faces
        groups.append((sel, cKDTree(cen[sel]), float(rad[sel].max())))
    kk0 = max(1, int(k))
    last = []
    allp = np.arange(q)
    for sel, tree, big_r in groups:  # pass 1: the k nearest of every group give a first bound
        kk = min(kk0, len(sel))
        cd, idx = tree.query(p, k=kk)
        cd, idx = np.asarray(cd).reshape(q, kk), np.asarray(idx).reshape(q, kk)
        if q:
            try_faces(np.repeat(allp, kk), sel[idx.reshape(-1)])
        last.append(cd[:, -1] if kk < len(sel) else np.full(q, np.inf))  # the k-th centroid distance
    for (sel, tree, big_r), cd_k in zip(groups, last):  # pass 2: all faces within the bound
        todo = allp[cd_k <= dist + big_r + slack]  # faces beyond the k-th may be nearer
        kk = min(4 * kk0, len(sel))
        while todo.size:
            bound = dist[todo] + big_r + slack  # (t,) per point
            # the search is pruned at the largest bound (scalar); each point keeps its own
            cd, idx = tree.query(p[todo], k=kk, distance_upper_bound=float(bound.max()) * (1 + 1e-12))
            cd, idx = np.asarray(cd).reshape(len(todo), kk), np.asarray(idx).reshape(len(todo), kk)
            ok = cd <= bound[:, None]  # faces beyond the bound cannot be nearer (or are missing)
            rows = np.repeat(todo, kk).reshape(len(todo), kk)[ok]
            if rows.size:
                try_faces(rows, sel[idx[ok]])
            if kk >= len(sel):
                break
            todo = todo[ok[:, -1]]  # all kk faces within the bound: there may be more
            kk = min(4 * kk, len(sel))
    bary = barycentric_of(out, tri[face])
    return out, face, bary, dist


def intersect_lines(
    vertices, faces, origins, directions, *, max_distance: float | None = None, chunk: int = 2_000_000
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intersections of the lines ``origin + t * direction`` with a mesh, the one nearest the origin.

    Parameters
    ----------
    vertices : (n, 3) float, mm
    faces : (f, 3) int
    origins : (q, 3) float, mm
    directions : (q, 3) float, non-zero; normalised here, so ``t`` is in mm
    max_distance : float or None
        Only hits with ``|t| <= max_distance`` count.
    chunk : int
        Line-face pairs tested at once (memory bound).

    Returns
    -------
    points : (q, 3) float64, mm, the hit (NaN where none)
    face : (q,) int64, the face hit (-1 where none)
    bary : (q, 3) float64, barycentric coordinates of the hit (NaN where none)
    t : (q,) float64, signed distance along the unit direction (NaN where none)
    hit : (q,) bool

    Notes
    -----
    Lines, not rays: ``t`` may be negative; the hit with the smallest ``|t|`` wins (ties: the
    lower face index).  Faces are pre-filtered by the distance of their centroid from the line
    (no face whose centroid is farther than its own radius can meet the line), then tested by a
    vectorised Moller-Trumbore; edges and corners count as hits (closed barycentric test, with a
    1e-9 tolerance).  Degenerate faces never hit.
    """
    if max_distance is not None:
        check_positive(max_distance, name="max_distance (mm)", zero=True, inf=True)
    chunk = max(check_whole(chunk, name="chunk"), 1)
    v, f = _mesh(vertices, faces)
    o = _points(origins, "origins")
    d = _points(directions, "directions")
    if d.shape != o.shape:
        raise RecordError(f"directions must match origins {o.shape}, got {d.shape}")
    dn = np.linalg.norm(d, axis=1)
    if (dn <= 0).any():
        raise RecordError(f"directions must be non-zero, got {int((dn <= 0).sum())} zero rows")
    d = d / dn[:, None]
    q = len(o)
    tri = v[f]
    cen = tri.mean(axis=1)
    frad = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)  # (f,)
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    best_t = np.full(q, np.inf)
    best_f = np.full(q, -1, dtype=np.int64)
    best_u = np.zeros(q)
    best_w = np.zeros(q)
    lines_per = max(1, int(chunk) // len(f))
    for s in range(0, q, lines_per):
        sl = slice(s, min(q, s + lines_per))
        oc = cen[None] - o[sl, None]  # (l, f, 3)
        along = np.einsum("lfk,lk->lf", oc, d[sl])
        perp2 = np.einsum("lfk,lfk->lf", oc, oc) - along**2
        near = perp2 <= (frad[None] * (1 + 1e-9) + 1e-9) ** 2
        if max_distance is not None:
            near &= np.abs(along) <= float(max_distance) + frad[None]
        li, fi = np.nonzero(near)
        if li.size == 0:
            continue
        li = li + s
        dd = d[li]
        pvec = np.cross(dd, e2[fi])
        det = np.einsum("ij,ij->i", e1[fi], pvec)
        ok = np.abs(det) > 1e-14 * np.maximum(np.linalg.norm(e1[fi], axis=1) * np.linalg.norm(e2[fi], axis=1), _TINY)
        inv = 1.0 / np.where(ok, det, 1.0)
        tvec = o[li] - a[fi]
        u = np.einsum("ij,ij->i", tvec, pvec) * inv
        qvec = np.cross(tvec, e1[fi])
        w = np.einsum("ij,ij->i", dd, qvec) * inv
        t = np.einsum("ij,ij->i", e2[fi], qvec) * inv
        tol = 1e-9
        ok &= (u >= -tol) & (w >= -tol) & (u + w <= 1 + tol)
        if max_distance is not None:
            ok &= np.abs(t) <= float(max_distance)
        if not ok.any():
            continue
        li, fi, u, w, t = li[ok], fi[ok], u[ok], w[ok], t[ok]
        # per line: smallest |t|, then lowest face
        order = np.lexsort((fi, np.abs(t), li))
        li, fi, u, w, t = li[order], fi[order], u[order], w[order], t[order]
        first = np.r_[True, li[1:] != li[:-1]]
        li, fi, u, w, t = li[first], fi[first], u[first], w[first], t[first]
        better = (np.abs(t) < np.abs(best_t[li])) | ((np.abs(t) == np.abs(best_t[li])) & (fi < best_f[li]))
        li, fi, u, w, t = li[better], fi[better], u[better], w[better], t[better]
        best_t[li], best_f[li], best_u[li], best_w[li] = t, fi, u, w
    hit = best_f >= 0
    bary = np.full((q, 3), np.nan)
    uu = np.clip(best_u[hit], 0, 1)
    ww = np.clip(best_w[hit], 0, 1)
    b = np.stack([np.clip(1 - uu - ww, 0, 1), uu, ww], axis=1)
    bary[hit] = b / b.sum(axis=1, keepdims=True)
    points = np.full((q, 3), np.nan)
    points[hit] = np.einsum("qj,qjk->qk", bary[hit], tri[best_f[hit]])
    t_out = np.where(hit, best_t, np.nan)
    return points, best_f, bary, t_out, hit


def face_normals(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals ``(f, 3)`` (right-hand rule on the corner order) and face areas ``(f,)`` mm²."""
    v, f = _mesh(vertices, faces)
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (f, 3)
    n2 = np.linalg.norm(cr, axis=1)
    return cr / np.maximum(n2, _TINY)[:, None], 0.5 * n2


def vertex_normals(vertices, faces) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals; a vertex in no face gets (0, 0, 0)."""
    v, f = _mesh(vertices, faces)
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (f, 3), |cr| = 2 area
    acc = np.zeros_like(v)
    for j in range(3):  # three corners, not a loop over vertices
        np.add.at(acc, f[:, j], cr)
    n = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.where(n > 0, acc / np.maximum(n, _TINY), 0.0)


def vertex_neighbours(n_vertices: int, faces) -> tuple[np.ndarray, np.ndarray]:
    """One-ring adjacency in CSR form: neighbours of vertex i are ``indices[indptr[i]:indptr[i+1]]``."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    key = np.unique(e[:, 0] * n_vertices + e[:, 1])
    src, dst = key // n_vertices, key % n_vertices
    indptr = np.searchsorted(src, np.arange(n_vertices + 1))
    return indptr.astype(np.int64), dst.astype(np.int64)
