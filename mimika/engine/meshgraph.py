"""The mesh's edge graph, shortest paths and closest points (METHOD.md §5, §6).

Helpers for marker triangulation and the graph method of vertex association: a sparse graph
of mesh edges weighted by their lengths (mm), shortest vertex paths between marker vertices
(Dijkstra from scipy.sparse.csgraph), nearest vertices, and exact point-triangle distances.
Everything is vectorised over vertices; only paths are walked one marker edge at a time.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from mimika.engine._checks import index_array
from mimika.errors import RigError

__all__ = [
    "edge_graph",
    "mesh_edges",
    "vertex_components",
    "nearest_vertices",
    "shortest_paths",
    "point_triangle_closest",
    "closest_surface_distance",
]


def _check_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise RigError(f"mesh vertices must be (n, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise RigError(f"mesh faces must be (f, 3) integer triangles, got {f.shape} {f.dtype}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise RigError(f"mesh faces must index the {len(v)} vertices, got range [{f.min()}, {f.max()}]")
    if not np.isfinite(v).all():
        raise RigError(f"mesh vertices must be finite, got {int((~np.isfinite(v)).any(axis=1).sum())} bad rows")
    return v, f.astype(np.int64, copy=False)


def mesh_edges(faces) -> np.ndarray:
    """(E, 2) int64 unique undirected edges of triangles ``faces (f, 3)``, each sorted (i < j)."""
    f = np.asarray(faces, dtype=np.int64)
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])  # (3f,) first corner of edges 01, 12, 20
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keep = lo != hi
    lo, hi = lo[keep], hi[keep]
    if lo.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    base = int(lo.min())
    span = int(hi.max()) - base + 1
    if span > 3_037_000_499:  # span**2 would overflow int64: unique the rows instead
        return np.unique(np.stack([lo, hi], axis=1), axis=0)
    # one int64 key per edge sorts exactly as the (lo, hi) rows do lexicographically
    key = np.unique((lo - base) * span + (hi - base))
    out = np.empty((key.size, 2), dtype=np.int64)
    np.floor_divide(key, span, out=out[:, 0])
    np.remainder(key, span, out=out[:, 1])
    out += base
    return out


def vertex_components(n: int, faces) -> tuple[int, np.ndarray]:
    """The mesh's parts: connected components of its ``n`` vertices through face edges, as
    ``(count, labels (n,) int32)``; a vertex in no face is a part of its own."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    e = f[:, [0, 1, 1, 2]].reshape(-1, 2)
    adj = sp.coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(n, n))
    return connected_components(adj, directed=False)


def edge_graph(vertices, faces) -> sp.csr_matrix:
    """Symmetric sparse ``(n, n)`` graph of mesh edges weighted by their length in mm.

    Parameters
    ----------
    vertices : (n, 3) float64, mm
    faces : (f, 3) int, triangles of a welded mesh (shared vertices are shared indices)

    Returns
    -------
    scipy.sparse.csr_matrix, (n, n) float64
        ``G[i, j]`` is the length of edge (i, j); a zero-length edge gets a tiny positive cost
        so that it stays an edge for csgraph (which treats stored zeros as missing).
    """
    v, f = _check_mesh(vertices, faces)
    e = mesh_edges(f)  # (E, 2)
    w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    w = np.maximum(w, 1e-9)
    n = len(v)
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    return sp.csr_matrix((np.concatenate([w, w]), (rows, cols)), shape=(n, n))


