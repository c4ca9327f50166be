"""Marker triangulation (METHOD.md §5, paper §3.2): automatic (Delaunay) or by hand, validated.

The marker mesh must be "topologically correct": every marker edge shared by at most two
triangles, triangles consistently oriented with normals toward the facing direction (outward),
one connected patch without bow-tie markers. Lips and eyelids are kept apart through the
layout's ``separations``. Errors name the offending markers.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import Delaunay, QhullError

from mimika.engine._checks import check_positive, freeze_arrays, index_array
from mimika.engine.meshgraph import closest_surface_distance, edge_graph, nearest_vertices
from mimika.engine.records import MarkerLayout
from mimika.engine.surface import vertex_normals
from mimika.errors import TriangulationError

__all__ = [
    "TriangulationReport",
    "triangulate_markers",
    "explain_triangulation",
    "triangles_from_layout",
    "validate_triangulation",
]

_log = logging.getLogger(__name__)

#: Reasons a Delaunay triangle is dropped, in the order they are tested.
DROP_REASONS = ("degenerate", "backfacing", "long_edge", "sliver", "separation", "surface_gap", "detour", "dangling")

# sample points inside a triangle (barycentric) for the surface-gap test
_SAMPLES = np.array(
    [[1 / 3, 1 / 3, 1 / 3], [0.6, 0.2, 0.2], [0.2, 0.6, 0.2], [0.2, 0.2, 0.6], [0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]]
)


@dataclass(frozen=True, slots=True, eq=False)
class TriangulationReport:
    """What :func:`explain_triangulation` kept and dropped.

    Attributes
    ----------
    triangles : (T, 3) int32
        Kept marker triangles, oriented outward.
    dropped : tuple of ((str, str, str), str)
        Each dropped Delaunay triangle as its labels and the reason (one of ``DROP_REASONS``).
    unused : tuple of str
        Markers in no kept triangle.
    """

    triangles: np.ndarray
    dropped: tuple[tuple[tuple[str, str, str], str], ...]
    unused: tuple[str, ...]

    def __post_init__(self) -> None:
        freeze_arrays(self, "triangles")

    def counts(self) -> dict[str, int]:
        """Number of dropped triangles per reason."""
        out = dict.fromkeys(DROP_REASONS, 0)
        for _, why in self.dropped:
            out[why] += 1
        return out


# --------------------------------------------------------------------------- helpers


def _sorted_edges(tris: np.ndarray) -> np.ndarray:
    """(T, 3, 2) undirected edges (A,B), (B,C), (C,A), each sorted."""
    d = np.stack([tris, np.roll(tris, -1, axis=1)], axis=-1)
    return np.sort(d, axis=-1)


def _edge_ids(tris: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique edges (E, 2), (T, 3) edge id per triangle edge, (E,) use counts."""
    key = _sorted_edges(tris).reshape(-1, 2)
    edges, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return edges, inv.reshape(-1, 3), counts


def _dual_graph(tris: np.ndarray):
    """(T, T) sparse adjacency of triangles sharing an edge (edges used at most twice)."""
    T = len(tris)
    _, tri_e, _ = _edge_ids(tris)
    flat = tri_e.reshape(-1)
    owner = np.repeat(np.arange(T), 3)
    order = np.argsort(flat, kind="stable")
    fs, os_ = flat[order], owner[order]
    same = fs[1:] == fs[:-1]
    a, b = os_[:-1][same], os_[1:][same]
    return coo_matrix((np.ones(len(a)), (a, b)), shape=(T, T)).tocsr()


def _fans(tris: np.ndarray, m: int) -> list[tuple[int, list[np.ndarray]]]:
    """Markers whose incident triangles form more than one edge-connected fan (bow-ties)."""
    out = []
    if len(tris) == 0:
        return out
    dual = _dual_graph(tris)
    inc = [[] for _ in range(m)]
    for t, row in enumerate(tris):  # loop over the ~100 marker triangles
        for k in row:
            inc[int(k)].append(t)
    for k in range(m):
        ts = np.asarray(inc[k], dtype=np.int64)
        if len(ts) < 2:
            continue
        sub = dual[ts][:, ts]
        n, lab = connected_components(sub, directed=False)
        if n > 1:
            out.append((k, [ts[lab == i] for i in range(n)]))
    return out


