"""Continuity at the border of the expressive area: the falloff band and weight smoothing.

METHOD.md §6/§8 make every vertex outside the marker mesh static (weight 0 on every marker).
Where a border triangle's corner moves (the chin, the jaw markers) the last expressive vertex
moves fully and its static neighbour not at all: a tear. Two optional steps of
:func:`mimika.engine.build_rig` soften that (docs/rig.md):

* :func:`falloff_band`: static vertices within a geodesic distance ``falloff`` (mm) of the
  expressive area take the marker weights of their nearest expressive border vertex scaled by
  a smoothstep of the distance (1 at the border, 0 at ``falloff``); the rest ``1 - s`` is the
  head's (they follow the head as static vertices do).
* :func:`smooth_weights`: a few lazy uniform-Laplacian averaging steps of the (n, m) weight
  rows over the mesh edges between expressive vertices, marker vertices fixed, re-sparsified
  to the six largest weights per row and renormalised to the row's sum (1).

Both are sparse and vectorised (scipy.sparse.csgraph.dijkstra, sparse products); nothing here
mutates its inputs.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from mimika.engine._checks import as_float, is_number, is_whole, short_repr
from mimika.engine.meshgraph import edge_graph, mesh_edges
from mimika.engine.rig import N_INFLUENCES
from mimika.errors import RigError

__all__ = ["border_vertices", "border_distances", "smoothstep_falloff", "falloff_band", "smooth_weights", "top_k_rows",
           "check_falloff_width", "check_smooth_iterations", "MAX_SMOOTH_ITERATIONS", "MAX_FALLOFF_MM"]

#: A band vertex whose scale s falls below this stays static (its weights would round to 0).
MIN_SCALE = 1e-6
#: Most weight-smoothing iterations taken: each is one sparse product over the expressive area;
#: the default is 5, and a few hundred already spread a weight across the whole area.
MAX_SMOOTH_ITERATIONS = 1000
#: The widest falloff band a rig is built with (mm): the largest head mimika reads is 1500 mm
#: across (mimika.io.mesh.HEAD_SIZE_MM), the default is one median marker edge (26 mm on the
#: scanned head), and on an adult head about 250 mm already reaches its back. --falloff 1e300
#: built a rig whose whole head moved with the face's border, as 1000 did.
MAX_FALLOFF_MM = 1500.0


def check_falloff_width(value, *, name: str = "falloff", error: type[Exception] = RigError,
                        maximum: float = MAX_FALLOFF_MM) -> float:
    """A falloff band width (:func:`falloff_band`): a finite distance from 0 to ``maximum`` mm
    (:data:`MAX_FALLOFF_MM` for a width given to :func:`~mimika.engine.build_rig`), as a float, or
    a one-line ``error`` naming it ``name``."""
    v = as_float(value) if is_number(value) else math.nan
    if not (math.isfinite(v) and v >= 0.0):
        raise error(f"{name} must be a finite distance >= 0 mm, got {short_repr(value)}")
    if v > maximum:
        raise error(f"{name} must be at most {maximum:g} mm (as wide as the largest head mimika reads; a band that wide "
                    f"already moves a whole head with the face's border), got {short_repr(value)}")
    return v


def check_smooth_iterations(value, *, name: str = "smooth_iterations", error: type[Exception] = RigError) -> int:
    """A number of weight-smoothing steps (:func:`smooth_weights`): an integer in
    0..``MAX_SMOOTH_ITERATIONS``, or a one-line ``error`` naming it ``name``."""
    if not is_whole(value, 0) or value > MAX_SMOOTH_ITERATIONS:
        raise error(f"{name} must be an integer in 0..{MAX_SMOOTH_ITERATIONS}, got {short_repr(value)}")
    return int(value)


def border_vertices(faces, expressive) -> np.ndarray:
    """(k,) int64 sorted expressive vertices with a mesh-edge neighbour outside the area."""
    ex = np.asarray(expressive, dtype=bool)
    e = mesh_edges(faces)  # (E, 2)
    cross = ex[e[:, 0]] != ex[e[:, 1]]
    ends = e[cross]
    return np.unique(np.where(ex[ends[:, 0]], ends[:, 0], ends[:, 1]))


def border_distances(vertices, faces, expressive, falloff: float) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic (mesh-edge) distance of every vertex outside the area from the area's border.

    Multi-source Dijkstra (``scipy.sparse.csgraph.dijkstra`` with ``min_only=True``) from the
    border vertices, over the mesh edges that have at least one end outside the expressive area
    (so a path runs outward, never across the area), stopped at ``falloff``.

    Parameters
    ----------
    vertices : (n, 3) float64, mm
    faces : (f, 3) int
    expressive : (n,) bool
    falloff : float > 0, mm

    Returns
    -------
    distance : (n,) float64, mm; 0 on border vertices, inf beyond ``falloff`` or unreachable
        (and on interior expressive vertices).
    source : (n,) int64, the nearest border vertex; -1 where ``distance`` is inf.
    """
    ex = np.asarray(expressive, dtype=bool)
    n = len(ex)
    dist = np.full(n, np.inf)
    src = np.full(n, -1, dtype=np.int64)
    border = border_vertices(faces, ex)
    if border.size == 0:
        return dist, src
    G = edge_graph(vertices, faces).tocoo()
    keep = ~(ex[G.row] & ex[G.col])
    G = sp.csr_matrix((G.data[keep], (G.row[keep], G.col[keep])), shape=G.shape)
    d, _, s = dijkstra(G, directed=False, indices=border, min_only=True, limit=float(falloff), return_predecessors=True)
    reached = np.isfinite(d)
    dist[reached] = d[reached]
    src[reached] = s[reached]
    return dist, src