def nearest_vertices(vertices, points) -> np.ndarray:
    """(m,) int64 index of the mesh vertex nearest each of ``points (m, 3)`` (mm).

    Ties go to the lowest index (cKDTree is deterministic for fixed input).
    """
    v = np.asarray(vertices, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if p.shape == (3,):  # one point
        p = p[None]
    if p.size == 0:
        return np.zeros(0, dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise RigError(f"nearest_vertices needs (m, 3) points, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise RigError(f"nearest_vertices needs finite points, got {int((~np.isfinite(p)).any(axis=1).sum())} with NaN or inf")
    if len(v) == 0:
        raise RigError("nearest_vertices needs at least one mesh vertex, got 0")
    _, idx = cKDTree(v).query(p)
    return np.asarray(idx, dtype=np.int64)


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) distance of ``points (k, 3)`` to the segment from ``a (3,)`` to ``b (3,)``."""
    ab = b - a
    den = float(ab @ ab)
    t = np.zeros(len(points)) if den <= 0 else np.clip((points - a) @ ab / den, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def _walk(pred_row: np.ndarray, s: int, t: int) -> np.ndarray:
    walk = [int(t)]
    while walk[-1] != s:
        walk.append(int(pred_row[walk[-1]]))
    return np.asarray(walk[::-1], dtype=np.int64)


def shortest_paths(
    graph: sp.csr_matrix, pairs, *, vertices=None, straightness: float = 0.0
) -> tuple[list[np.ndarray], np.ndarray]:
    """Shortest vertex paths between vertex pairs on an edge graph (METHOD.md §6).

    With ``straightness == 0`` Dijkstra runs once from each distinct first vertex
    (``scipy.sparse.csgraph.dijkstra`` with ``indices=`` and ``return_predecessors=True``) and
    each path is walked back through the predecessors.

    With ``straightness > 0`` (needs ``vertices``) each pair gets its own Dijkstra on edge costs
    ``length * (1 + straightness * d / chord)``, where ``d`` is the distance of the edge's
    midpoint from the straight segment between the pair and ``chord`` the segment's length.
    On meshes made of regular quads (scans, the ICT topology) many vertex paths have the same
    length and plain Dijkstra returns an L-shaped one far from the marker edge; the penalty
    picks the path that follows the marker edge, as the edge planes of the geometric method do.
    Each search runs first on the vertices within one chord of the chord's midpoint (any path
    up to twice the chord long lies there), and on the whole graph only if that fails.

    The loop is over pairs (the marker edges, about a hundred), never over vertices.

    Parameters
    ----------
    graph : (n, n) csr_matrix from :func:`edge_graph`
    pairs : (k, 2) int, vertex pairs (source, target)
    vertices : (n, 3) float64 mm or None (needed when ``straightness > 0``)
    straightness : float >= 0

    Returns
    -------
    paths : list of k int64 arrays
        Vertex indices from source to target, both included; ``[source]`` when they coincide.
    lengths : (k,) float64, mm
        Path lengths (plain edge lengths, without the penalty); ``inf`` where the target is
        unreachable (its path is then empty).
    """
    pairs = index_array(pairs, name="vertex pairs", error=RigError)
    if pairs.shape == (2,):  # one pair
        pairs = pairs[None]
    if pairs.size == 0:
        return [], np.zeros(0)
    if pairs.ndim != 2 or pairs.shape[1] != 2:
        raise RigError(f"vertex pairs must be (k, 2) vertex indices, got shape {pairs.shape}")
    n = graph.shape[0]
    if pairs.min() < 0 or pairs.max() >= n:
        raise RigError(f"vertex pairs must index the graph's {n} vertices, got range [{pairs.min()}, {pairs.max()}]")
    if straightness < 0:
        raise RigError(f"straightness must be >= 0, got {straightness}")
    if straightness == 0:
        sources, src_row = np.unique(pairs[:, 0], return_inverse=True)
        dist, pred = dijkstra(graph, directed=False, indices=sources, return_predecessors=True)
        lengths = np.asarray(dist[src_row, pairs[:, 1]], dtype=np.float64)
        paths = [
            _walk(pred[src_row[k]], s, t) if np.isfinite(lengths[k]) else np.zeros(0, dtype=np.int64)
            for k, (s, t) in enumerate(pairs)
        ]
        return paths, lengths
    if vertices is None:
        raise RigError("shortest_paths with straightness > 0 needs the mesh vertices")
    v = np.asarray(vertices, dtype=np.float64)
    g = graph.tocsr()
    tree = cKDTree(v)
    paths, lengths = [], np.empty(len(pairs))
    for k, (s, t) in enumerate(pairs):  # loop over marker edges
        s, t = int(s), int(t)
        if s == t:
            paths.append(np.array([s], dtype=np.int64))
            lengths[k] = 0.0
            continue
        chord = float(np.linalg.norm(v[t] - v[s]))
        # a path of up to twice the chord stays in this ball; search there first, then everywhere
        local = np.asarray(tree.query_ball_point(0.5 * (v[s] + v[t]), chord + 1e-6), dtype=np.int64)
        path = None
        for sub in (np.union1d(local, [s, t]), None):
            gs = g if sub is None else g[sub][:, sub]
            gs = gs.tocsr()
            ids = np.arange(g.shape[0]) if sub is None else sub
            rows = np.repeat(np.arange(gs.shape[0]), np.diff(gs.indptr))
            mid = 0.5 * (v[ids[rows]] + v[ids[gs.indices]])  # (nnz, 3) edge midpoints
            cost = gs.data * (1.0 + straightness * _segment_distance(mid, v[s], v[t]) / max(chord, 1e-12))
            gk = sp.csr_matrix((cost, gs.indices, gs.indptr), shape=gs.shape)
            a, b = (s, t) if sub is None else (int(np.searchsorted(sub, s)), int(np.searchsorted(sub, t)))
            dist, pred = dijkstra(gk, directed=False, indices=a, return_predecessors=True)
            if np.isfinite(dist[b]):
                path = ids[_walk(pred, a, b)]
                break
        if path is None:
            paths.append(np.zeros(0, dtype=np.int64))
            lengths[k] = np.inf
            continue
        paths.append(path)
        lengths[k] = float(np.linalg.norm(np.diff(v[path], axis=0), axis=1).sum())
    return paths, lengths


def point_triangle_closest(points, triangles) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on triangles, pairwise, and their distances (exact, vectorised).

    Parameters
    ----------
    points : (k, 3) float64, mm
    triangles : (k, 3, 3) float64, mm, corners A, B, C of the triangle paired with each point

    Returns
    -------
    closest : (k, 3) float64, mm
    distance : (k,) float64, mm

    Notes
    -----
    Ericson's region test (Real-Time Collision Detection §5.1.5). A degenerate triangle (zero
    area) falls back to the nearest of its corners and edges through the same region logic
    without dividing by zero.
    """
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.float64)
    if p.ndim == 2 and t.shape == (3, 3):  # one triangle for every point
        t = np.broadcast_to(t, (len(p), 3, 3))
    if p.shape[-1:] != (3,) or t.shape[-2:] != (3, 3) or p.shape[:-1] != t.shape[:-2] or p.ndim > 2:
        raise RigError(f"point_triangle_closest needs (k, 3) points and (k, 3, 3) triangles, got {p.shape} and {t.shape}")
    p, t = p.reshape(-1, 3), t.reshape(-1, 3, 3)
    a, b, c = t[:, 0], t[:, 1], t[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    dot = lambda x, y: np.einsum("ij,ij->i", x, y)  # noqa: E731
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    def safe(num, den):
        den = np.where(np.abs(den) > 1e-300, den, 1.0)
        return num / den

    # interior by default
    denom = va + vb + vc
    v = safe(vb, denom)
    w = safe(vc, denom)
    out = a + ab * v[:, None] + ac * w[:, None]
    # regions, applied from the most general to the most specific so the last wins
    m_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    w_bc = safe(d4 - d3, (d4 - d3) + (d5 - d6))
    out = np.where(m_bc[:, None], b + (c - b) * w_bc[:, None], out)
    m_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    w_ac = safe(d2, d2 - d6)
    out = np.where(m_ac[:, None], a + ac * w_ac[:, None], out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    m_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    v_ab = safe(d1, d1 - d3)
    out = np.where(m_ab[:, None], a + ab * v_ab[:, None], out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    return out, np.linalg.norm(p - out, axis=1)


def closest_surface_distance(vertices, faces, points, *, k: int = 8) -> np.ndarray:
    """(q,) float64 distance (mm) from each of ``points (q, 3)`` to the mesh surface.

    Exact point-triangle distances to the ``k`` faces whose centroids are nearest each point
    (a cKDTree on face centroids); on a reasonably even mesh the closest face is among them.
    """
    v, f = _check_mesh(vertices, faces)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(f) == 0:
        raise RigError("closest_surface_distance needs at least one mesh face, got 0")
    tri = v[f]  # (f, 3, 3)
    k = int(min(k, len(f)))
    _, idx = cKDTree(tri.mean(axis=1)).query(p, k=k)
    idx = np.asarray(idx).reshape(len(p), k)  # (q, k)
    _, d = point_triangle_closest(np.repeat(p, k, axis=0), tri[idx.reshape(-1)])
    return d.reshape(len(p), k).min(axis=1)