def _orient(tris: np.ndarray, labels) -> np.ndarray:
    """Orient triangles consistently by a walk over the dual graph; refuse a mixed patch.

    A triangle is flipped only as part of a whole patch (all or nothing is decided by the
    caller); here a shared edge that runs the same way in both its triangles is an error.
    """
    _, tri_e, _ = _edge_ids(tris)
    d = np.stack([tris, np.roll(tris, -1, axis=1)], axis=-1).reshape(-1, 2)  # (3T, 2) directed
    flat = tri_e.reshape(-1)
    order = np.argsort(flat, kind="stable")
    same = flat[order][1:] == flat[order][:-1]
    i1, i2 = order[:-1][same], order[1:][same]  # occurrences of each shared edge
    same_dir = d[i1, 0] == d[i2, 0]
    if same_dir.any():
        a, b = d[i1[same_dir][0]]
        t1, t2 = i1[same_dir][0] // 3, i2[same_dir][0] // 3
        raise TriangulationError(
            f"marker triangles are not consistently oriented: edge {labels[a]}–{labels[b]} runs the same way in "
            f"{_tri_name(tris[t1], labels)} and {_tri_name(tris[t2], labels)}; list every triangle's markers "
            "in the same turning sense (counter-clockwise seen from the front)"
        )
    return tris


def _tri_name(tri, labels) -> str:
    return "(" + ", ".join(labels[int(k)] for k in tri) + ")"


def _normals(positions: np.ndarray, tris: np.ndarray) -> np.ndarray:
    c = positions[tris]
    return np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])  # (T, 3), length = 2 * area


# --------------------------------------------------------------------------- validation


def validate_triangulation(triangles, labels, positions=None, *, facing=None) -> np.ndarray:
    """Check a marker triangulation and return it oriented (METHOD.md §5).

    Rules: three distinct known markers per triangle, no triangle twice, every marker edge in at
    most two triangles, one edge-connected patch, no bow-tie marker (its triangles must form one
    fan), consistent orientation. A patch that is consistent but faces away from ``facing``
    (default +Z) is flipped as a whole; a mixed one is refused. With ``positions`` degenerate
    (zero-area) triangles are refused and the global orientation is checked.

    Parameters
    ----------
    triangles : (T, 3) int, marker indices
    labels : sequence of m str, marker labels (for messages)
    positions : (m, 3) float64 mm or None
    facing : (3,) float or None, the direction the face looks (default +Z)

    Returns
    -------
    (T, 3) int32, oriented so that normals point toward ``facing`` (area-weighted majority).

    Raises
    ------
    TriangulationError
        Naming the offending markers.
    """
    labels = tuple(labels)
    m = len(labels)
    tris = index_array(triangles, name="marker triangles", error=TriangulationError)
    if tris.ndim != 2 or tris.shape[1] != 3:
        raise TriangulationError(f"marker triangles must be (T, 3), got shape {tris.shape}")
    if len(tris) == 0:
        raise TriangulationError("a marker triangulation needs at least one triangle, got 0")
    if tris.min() < 0 or tris.max() >= m:
        raise TriangulationError(f"marker triangles must index the {m} markers, got range [{tris.min()}, {tris.max()}]")
    rep = (tris[:, 0] == tris[:, 1]) | (tris[:, 1] == tris[:, 2]) | (tris[:, 0] == tris[:, 2])
    if rep.any():
        raise TriangulationError(f"marker triangle {_tri_name(tris[rep][0], labels)} repeats a marker")
    key = np.sort(tris, axis=1)
    uniq, first, cnt = np.unique(key, axis=0, return_index=True, return_counts=True)
    if (cnt > 1).any():
        raise TriangulationError(f"marker triangle {_tri_name(uniq[cnt > 1][0], labels)} is listed {cnt.max()} times")
    edges, tri_e, counts = _edge_ids(tris)
    if counts.max() > 2:
        j = int(np.argmax(counts > 2))
        a, b = edges[j]
        users = [(_tri_name(tris[t], labels)) for t in np.nonzero((tri_e == j).any(axis=1))[0]]
        raise TriangulationError(
            f"marker edge {labels[a]}–{labels[b]} is shared by {counts[j]} triangles: {', '.join(users)}; at most 2 allowed"
        )
    n_comp, comp = connected_components(_dual_graph(tris), directed=False)
    if n_comp > 1:
        sizes = np.bincount(comp)
        main = int(np.argmax(sizes))
        other = sorted({labels[k] for k in np.unique(tris[comp != main])})
        raise TriangulationError(
            f"marker triangles must form one connected patch, got {n_comp}; markers {other} are not joined "
            f"edge-to-edge to the main patch of {sizes[main]} triangles"
        )
    bow = _fans(tris, m)
    if bow:
        k, fans = bow[0]
        raise TriangulationError(
            f"marker {labels[k]} joins {len(fans)} separate fans of triangles "
            f"({'; '.join(', '.join(_tri_name(tris[t], labels) for t in f) for f in fans)}); "
            "its triangles must share edges around it"
        )
    tris = _orient(tris, labels)
    if positions is not None:
        pos = np.asarray(positions, dtype=np.float64)
        if pos.shape != (m, 3) or not np.isfinite(pos).all():
            raise TriangulationError(f"marker positions must be finite ({m}, 3), got {pos.shape}")
        nrm = _normals(pos, tris)
        area2 = np.linalg.norm(nrm, axis=1)
        scale = max(float(np.ptp(pos, axis=0).max()), 1e-12)
        flat = area2 <= 1e-10 * scale * scale
        if flat.any():
            raise TriangulationError(f"marker triangle {_tri_name(tris[flat][0], labels)} has zero area (its markers are collinear)")
        f = np.array([0.0, 0.0, 1.0]) if facing is None else np.asarray(facing, dtype=np.float64)
        if float((nrm @ f).sum()) < 0:
            tris = tris[:, ::-1]
    return np.ascontiguousarray(tris, dtype=np.int32)