def smoothstep_falloff(distance, falloff: float) -> np.ndarray:
    """Band scale ``s = t^2 (3 - 2 t)``, ``t = clip(1 - d / falloff, 0, 1)``: 1 at the border, 0 at
    ``falloff``, with zero slope at both ends. (n,) float64 from (n,) distances in mm."""
    t = np.clip(1.0 - np.asarray(distance, dtype=np.float64) / float(falloff), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def falloff_band(vertices, faces, influences, weights, expressive, falloff: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Give the static vertices near the expressive area a fading copy of the border's weights.

    A static vertex at geodesic distance ``d < falloff`` from its nearest expressive border
    vertex ``b`` (:func:`border_distances`) gets ``b``'s five largest weights, renormalised to
    ``b``'s row sum (1), times ``s = smoothstep_falloff(d)``; its sixth slot stays 0 (the head's
    slot in a UsdSkel export, so the export is exact with six influences). Its row sums to s and
    the head takes ``1 - s``: Eq. 8 moves it by ``s`` times a five-weight version of ``b``'s
    motion, fading smoothly to the static vertices' zero at ``falloff``.

    Parameters
    ----------
    vertices : (n, 3) float64, mm
    faces : (f, 3) int
    influences : (n, 6) int32 and weights : (n, 6) float32, as built (expressive rows sum to 1,
        others 0)
    expressive : (n,) bool
    falloff : float >= 0, mm; 0 returns the inputs unchanged

    Returns
    -------
    influences : (n, 6) int32, weights : (n, 6) float32 (new arrays), band : (n,) bool, and
    facts: ``band`` (count), ``falloff_mm``, ``dropped_max`` (the largest |sixth weight| of a
    border row that was dropped), ``distance_max_mm``.
    """
    f = check_falloff_width(falloff, maximum=math.inf)  # a default width on a mesh of any size
    infl = np.array(influences, dtype=np.int32)
    w = np.array(weights, dtype=np.float32)
    ex = np.asarray(expressive, dtype=bool)
    n = len(ex)
    band = np.zeros(n, dtype=bool)
    facts = {"band": 0, "falloff_mm": f, "dropped_max": 0.0, "distance_max_mm": 0.0}
    if f == 0.0 or not ex.any() or ex.all():
        return infl, w, band, facts
    dist, src = border_distances(vertices, faces, ex, f)
    s = smoothstep_falloff(dist, f)
    band = ~ex & (src >= 0) & (s >= MIN_SCALE)
    b = np.flatnonzero(band)
    if b.size == 0:
        return infl, w, band, facts
    row = w[src[b]].astype(np.float64)  # (k, 6) border rows, sorted largest first, sum 1
    five = row[:, : N_INFLUENCES - 1]
    five = five * (row.sum(axis=1) / five.sum(axis=1))[:, None] * s[b, None]  # (k, 5), sum s
    wb = np.zeros((b.size, N_INFLUENCES), dtype=np.float32)
    wb[:, : N_INFLUENCES - 1] = five.astype(np.float32)
    ib = infl[src[b]].copy()
    ib[:, -1] = ib[:, 0]  # the zero sixth slot repeats the first marker (padding rule)
    w[b] = wb
    infl[b] = ib
    facts.update(
        band=int(b.size),
        dropped_max=float(np.abs(row[:, -1]).max()),
        distance_max_mm=float(dist[b].max()),
    )
    return infl, w, band, facts


def top_k_rows(W: sp.csr_matrix, k: int) -> sp.csr_matrix:
    """Keep the ``k`` largest entries of each row of a CSR matrix (ties by column), vectorised."""
    W = sp.csr_matrix(W)
    W.sum_duplicates()
    rows = np.repeat(np.arange(W.shape[0]), np.diff(W.indptr))
    order = np.lexsort((W.indices, -W.data, rows))  # by row, then largest first, then column
    r = rows[order]
    rank = np.arange(len(order)) - W.indptr[r]
    keep = order[rank < k]
    out = sp.csr_matrix((W.data[keep], (rows[keep], W.indices[keep])), shape=W.shape)
    out.sort_indices()
    return out


def smooth_weights(
    faces, influences, weights, expressive, fixed, iterations: int, *, edge_ok=None, allowed_markers=None
) -> tuple[np.ndarray, np.ndarray]:
    """Lazy uniform-Laplacian smoothing of the weight rows inside the expressive area.

    ``W <- (W + A W) / 2`` per iteration, ``A`` the row-normalised adjacency of the mesh edges
    whose two ends are expressive (and ``edge_ok``); rows of ``fixed`` vertices (the marker
    vertices: weight 1 on their marker, METHOD.md §8 property 3) are restored after each step.
    Every step averages rows that sum to 1, so rows keep summing to 1 (partition of unity and
    translation exactness). Then, per row: weights on markers the row may not use
    (``allowed_markers``, the lips and eyelids rule) are dropped, the six largest are kept and
    the row is rescaled to its pre-smoothing sum. A row whose rescaling factor would be 2 or more
    (cancelling weights) keeps its original weights.

    Parameters
    ----------
    faces : (f, 3) int
    influences : (n, 6) int32, weights : (n, 6) float32 (expressive rows sum to 1)
    expressive, fixed : (n,) bool
    iterations : int >= 0 (0 returns copies of the inputs)
    edge_ok : callable ``(i, j) -> (E,) bool`` on edge end arrays, optional
    allowed_markers : (n, m) bool sparse-able or dense, optional; False = weight forced to 0

    Returns
    -------
    influences : (n, 6) int32, weights : (n, 6) float32, sorted largest first, rows padded with
    the first marker at weight 0 (new arrays).
    """
    it = check_smooth_iterations(iterations)
    infl = np.array(influences, dtype=np.int32)
    w = np.array(weights, dtype=np.float32)
    ex = np.asarray(expressive, dtype=bool)
    if it == 0 or not ex.any():
        return infl, w
    n, k = infl.shape
    m = int(infl.max()) + 1 if allowed_markers is None else np.shape(allowed_markers)[1]
    rows = np.repeat(np.arange(n), k)
    W0 = sp.csr_matrix((w.reshape(-1).astype(np.float64), (rows, infl.reshape(-1))), shape=(n, m))
    W0.sum_duplicates()
    e = mesh_edges(faces)
    e = e[ex[e[:, 0]] & ex[e[:, 1]]]
    if edge_ok is not None and len(e):
        e = e[np.asarray(edge_ok(e[:, 0], e[:, 1]), dtype=bool)]
    A = sp.csr_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n))
    deg = np.asarray(A.sum(axis=1)).reshape(-1)
    moving = ex & ~np.asarray(fixed, dtype=bool) & (deg > 0)
    inv = np.where(moving, 0.5 / np.maximum(deg, 1.0), 0.0)
    step = sp.diags(inv) @ A + sp.diags(np.where(moving, 0.5, 1.0))  # (n, n) rows sum to 1
    W = W0
    for _ in range(it):  # a few sparse products, not a loop over vertices
        W = (step @ W).tocsr()
    if allowed_markers is not None:
        W = W.multiply(sp.csr_matrix(allowed_markers)).tocsr()
    W = top_k_rows(W, k)
    before = np.asarray(W0.sum(axis=1)).reshape(-1)
    after = np.asarray(W.sum(axis=1)).reshape(-1)
    ok = moving & (after > 0.5 * np.abs(before))
    W = (sp.diags(np.where(ok, before / np.where(ok, after, 1.0), 0.0)) @ W).tocsr()
    W.eliminate_zeros()
    # back to (n, 6) slots, largest first
    cnt = np.diff(W.indptr)
    r = np.repeat(np.arange(n), cnt)
    order = np.lexsort((W.indices, -W.data, r))
    slot = np.arange(len(order)) - W.indptr[r[order]]
    new_i = np.zeros((n, k), dtype=np.int32)
    new_w = np.zeros((n, k), dtype=np.float64)
    new_i[r[order], slot] = W.indices[order]
    new_w[r[order], slot] = W.data[order]
    new_i = np.where(np.arange(k) < cnt[:, None], new_i, new_i[:, :1])
    out_i = np.where(ok[:, None], new_i, infl)
    out_w = np.where(ok[:, None], new_w, w.astype(np.float64)).astype(np.float32)
    # float32 rounding: the largest weight absorbs it, as pack_influences does
    out_w[ok, 0] = (before[ok] - out_w[ok, 1:].astype(np.float64).sum(axis=1)).astype(np.float32)
    return out_i.astype(np.int32), out_w
