"""The six weights of Peszor et al.: projection (Eq. 3-5), Bezier fit (Eq. 6), weights (Eq. 7).

METHOD.md §7-8, step by step, vectorised over vertices:

1. :func:`project_barycentric` - Eq. 3 apex of the three edge planes, Eq. 4 central projection
   onto the owner triangle's plane, Eq. 5 (3-D dot-product form) barycentric coordinates.
2. :func:`fit_control_points` - Eq. 6: one quadratic Bezier control point per marker edge,
   shared by the two triangles on it, all fitted together as one regularised sparse
   least-squares problem.
3. :func:`edge_coefficients` - each control point as an affine combination of the four markers
   around its edge (A, B, the opposite markers C and D), sum-to-one exact.
4. :func:`six_weights` - Eq. 7 made well defined: ``w_A = a^2 + sum_e 2 beta_e c_A(e)``, ...
   :func:`linear_weights` gives plain barycentric weights on the same triangles (a peer).

Everything is plain arrays in, arrays out; nothing here mutates its inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from mimika.engine._checks import check_regulariser
from mimika.engine.marker_mesh import MarkerMesh
from mimika.engine.records import MarkerLayout
from mimika.engine.rig import N_INFLUENCES
from mimika.engine.surface import _plane_barycentric
from mimika.errors import RigError

__all__ = [
    "Projection",
    "project_barycentric",
    "fit_control_points",
    "edge_markers",
    "separation_matrix",
    "edge_coefficients",
    "edge_expressions",
    "solve_sum_to_one",
    "six_weights",
    "linear_weights",
    "bezier_points",
    "pack_influences",
    "weight_jumps",
    "negative_weight_counts",
    "NEG_TOL",
]

#: A weight below -NEG_TOL counts as negative (float rounding of a zero is not counted).
NEG_TOL = 1e-6

#: |det| of the three unit edge-plane normals below which the apex of Eq. 3 is taken to lie at
#: infinity (a flat neighbourhood) and Eq. 4 becomes the orthogonal projection along n_T.
DET_TOL = 1e-9
#: A barycentric coordinate below -CLAMP_TOL counts as "outside T" (clamped).
CLAMP_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class Projection:
    """Result of Eq. 3-5 for every vertex.

    Attributes
    ----------
    barycentric : (n, 3) float64
        (a, b, c) of each vertex in its owner triangle (A, B, C); rows sum to 1. Static vertices
        (owner -1) get (0, 0, 0).
    projected : (n, 3) float64, mm
        ``v'`` of Eq. 4 (before clamping); the vertex itself for static vertices.
    clamped : (n,) bool
        Vertices whose projection fell outside their triangle and were clamped.
    orthogonal : (n,) bool
        Expressive vertices projected orthogonally along n_T (flat neighbourhood, or the vertex
        lies at or beyond the apex) instead of centrally from the apex.
    """

    barycentric: np.ndarray
    projected: np.ndarray
    clamped: np.ndarray
    orthogonal: np.ndarray


def _check_owner(marker_mesh: MarkerMesh, vertices, owner) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    o = np.asarray(owner)
    if v.ndim != 2 or v.shape[1] != 3:
        raise RigError(f"vertices must be (n, 3), got {v.shape}")
    if o.shape != (v.shape[0],) or o.dtype.kind not in "iu":
        raise RigError(f"owner must be ({v.shape[0]},) integers, got {o.shape} {o.dtype}")
    if o.size and (o.min() < -1 or o.max() >= marker_mesh.n_triangles):
        raise RigError(f"owner must be -1 or below {marker_mesh.n_triangles}, got range [{o.min()}, {o.max()}]")
    return v, o.astype(np.int64)


def project_barycentric(marker_mesh: MarkerMesh, vertices, owner, /, *, det_tol: float = DET_TOL) -> Projection:
    """Barycentric coordinates of each vertex in its owner triangle (Eq. 3, 4, 5; METHOD.md §7).

    Parameters
    ----------
    marker_mesh : MarkerMesh
        Marker triangles with their inward edge-plane normals (the planes through A, B, C).
    vertices : (n, 3) float, mm
    owner : (n,) int
        Owner triangle of each vertex, -1 for a static vertex.
    det_tol : float
        Below this ``|det|`` of the three edge-plane normals the apex is at infinity.

    Returns
    -------
    Projection

    Notes
    -----
    Eq. 3: the apex ``p_int`` solves ``n_j . x = n_j . P_j`` (j = 0, 1, 2), batched with
    ``np.linalg.solve``. Eq. 4 is evaluated in the stable form
    ``v' = v - h_v d`` with ``h_v = (v - A) . n_T`` and ``d = (p_int - v) / ((p_int - v) . n_T)``,
    algebraically the paper's ``p_int + (v - p_int) ((A - p_int) . n) / ((v - p_int) . n)``
    but free of the cancellation when the apex is far away. When ``|det| < det_tol``, or the
    vertex lies at or beyond the apex (its central projection would flip), ``d = n_T``: the
    orthogonal projection. Eq. 5 uses the 3-D dot-product form. A projection outside T (from a
    'nearest triangle' owner, or a vertex beyond the marker mesh's border) is clamped to the
    point of T nearest to ``v'`` (on one of its edges) and flagged in ``clamped``. METHOD.md §7
    says "clamp and renormalise" without saying how: the nearest point was measured on the ICT
    benchmark to cut the RMS error by 2 % against ``max(., 0)`` and renormalising (whose point
    can lie far along an edge from ``v'``), for linear and six weights alike
    (docs/benchmarks-rig.md). No division by ~0 anywhere.
    """
    v, o = _check_owner(marker_mesh, vertices, owner)
    n = v.shape[0]
    bary = np.zeros((n, 3))
    proj = v.copy()
    clamped = np.zeros(n, dtype=bool)
    ortho = np.zeros(n, dtype=bool)
    ex = np.flatnonzero(o >= 0)
    if ex.size == 0:
        return Projection(bary, proj, clamped, ortho)
    t = o[ex]
    mm = marker_mesh
    # per-triangle apex (Eq. 3), computed once per triangle, then gathered
    N = mm.edge_plane_normals  # (T, 3, 3): row j = normal of plane j
    P = mm.corners  # (T, 3, 3): plane j passes through corner j
    det = np.linalg.det(N)  # (T,)
    finite = np.abs(det) >= det_tol
    rhs = np.einsum("tjk,tjk->tj", N, P)  # (T, 3)
    apex = np.zeros((mm.n_triangles, 3))
    if finite.any():
        apex[finite] = np.linalg.solve(N[finite], rhs[finite][..., None])[..., 0]
    nT = mm.normals  # (T, 3)
    A = P[:, 0]  # (T, 3)
    scale = np.linalg.norm(P[:, 1] - P[:, 0], axis=1) + np.linalg.norm(P[:, 2] - P[:, 0], axis=1)  # (T,)
    h_apex = np.einsum("tk,tk->t", apex - A, nT)  # (T,) apex height over T's plane
    finite &= np.abs(h_apex) > 1e-9 * scale  # an apex in T's own plane is no apex

    vv = v[ex]  # (k, 3)
    n_k = nT[t]  # (k, 3)
    hv = np.einsum("kc,kc->k", vv - A[t], n_k)  # (k,) vertex height over T's plane
    ha = h_apex[t]
    fin = finite[t]
    with np.errstate(divide="ignore", invalid="ignore"):
        # the vertex must lie strictly on the triangle's side of the apex for Eq. 4
        rel = np.where(fin, (ha - hv) / np.where(fin, ha, 1.0), 0.0)  # (k,)
    central = fin & (rel > 1e-6)
    d = n_k.copy()  # (k, 3) projection direction, normalised so that d . n_T = 1
    if central.any():
        to_apex = apex[t[central]] - vv[central]  # (c, 3)
        d[central] = to_apex / np.einsum("kc,kc->k", to_apex, n_k[central])[:, None]
    vp = vv - hv[:, None] * d  # (k, 3) Eq. 4, in T's plane
    proj[ex] = vp
    ortho[ex] = ~central

    # Eq. 5, 3-D dot-product form
    C = P[t]  # (k, 3, 3) corners A, B, C
    abc, ok = _plane_barycentric(vp, C)  # (k, 3) signed
    if not ok.all():
        raise RigError("a marker triangle that owns vertices is degenerate (its three markers are collinear)")
    out = abc.min(axis=1) < -CLAMP_TOL
    if out.any():
        abc[out] = _clamp_to_triangle(C[out], vp[out])
    clamped[ex] = out
    bary[ex] = abc
    return Projection(bary, proj, clamped, ortho)


def _clamp_to_triangle(corners: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of the point of each triangle nearest to a point outside it.

    ``corners`` (k, 3, 3) A, B, C; ``points`` (k, 3) in the triangle's plane, outside it. The
    nearest point lies on an edge: each point is projected onto the three edge segments
    (parameter clamped to [0, 1]) and the nearest wins. Returns (k, 3), rows >= 0 summing to 1.
    """
    a = corners
    b = np.roll(corners, -1, axis=1)  # edge j runs from corner j to corner j + 1
    e = b - a  # (k, 3, 3)
    ee = np.einsum("kjc,kjc->kj", e, e)
    s = np.clip(np.einsum("kjc,kjc->kj", points[:, None, :] - a, e) / np.maximum(ee, 1e-300), 0.0, 1.0)  # (k, 3)
    q = a + s[..., None] * e
    j = np.argmin(np.einsum("kjc,kjc->kj", q - points[:, None, :], q - points[:, None, :]), axis=1)  # (k,)
    r = np.arange(len(j))
    out = np.zeros((len(j), 3))
    out[r, j] = 1.0 - s[r, j]
    out[r, (j + 1) % 3] += s[r, j]
    return out


def _betas(bary: np.ndarray) -> np.ndarray:
    """(k, 3) -> (k, 3): beta of edges (A,B), (B,C), (C,A): ab, bc, ca."""
    return bary * np.roll(bary, -1, axis=1)


def _corner_term(marker_mesh: MarkerMesh, t: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(k, 3): A a^2 + B b^2 + C c^2."""
    return np.einsum("kj,kjc->kc", bary**2, marker_mesh.corners[t])


def fit_control_points(marker_mesh: MarkerMesh, vertices, owner, barycentric, /, *, lam_fit: float) -> np.ndarray:
    """Fit the edge control points of the quadratic Bezier triangles to the vertices (Eq. 6).

    ``S(a, b, c) = A a^2 + B b^2 + C c^2 + 2 P_AB ab + 2 P_BC bc + 2 P_CA ca``, one control point
    per marker edge, shared by the two triangles on it (METHOD.md §8). With (a, b, c) fixed, S is
    linear in the control points; all of them are fitted together by minimising

        sum_i |S_i - v_i|^2 + sum_e lam_e |P_e - (M_e0 + M_e1)/2|^2,
        lam_e = lam_fit * (D_e + 1/4),   D_e = sum_i (2 beta_{e,i})^2

    over the expressive vertices i. ``D_e`` is the diagonal of the normal matrix (how much data
    sees edge e); 1/4 is one vertex at the edge's midpoint, so an edge that no vertex sees stays
    at its midpoint. Both terms are in mm^2, so ``lam_fit`` is dimensionless and independent of
    units and of mesh density: ``lam_fit = 1`` pulls an isolated edge halfway from its
    least-squares point to the midpoint. Solved by the sparse normal equations (one
    factorisation, three right-hand sides).

    Parameters
    ----------
    marker_mesh : MarkerMesh
    vertices : (n, 3) float, mm
    owner : (n,) int, -1 static
    barycentric : (n, 3) float, from :func:`project_barycentric`
    lam_fit : float > 0, or ``inf`` (control points exactly at the edge midpoints)

    Returns
    -------
    (E, 3) float64, mm: control point of each edge of ``marker_mesh.edges``.
    """
    v, o = _check_owner(marker_mesh, vertices, owner)
    lam = check_regulariser(lam_fit, name="lam_fit", error=RigError)
    edges = marker_mesh.edges
    E = len(edges)
    mid = 0.5 * (marker_mesh.positions[edges[:, 0]] + marker_mesh.positions[edges[:, 1]])  # (E, 3)
    if np.isinf(lam):
        return mid
    ex = np.flatnonzero(o >= 0)
    if ex.size == 0:
        return mid
    t = o[ex]
    bary = np.asarray(barycentric, dtype=np.float64)[ex]
    k = ex.size
    vals = 2.0 * _betas(bary)  # (k, 3)
    cols = marker_mesh.tri_edges[t]  # (k, 3)
    rows = np.repeat(np.arange(k), 3)
    M = sp.csr_matrix((vals.reshape(-1), (rows, cols.reshape(-1))), shape=(k, E))  # (k, E)
    R = v[ex] - _corner_term(marker_mesh, t, bary)  # (k, 3)
    G = (M.T @ M).tocsc()  # (E, E)
    D = G.diagonal()
    lam_e = lam * (D + 0.25)  # (E,)
    G = (G + sp.diags(lam_e)).tocsc()
    rhs = np.asarray(M.T @ R) + lam_e[:, None] * mid  # (E, 3)
    solve = spla.factorized(G)
    return np.stack([solve(rhs[:, c]) for c in range(3)], axis=1)


def edge_markers(marker_mesh: MarkerMesh) -> np.ndarray:
    """(E, 4) int64 markers around each edge: its two ends (i < j), then the third marker of
    ``edge_triangles[:, 0]`` and of ``edge_triangles[:, 1]`` (-1 on a border)."""
    edges = marker_mesh.edges
    et = marker_mesh.edge_triangles  # (E, 2)
    tris = marker_mesh.triangles
    out = np.full((len(edges), 4), -1, dtype=np.int64)
    out[:, :2] = edges
    for s in range(2):  # the two sides of each edge (not a loop over vertices)
        has = et[:, s] >= 0
        tt = tris[et[has, s]]  # (h, 3)
        not_end = (tt != edges[has, :1]) & (tt != edges[has, 1:2])
        out[has, 2 + s] = tt[np.arange(len(tt)), np.argmax(not_end, axis=1)]
    return out


def separation_matrix(labels, layout: MarkerLayout | None) -> np.ndarray:
    """(m, m) bool: markers p, q lie in two groups that ``layout.separations`` keeps apart."""
    labels = tuple(labels)
    m = len(labels)
    sep = np.zeros((m, m), dtype=bool)
    if layout is None:
        return sep
    index = {lab: i for i, lab in enumerate(labels)}
    for g1, g2 in layout.separations:
        a = [index[x] for x in layout.groups.get(g1, ()) if x in index]
        b = [index[x] for x in layout.groups.get(g2, ()) if x in index]
        if a and b:
            sep[np.ix_(a, b)] = True
            sep[np.ix_(b, a)] = True
    return sep


def edge_coefficients(
    marker_mesh: MarkerMesh, control_points, /, *, lam_affine: float, separated=None
) -> tuple[np.ndarray, np.ndarray]:
    """Each edge control point as an affine combination of the four markers around the edge.

    ``P_AB = c_A A + c_B B + c_C C + c_D D`` with ``c_A + c_B + c_C + c_D = 1`` exactly,
    minimising (METHOD.md §8, Eq. 7 made well defined)

        |c_A A + c_B B + c_C C + c_D D - P_AB|^2 + lam_affine |AB|^2 |c - (1/2, 1/2, 0, 0)|^2.

    The first term is in mm^2 and a unit change of c moves the point by about |AB|, so scaling the
    regulariser by the squared edge length makes ``lam_affine`` dimensionless. Solved as a
    batched 5x5 KKT system (the Lagrange multiplier carries the sum-to-one constraint).

    A border edge has no D: only A, B, C. **Lips and eyelids rule**: an opposite marker is not
    used when it is separated (``separated[p, q]``, from ``layout.separations``) from any marker
    of the other triangle on that edge; that side is treated as a border. So an edge between the
    upper- and lower-lip triangles never expresses the upper side's control point with a
    lower-lip marker, and vice versa: upper-lip vertices get no weight on lower-lip markers.

    Parameters
    ----------
    marker_mesh : MarkerMesh
    control_points : (E, 3) float, mm, from :func:`fit_control_points`
    lam_affine : float > 0, or ``inf`` (exactly (1/2, 1/2, 0, 0): linear weights)
    separated : (m, m) bool, optional

    Returns
    -------
    markers : (E, 4) int64, from :func:`edge_markers` with unused markers set to -1
    coeffs : (E, 4) float64, rows sum to 1; 0 where the marker is unused
    """
    lam = check_regulariser(lam_affine, name="lam_affine", error=RigError)
    pts = marker_mesh.positions
    em = edge_markers(marker_mesh)  # (E, 4)
    E = len(em)
    P = np.asarray(control_points, dtype=np.float64)
    if P.shape != (E, 3):
        raise RigError(f"control points must be ({E}, 3), got {P.shape}")
    active = em >= 0  # (E, 4)
    if separated is not None:
        sep = np.asarray(separated, dtype=bool)
        m = len(pts)
        if sep.shape != (m, m):
            raise RigError(f"separated must be ({m}, {m}), got {sep.shape}")
        safe = np.maximum(em, 0)
        drop = np.zeros((E, 2), dtype=bool)
        for s, other in ((2, 3), (3, 2)):  # opposite marker of side s vs the other triangle (A, B, X)
            x = safe[:, s]
            clash = sep[x, safe[:, 0]] | sep[x, safe[:, 1]] | sep[x, safe[:, other]]
            drop[:, s - 2] = clash & (em[:, s] >= 0) & (em[:, other] >= 0)
        active[:, 2:] &= ~drop
    c0 = np.array([0.5, 0.5, 0.0, 0.0])
    coeffs = np.zeros((E, 4))
    if np.isinf(lam):
        coeffs[:] = c0
    else:
        mid = 0.5 * (pts[em[:, 0]] + pts[em[:, 1]])  # (E, 3)
        Y = np.where(active[..., None], pts[np.maximum(em, 0)] - mid[:, None, :], 0.0)  # (E, 4, 3)
        q = P - mid  # (E, 3)
        L2 = np.sum((pts[em[:, 0]] - pts[em[:, 1]]) ** 2, axis=1)  # (E,)
        mu = lam * L2  # (E,)
        try:
            coeffs = solve_sum_to_one(np.einsum("eic,ejc->eij", Y, Y), np.einsum("eic,ec->ei", Y, q) + mu[:, None] * c0, mu, active)
        except np.linalg.LinAlgError:  # mu ~ 0 on a flat quad: nothing pins the coefficients
            raise RigError(f"lam_affine {lam_affine!r} is too small: an edge's affine system is singular (its four "
                           "markers are coplanar); use a larger value (the default is 3)") from None
    markers = np.where(active, em, -1)
    return markers, coeffs


def edge_expressions(
    marker_mesh: MarkerMesh, vertices, owner, projection: Projection, /, *, lam_fit: float, lam_affine: float, separated=None
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 6-7 as :func:`mimika.engine.build.build_rig` runs them: the Bezier fit, then the edge expressions.

    The control points are fitted on the vertices that project inside their triangle only: a
    clamped one (outside the marker mesh's reach) would pull them toward where S is not defined.
    Returns :func:`edge_coefficients`' ``(markers, coeffs)``, the input of :func:`six_weights`.
    """
    fit_owner = np.where(projection.clamped, -1, np.asarray(owner, dtype=np.int64))
    P = fit_control_points(marker_mesh, vertices, fit_owner, projection.barycentric, lam_fit=lam_fit)
    return edge_coefficients(marker_mesh, P, lam_affine=lam_affine, separated=separated)


def solve_sum_to_one(gram, h, mu, active) -> np.ndarray:
    """Batched ``min x^T (G + mu I) x - 2 h^T x`` subject to ``sum x = 1``, inactive slots 0.

    The KKT system of a sum-to-one ridge least-squares problem per row, solved for all rows at
    once (``np.linalg.solve``); an inactive slot gets an identity row and a zero column, so it
    comes out exactly 0. Serves the affine edge expressions (:func:`edge_coefficients`) and the
    trained weights (:func:`mimika.engine.train.train_rig`).

    Parameters
    ----------
    gram : (k, s, s) float64, the data's Gram matrices
    h : (k, s) float64, the right-hand sides (data term plus ``mu`` times the ridge target)
    mu : float or (k,) float64, the ridge weight per row
    active : (k, s) bool

    Returns
    -------
    (k, s) float64; active entries of each row sum to 1, inactive ones are 0.

    Raises
    ------
    numpy.linalg.LinAlgError
        A singular system (not expected for ``mu > 0``).
    """
    k, s = active.shape
    mu = np.broadcast_to(np.asarray(mu, dtype=np.float64), (k,))
    K = np.zeros((k, s + 1, s + 1))
    K[:, :s, :s] = gram + mu[:, None, None] * np.eye(s)
    K[:, :s, s] = active
    K[:, s, :s] = active
    rhs = np.zeros((k, s + 1))
    rhs[:, :s] = h
    rhs[:, s] = 1.0
    off = ~active  # inactive slots: x = 0 (identity row, zero column)
    diag = np.arange(s)
    K[:, :s, :s] = np.where(off[:, None, :] | off[:, :, None], 0.0, K[:, :s, :s])
    K[:, diag, diag] = np.where(off, 1.0, K[:, diag, diag])
    rhs[:, :s] = np.where(off, 0.0, rhs[:, :s])
    x = np.linalg.solve(K, rhs[..., None])[:, :s, 0]
    x[off] = 0.0
    return x


def pack_influences(slot_markers: np.ndarray, slot_weights: np.ndarray, static: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sort per-vertex (marker, weight) slots largest weight first and pad to six (METHOD.md §8).

    Parameters
    ----------
    slot_markers : (n, s) int, marker per slot, -1 for an unused slot (s <= 6)
    slot_weights : (n, s) float64, 0 on unused slots
    static : (n,) bool, rows that get all zeros

    Returns
    -------
    influences : (n, 6) int32, largest weight first; ties by marker index, unused slots last;
        padding repeats the first marker with weight 0; static rows all 0
    weights : (n, 6) float32; expressive rows sum to 1 (the largest weight absorbs the float32
        rounding), static rows 0
    """
    n, s = slot_markers.shape
    mk = np.full((n, N_INFLUENCES), -1, dtype=np.int64)
    wt = np.zeros((n, N_INFLUENCES))
    mk[:, :s] = slot_markers
    wt[:, :s] = np.where(slot_markers >= 0, slot_weights, 0.0)
    big = np.iinfo(np.int64).max
    key_m = np.where(mk >= 0, mk, big)
    order = np.lexsort((key_m, -wt), axis=-1)  # primary -w, then marker index, unused last
    mk = np.take_along_axis(mk, order, axis=1)
    wt = np.take_along_axis(wt, order, axis=1)
    first = mk[:, :1]
    mk = np.where(mk >= 0, mk, first)
    mk[static] = 0
    wt[static] = 0.0
    wt[np.abs(wt) < 1e-20] = 0.0  # below float32's range: exactly 0 (the sum is fixed below)
    w32 = wt.astype(np.float32)
    ex = ~static
    rest = w32[ex, 1:].astype(np.float64).sum(axis=1)
    w32[ex, 0] = (1.0 - rest).astype(np.float32)
    return mk.astype(np.int32), w32


def six_weights(
    marker_mesh: MarkerMesh, owner, barycentric, edge_marker_ids, edge_coeffs, /
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 7 made well defined: six weights per expressive vertex (METHOD.md §8).

    For a vertex with (a, b, c) in T = (A, B, C), ``beta_AB = ab``, ``beta_BC = bc``,
    ``beta_CA = ca`` and each edge's affine coefficients ``c_X(e)``:

        w_A = a^2 + sum_e 2 beta_e c_A(e)    (likewise w_B with b^2, w_C with c^2)
        w_X = sum_e 2 beta_e c_X(e)          for the markers D, E, F across AB, BC, CA.

    Since every expression is affine and ``(a + b + c)^2 = 1``, the weights sum to 1 exactly.

    Parameters
    ----------
    marker_mesh : MarkerMesh
    owner : (n,) int, -1 static
    barycentric : (n, 3) float64
    edge_marker_ids, edge_coeffs : (E, 4) from :func:`edge_coefficients`

    Returns
    -------
    influences : (n, 6) int32 and weights : (n, 6) float32, as :func:`pack_influences`.
    """
    o = np.asarray(owner, dtype=np.int64)
    n = o.shape[0]
    static = o < 0
    ex = np.flatnonzero(~static)
    slots = np.full((n, 6), -1, dtype=np.int64)
    wts = np.zeros((n, 6))
    if ex.size:
        t = o[ex]
        bary = np.asarray(barycentric, dtype=np.float64)[ex]  # (k, 3)
        S = np.concatenate([marker_mesh.triangles[t], marker_mesh.opposite[t]], axis=1)  # (k, 6)
        # a marker that appears twice (two edges with one opposite marker) keeps its first slot
        dup = np.zeros(S.shape, dtype=bool)
        for j in range(1, 6):
            dup[:, j] = (S[:, j : j + 1] == S[:, :j]).any(axis=1)
        S = np.where(dup | (S < 0), -2, S)  # -2 never equals an edge marker id (>= -1)
        ids = np.asarray(edge_marker_ids)[marker_mesh.tri_edges[t]]  # (k, 3, 4)
        cf = np.asarray(edge_coeffs)[marker_mesh.tri_edges[t]] * (2.0 * _betas(bary))[..., None]  # (k, 3, 4)
        match = ids[..., None] == S[:, None, None, :]  # (k, 3, 4, 6)
        if not match.any(axis=-1)[ids >= 0].all():
            raise RigError("an edge expression uses a marker outside its triangle's six (inconsistent marker mesh)")
        w = bary**2 @ np.eye(3, 6)  # (k, 6): a^2, b^2, c^2 on slots A, B, C
        w += np.einsum("kje,kjes->ks", cf, match.astype(np.float64))
        slots[ex] = np.where(S >= 0, S, -1)
        wts[ex] = w
    return pack_influences(slots, wts, static)


def linear_weights(marker_mesh: MarkerMesh, owner, barycentric, /) -> tuple[np.ndarray, np.ndarray]:
    """Plain linear barycentric weights (a, b, c) on A, B, C of the owner triangle (the peer).

    Returns influences (n, 6) int32 and weights (n, 6) float32 like :func:`six_weights`.
    """
    o = np.asarray(owner, dtype=np.int64)
    static = o < 0
    slots = np.where(static[:, None], -1, marker_mesh.triangles[np.maximum(o, 0)])
    wts = np.where(static[:, None], 0.0, np.asarray(barycentric, dtype=np.float64))
    return pack_influences(slots, wts, static)


def bezier_points(marker_mesh: MarkerMesh, owner, barycentric, control_points, /) -> np.ndarray:
    """(n, 3) Eq. 6 Bezier point S(a, b, c) of each vertex; NaN for static vertices."""
    o = np.asarray(owner, dtype=np.int64)
    out = np.full((o.shape[0], 3), np.nan)
    ex = np.flatnonzero(o >= 0)
    if ex.size:
        t = o[ex]
        bary = np.asarray(barycentric, dtype=np.float64)[ex]
        P = np.asarray(control_points, dtype=np.float64)[marker_mesh.tri_edges[t]]  # (k, 3, 3)
        out[ex] = _corner_term(marker_mesh, t, bary) + np.einsum("kj,kjc->kc", 2.0 * _betas(bary), P)
    return out


def weight_jumps(weight_matrix, faces, owner, /) -> dict[str, float]:
    """Seam metric (METHOD.md §8 property 4): weight jumps along mesh edges.

    For every mesh edge (i, j) with both ends expressive, the jump is ``max_k |w_ik - w_jk|``
    (L-infinity over markers). Edges whose ends have different owner triangles cross a
    marker-triangle edge ("across"); the others lie inside one triangle ("inside").

    Parameters
    ----------
    weight_matrix : (n, m) sparse, the rig's Eq. 8 weights
    faces : (f, 3) int
    owner : (n,) int, -1 static

    Returns
    -------
    dict with ``across_max``, ``inside_max``, ``across_p99``, ``inside_p99`` and
    ``ratio`` (= across_max / inside_max; 0 when there is nothing to compare).
    """
    W = sp.csr_matrix(weight_matrix)
    o = np.asarray(owner, dtype=np.int64)
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    e = e[(o[e[:, 0]] >= 0) & (o[e[:, 1]] >= 0)]
    res = {"across_max": 0.0, "inside_max": 0.0, "across_p99": 0.0, "inside_p99": 0.0, "ratio": 0.0}
    if len(e) == 0:
        return res
    diff = abs(W[e[:, 0]] - W[e[:, 1]])  # (k, m) sparse
    jump = np.asarray(diff.max(axis=1).todense()).reshape(-1)  # (k,)
    across = o[e[:, 0]] != o[e[:, 1]]
    for name, sel in (("across", across), ("inside", ~across)):
        if sel.any():
            res[f"{name}_max"] = float(jump[sel].max())
            res[f"{name}_p99"] = float(np.percentile(jump[sel], 99))
    if res["inside_max"] > 0:
        res["ratio"] = res["across_max"] / res["inside_max"]
    return res


def negative_weight_counts(weights, expressive) -> dict:
    """``negative_weights`` (how many weights of the expressive rows lie below ``-NEG_TOL``) and
    ``min_weight`` (their smallest weight, 0 without expressive rows): the rig summary's numbers,
    for a built rig, a trained one and ``mimika info`` alike."""
    w = np.asarray(weights)[np.asarray(expressive, dtype=bool)]
    return {"negative_weights": int((w < -NEG_TOL).sum()), "min_weight": float(w.min()) if w.size else 0.0}