def triangles_from_layout(layout: MarkerLayout, labels, positions=None) -> np.ndarray:
    """(T, 3) int32 marker triangles given by hand in ``layout.triangles``, validated and oriented.

    Parameters
    ----------
    layout : MarkerLayout with ``triangles`` (label triples)
    labels : sequence of m str, the markers' order (the indices refer to it)
    positions : (m, 3) float64 mm or None; with it the patch is turned to face +Z
    """
    labels = tuple(labels)
    if layout.triangles is None:
        raise TriangulationError(f"layout {layout.name!r} gives no triangles; use triangulate_markers for the automatic ones")
    index = {lab: i for i, lab in enumerate(labels)}
    unknown = sorted({lab for t in layout.triangles for lab in t if lab not in index})
    if unknown:
        raise TriangulationError(f"layout triangles name markers {unknown} that are not among the {len(labels)} markers {list(labels)}")
    tris = np.array([[index[lab] for lab in t] for t in layout.triangles], dtype=np.int64).reshape(-1, 3)
    return validate_triangulation(tris, labels, positions)


# --------------------------------------------------------------------------- automatic


def _frame(facing: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right, up, facing unit vectors (right-handed: right x up = facing), up nearest +Y."""
    f = facing / np.linalg.norm(facing)
    up0 = np.array([0.0, 1.0, 0.0]) if abs(f[1]) < 0.9 else np.array([0.0, 0.0, -1.0])
    up = up0 - f * (up0 @ f)
    up /= np.linalg.norm(up)
    right = np.cross(up, f)
    return right, up, f


def _estimate_facing(pos: np.ndarray) -> np.ndarray:
    """Smallest principal axis of the markers, turned toward +Z."""
    c = pos - pos.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    n = vt[-1]
    return -n if n[2] < 0 else n


def _project(pos: np.ndarray, facing: np.ndarray, projection: str) -> tuple[np.ndarray, np.ndarray]:
    """(m, 2) coordinates in which counter-clockwise means 'normal toward facing', and the
    (m, 3) outward direction at each marker (``facing``, or radial from the cylinder's axis)."""
    right, up, f = _frame(facing)
    x, y, z = pos @ right, pos @ up, pos @ f
    if projection == "planar":
        return np.stack([x, y], axis=1), np.broadcast_to(f, pos.shape)
    # cylindrical about the vertical axis: fit a circle to (x, z) (Kasa), centre behind the face
    A = np.stack([x, z, np.ones_like(x)], axis=1)
    sol, *_ = np.linalg.lstsq(A, -(x * x + z * z), rcond=None)
    cx, cz = -sol[0] / 2, -sol[1] / 2
    r2 = cx * cx + cz * cz - sol[2]
    ext = max(float(np.ptp(x)), float(np.ptp(z)), 1e-9)
    if not (r2 > 0 and cz < z.mean() and np.sqrt(r2) < 50 * ext):
        # markers not on a convex arc around a vertical axis: fall back to a far axis
        cx, cz = float(x.mean()), float(z.mean()) - 2 * ext
    theta = np.arctan2(x - cx, z - cz)
    radius = float(np.mean(np.hypot(x - cx, z - cz)))
    outward = np.outer(x - cx, right) + np.outer(z - cz, f)  # (m, 3) radial
    return np.stack([radius * theta, y], axis=1), outward


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(mesh, trimesh.Trimesh) or (hasattr(mesh, "vertices") and hasattr(mesh, "faces")):  # as build_rig
        return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    try:
        v, f = mesh
    except (TypeError, ValueError):
        raise TriangulationError(f"mesh must be a trimesh.Trimesh or a (vertices, faces) pair, got {type(mesh).__name__}") from None
    return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)


def _min_angles(c: np.ndarray) -> np.ndarray:
    """(T,) smallest interior angle in degrees of triangles with corners ``c (T, 3, 3)``."""
    ang = []
    for i in range(3):
        u = c[:, (i + 1) % 3] - c[:, i]
        w = c[:, (i + 2) % 3] - c[:, i]
        nu, nw = np.linalg.norm(u, axis=1), np.linalg.norm(w, axis=1)
        cos = np.einsum("ij,ij->i", u, w) / np.maximum(nu * nw, 1e-300)
        ang.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.min(ang, axis=0)


def _separation_mask(tris: np.ndarray, labels, layout: MarkerLayout | None) -> np.ndarray:
    """(T,) True where a triangle joins two groups the layout keeps apart."""
    bad = np.zeros(len(tris), dtype=bool)
    if layout is None:
        return bad
    index = {lab: i for i, lab in enumerate(labels)}
    m = len(labels)
    for ga, gb in layout.separations:
        ina = np.zeros(m, dtype=bool)
        inb = np.zeros(m, dtype=bool)
        ina[[index[x] for x in layout.groups.get(ga, ()) if x in index]] = True
        inb[[index[x] for x in layout.groups.get(gb, ()) if x in index]] = True
        a, b = ina[tris], inb[tris]  # (T, 3)
        # some corner in A and a different corner in B
        for i in range(3):
            others = np.delete(np.arange(3), i)
            bad |= a[:, i] & b[:, others].any(axis=1)
    return bad


def _clean(tris: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Keep the largest edge-connected patch without bow-ties; (kept mask, dropped mask)."""
    keep = np.ones(len(tris), dtype=bool)
    while keep.any():
        idx = np.nonzero(keep)[0]
        sub = tris[idx]
        n, comp = connected_components(_dual_graph(sub), directed=False)
        sizes = np.bincount(comp)
        main = int(np.argmax(sizes))  # ties: the lowest component label (deterministic)
        changed = n > 1
        keep[idx[comp != main]] = False
        idx = np.nonzero(keep)[0]
        sub = tris[idx]
        for _, fans in _fans(sub, m):
            big = int(np.argmax([len(f) for f in fans]))
            for i, f in enumerate(fans):
                if i != big:
                    keep[idx[f]] = False
                    changed = True
            break  # one marker at a time, then recompute
        if not changed:
            break
    return keep, ~keep


def explain_triangulation(
    positions,
    labels,
    layout: MarkerLayout | None = None,
    *,
    facing=None,
    projection: str = "planar",
    max_edge_factor: float = 2.5,
    min_angle_deg: float = 12.0,
    mesh=None,
    max_gap: float = 0.35,
    max_detour: float = 1.6,
) -> TriangulationReport:
    """The automatic marker triangulation of :func:`triangulate_markers`, with what was dropped."""
    for name, x in (("max_edge_factor", max_edge_factor), ("max_gap", max_gap), ("max_detour", max_detour)):
        check_positive(x, name=name, error=TriangulationError, inf=True)  # inf: the rule off
    check_positive(min_angle_deg, name="min_angle_deg", error=TriangulationError, zero=True)
    labels = tuple(labels)
    pos = np.asarray(positions, dtype=np.float64)
    m = len(labels)
    if pos.shape != (m, 3):
        raise TriangulationError(f"marker positions must be ({m}, 3) for {m} labels, got {pos.shape}")
    if not np.isfinite(pos).all():
        bad = [labels[i] for i in np.nonzero(~np.isfinite(pos).all(axis=1))[0]]
        raise TriangulationError(f"marker rest positions must be finite, got NaN/inf for {bad}")
    if m < 3:
        raise TriangulationError(f"a marker triangulation needs at least 3 markers, got {m}")
    if projection not in ("planar", "cylindrical"):
        raise TriangulationError(f"projection must be 'planar' or 'cylindrical', got {projection!r}")
    if isinstance(facing, str):
        if facing != "auto":
            raise TriangulationError(f"facing must be a 3-vector, None (+Z) or 'auto' (PCA), got {facing!r}")
        f = _estimate_facing(pos)
    else:
        f = np.array([0.0, 0.0, 1.0]) if facing is None else np.asarray(facing, dtype=np.float64)
        if f.shape != (3,) or not np.isfinite(f).all() or np.linalg.norm(f) < 1e-12:
            raise TriangulationError(f"facing must be a finite non-zero 3-vector, got {facing!r}")
    if layout is not None:
        missing = [g for pair in layout.separations for g in pair if g not in layout.groups]
        if missing:
            _log.info("separation groups %s are not in layout %r; they separate nothing", sorted(set(missing)), layout.name)

    uv, outward = _project(pos, f, projection)
    try:
        tris = np.asarray(Delaunay(uv).simplices, dtype=np.int64)
    except QhullError as exc:
        raise TriangulationError(f"markers have no 2-D Delaunay triangulation in the {projection} projection (collinear?): {str(exc).splitlines()[0]}") from None
    # counter-clockwise in (right, up) => normal toward the facing direction
    e1, e2 = uv[tris[:, 1]] - uv[tris[:, 0]], uv[tris[:, 2]] - uv[tris[:, 0]]
    cw = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    tris[cw] = tris[cw][:, ::-1]
    tris = tris[np.lexsort(np.sort(tris, axis=1).T[::-1])]  # deterministic order

    reason = np.full(len(tris), "", dtype=object)
    c = pos[tris]  # (T, 3, 3)
    edge_len = np.linalg.norm(c - np.roll(c, -1, axis=1), axis=2)  # (T, 3)
    # marker spacing: the median 3-D length of the Delaunay edges
    uniq_e = np.unique(_sorted_edges(tris).reshape(-1, 2), axis=0)
    spacing = float(np.median(np.linalg.norm(pos[uniq_e[:, 0]] - pos[uniq_e[:, 1]], axis=1)))
    area2 = np.linalg.norm(_normals(pos, tris), axis=1)
    scale = max(float(np.ptp(pos, axis=0).max()), 1e-12)

    def mark(mask, why):
        sel = mask & (reason == "")
        reason[sel] = why

    mark(area2 <= 1e-10 * scale * scale, "degenerate")
    # faces inward in 3-D (radially, for the cylindrical projection)
    mark(np.einsum("tk,tk->t", _normals(pos, tris), outward[tris].sum(axis=1)) <= 0, "backfacing")
    mark(edge_len.max(axis=1) > max_edge_factor * spacing, "long_edge")
    mark(_min_angles(c) < min_angle_deg, "sliver")
    mark(_separation_mask(tris, labels, layout), "separation")
    if mesh is not None:
        v, fc = _mesh_arrays(mesh)
        mv = nearest_vertices(v, pos)  # (m,)
        # folded over: the triangle faces against the surface under its markers
        vn = vertex_normals(v, fc)[mv]  # (m, 3)
        mark(np.einsum("tk,tk->t", _normals(pos, tris), vn[tris].sum(axis=1)) <= 0, "backfacing")
        live = np.nonzero(reason == "")[0]
        if len(live):
            pts = np.einsum("sk,tkd->tsd", _SAMPLES, c[live]).reshape(-1, 3)  # (t * 7, 3)
            gap = closest_surface_distance(v, fc, pts).reshape(len(live), -1).max(axis=1)
            mark(np.isin(np.arange(len(tris)), live[gap > max_gap * edge_len[live].max(axis=1)]), "surface_gap")
        live = np.nonzero(reason == "")[0]
        if len(live):
            dist = dijkstra(edge_graph(v, fc), directed=False, indices=np.unique(mv))
            row = np.searchsorted(np.unique(mv), mv)
            a, b = tris[live], np.roll(tris[live], -1, axis=1)  # (t, 3)
            geo = dist[row[a], mv[b]]
            straight = np.linalg.norm(v[mv[a]] - v[mv[b]], axis=2)
            detour = ~(geo <= max_detour * np.maximum(straight, 1e-9)) & (mv[a] != mv[b])
            mark(np.isin(np.arange(len(tris)), live[detour.any(axis=1)]), "detour")
    live = np.nonzero(reason == "")[0]
    if len(live) == 0:
        raise TriangulationError(
            f"every Delaunay triangle of the {m} markers broke a rule ({_reason_counts(reason)}); "
            "check the facing direction, max_edge_factor and min_angle_deg"
        )
    keep, dangling = _clean(tris[live], m)
    reason[live[dangling]] = "dangling"
    kept = tris[reason == ""]
    dropped = tuple((tuple(labels[k] for k in tris[i]), str(reason[i])) for i in np.nonzero(reason != "")[0])
    # outward check: the projection makes them face `f`; validate (and flip a backward patch)
    kept = validate_triangulation(kept, labels, pos, facing=f)
    used = np.zeros(m, dtype=bool)
    used[kept.reshape(-1)] = True
    unused = tuple(labels[i] for i in np.nonzero(~used)[0])
    if dropped:
        _log.info("marker triangulation kept %d triangles, dropped %s; unused markers %s", len(kept), _reason_counts(reason), list(unused))
    return TriangulationReport(triangles=kept, dropped=dropped, unused=unused)


def _reason_counts(reason: np.ndarray) -> str:
    names, cnt = np.unique(reason[reason != ""].astype(str), return_counts=True)
    return ", ".join(f"{c} {n}" for n, c in zip(names, cnt)) or "none"


def triangulate_markers(
    positions,
    labels,
    layout: MarkerLayout | None = None,
    *,
    facing=None,
    projection: str = "planar",
    max_edge_factor: float = 2.5,
    min_angle_deg: float = 12.0,
    mesh=None,
    max_gap: float = 0.35,
    max_detour: float = 1.6,
) -> np.ndarray:
    """Automatic marker triangulation (METHOD.md §5): Delaunay in 2-D, then the paper's rules.

    The markers are projected to 2-D (``planar``: onto the plane across ``facing``;
    ``cylindrical``: angle about the head's vertical axis times the mean radius, and height,
    better for sets that wrap round to the cheeks and ears), triangulated by Delaunay, and
    triangles are dropped that face inward in 3-D (against the projection's outward direction
    or, with ``mesh``, against the surface normals under their markers: folded over by a
    planar projection of a wide set), have an edge longer than ``max_edge_factor`` times the median
    Delaunay edge length (3-D), a 3-D interior angle under ``min_angle_deg``, corners in two groups
    the layout separates (lips, eyelids), or, with ``mesh``, a surface farther than
    ``max_gap`` times the longest edge from a point inside the triangle, or an edge whose
    mesh-graph path is over ``max_detour`` times the straight distance (a hole between the
    markers: an open mouth, an eye). The rest is cut to its largest edge-connected patch with no
    bow-tie marker ("dangling" pieces are dropped). :func:`explain_triangulation` says what
    was dropped.

    Parameters
    ----------
    positions : (m, 3) float64, mm, marker rest positions
    labels : sequence of m str
    layout : MarkerLayout or None, for ``groups`` and ``separations``
    facing : (3,) float, None (+Z) or ``"auto"`` (smallest principal axis of the markers,
        turned toward +Z)
    projection : ``"planar"`` or ``"cylindrical"``
    max_edge_factor, min_angle_deg : float, the long-edge and sliver rules
    mesh : trimesh.Trimesh or (vertices (n, 3), faces (f, 3)) or None, the welded mesh in mm
    max_gap, max_detour : float, the hole rules (used only with ``mesh``)

    Returns
    -------
    (T, 3) int32 marker indices, normals toward ``facing``. Deterministic.

    Raises
    ------
    TriangulationError
        On non-finite positions, fewer than 3 markers, or when no triangle survives.
    """
    return explain_triangulation(
        positions,
        labels,
        layout,
        facing=facing,
        projection=projection,
        max_edge_factor=max_edge_factor,
        min_angle_deg=min_angle_deg,
        mesh=mesh,
        max_gap=max_gap,
        max_detour=max_detour,
    ).triangles
