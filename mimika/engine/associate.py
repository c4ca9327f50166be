"""Which marker triangle owns each mesh vertex (METHOD.md §6, paper §3.2).

Three methods:

- ``"geometric"``: the pyramid of triangle T is bounded by its three inward edge planes
  (:attr:`MarkerMesh.edge_plane_normals`); a vertex in exactly one pyramid belongs to it; in
  several, to the nearest of them (exact point-triangle distance); in none, to the nearest
  triangle. Nothing is static.
- ``"graph"``: shortest mesh-graph paths between the marker vertices of every marker edge cut the
  surface into patches (the path vertices removed, connected components of the rest). A patch
  belongs to the triangle whose interior seeds fall in it; patches that no triangle reaches lie
  outside the expressive area and are **static** (owner -1).
- ``"combined"`` (default, the paper's best): the graph method's static set stays static;
  inside, the geometric method assigns, except that where the vertex is in several pyramids the
  graph method's answer is taken.

Everything is vectorised over vertices (chunked n x T tests); the only Python loops are over
marker edges and triangles (about a hundred).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree
from scipy.sparse.csgraph import connected_components, dijkstra

from mimika.engine._checks import frozen_array
from mimika.engine.marker_mesh import MarkerMesh
from mimika.engine.meshgraph import _check_mesh, edge_graph, point_triangle_closest, shortest_paths
from mimika.errors import RigError

__all__ = ["Association", "associate", "METHODS"]

METHODS = ("combined", "geometric", "graph")

#: Penalty on marker-edge paths for leaving the straight marker edge (see
#: :func:`mimika.engine.meshgraph.shortest_paths`).
STRAIGHTNESS = 1.0

#: Graph method: how far (in median marker edges) a vertex in a hole of the marker mesh may be
#: from its nearest triangle and still be owned by it (see :func:`associate`).
HOLE_REACH = 0.5

_CHUNK = 1 << 21  # vertex x triangle x plane tests per chunk (~16 MB of float64)


@dataclass(frozen=True, slots=True, eq=False)
class Association:
    """The owner triangle of every mesh vertex (METHOD.md §6).

    Attributes
    ----------
    owner : (n,) int32
        Marker triangle owning each vertex; -1 for a static vertex (follows the head only).
    method : str
        ``"combined"``, ``"geometric"`` or ``"graph"``.
    n_multi : int
        Geometric/combined: expressive vertices inside several pyramids (combined: decided by
        the graph method). Graph: vertices of a patch that several triangles reach (split by
        the nearest of those triangles).
    n_none : int
        Geometric/combined: expressive vertices in no pyramid, given to the nearest triangle.
        Graph: vertices of patches no triangle reaches but enclosed by interior marker-edge
        paths (given to the nearest triangle rather than made static).
    n_static : int
        Vertices with owner -1 (always 0 for the geometric method).
    n_hole : int
        Graph/combined: vertices in a hole of the marker mesh (lips round the mouth, eyelids),
        owned by the triangle of the nearest marker-edge path along the mesh (also in the
        combined method: pyramids there belong to triangles across the hole).
    path_vertices : (n,) bool or None
        Vertices on the marker-edge paths (graph and combined); None for geometric.
    graph_owner : (n,) int32 or None
        The graph method's owners (graph and combined); None for geometric.
    n_pyramids : (n,) int32 or None
        Number of pyramids containing each vertex (geometric and combined); None for graph.
    """

    owner: np.ndarray
    method: str
    n_multi: int
    n_none: int
    n_static: int
    n_hole: int = 0
    path_vertices: np.ndarray | None = None
    graph_owner: np.ndarray | None = None
    n_pyramids: np.ndarray | None = None

    def __post_init__(self) -> None:
        own = frozen_array(self.owner, name="owner", dtype=np.int32, shape=(None,))
        n = len(own)
        object.__setattr__(self, "owner", own)
        if self.method not in METHODS:
            raise RigError(f"association method must be one of {list(METHODS)}, got {self.method!r}")
        for name, dt in (("path_vertices", np.bool_), ("graph_owner", np.int32), ("n_pyramids", np.int32)):
            val = getattr(self, name)
            if val is not None:
                object.__setattr__(self, name, frozen_array(val, name=name, dtype=dt, shape=(n,)))

    @property
    def static(self) -> np.ndarray:
        """(n,) bool, True where the vertex is static."""
        return self.owner < 0

    @property
    def n_vertices(self) -> int:
        return int(self.owner.shape[0])

    def triangle_counts(self, n_triangles: int) -> np.ndarray:
        """(T,) int64 number of vertices each triangle owns."""
        return np.bincount(self.owner[self.owner >= 0], minlength=n_triangles)


# --------------------------------------------------------------------------- geometric


def _nearest_triangle(points: np.ndarray, corners: np.ndarray, allowed: np.ndarray | None = None) -> np.ndarray:
    """(k,) index of the nearest triangle (exact distance) among ``allowed (k, T)`` (all if None)."""
    k, T = len(points), len(corners)
    out = np.empty(k, dtype=np.int64)
    step = max(1, _CHUNK // (3 * T))
    for s in range(0, k, step):
        p = points[s : s + step]  # (c, 3)
        c = len(p)
        _, d = point_triangle_closest(np.repeat(p, T, axis=0), np.tile(corners, (c, 1, 1)))
        d = d.reshape(c, T)
        if allowed is not None:
            d = np.where(allowed[s : s + step], d, np.inf)
        out[s : s + step] = np.argmin(d, axis=1)  # ties: the lowest triangle index
    return out


def _pyramid_tests(vertices: np.ndarray, mm: MarkerMesh, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geometric method: (owner (n,), pyramid count (n,), multi mask) for all vertices."""
    n, T = len(vertices), mm.n_triangles
    pn = mm.edge_plane_normals  # (T, 3, 3) inward unit normals
    off = np.einsum("tjk,tjk->tj", pn, mm.corners)  # (T, 3) plane offsets n . P_j
    count = np.zeros(n, dtype=np.int32)
    first = np.full(n, -1, dtype=np.int64)
    step = max(1, _CHUNK // (3 * T))
    multi_rows, multi_inside = [], []
    for s in range(0, n, step):
        v = vertices[s : s + step]  # (c, 3)
        d = np.einsum("ck,tjk->ctj", v, pn) - off[None]  # (c, T, 3) signed distances
        inside = (d >= -tol).all(axis=2)  # (c, T)
        cnt = inside.sum(axis=1)
        count[s : s + step] = cnt
        first[s : s + step] = np.where(cnt > 0, np.argmax(inside, axis=1), -1)
        mr = np.nonzero(cnt > 1)[0]
        multi_rows.append(mr + s)
        multi_inside.append(inside[mr])
    owner = first.copy()
    rows = np.concatenate(multi_rows)
    if len(rows):
        owner[rows] = _nearest_triangle(vertices[rows], mm.corners, np.concatenate(multi_inside))
    none = np.nonzero(count == 0)[0]
    if len(none):
        owner[none] = _nearest_triangle(vertices[none], mm.corners)
    return owner, count, count > 1


# --------------------------------------------------------------------------- graph


def _outer_border(mm: MarkerMesh) -> np.ndarray:
    """(E,) bool, True on the marker edges of the outer border loop (the longest loop).

    The marker mesh's border edges form loops (vertex-disjoint: bow-ties are refused). The
    longest is the outer border of the expressive area; the others go round holes in the
    marker mesh (an open mouth, an eye) whose inside is still face.
    """
    et = mm.edge_triangles
    border = (et < 0).any(axis=1)
    out = np.zeros(len(border), dtype=bool)
    if not border.any():
        return out
    be = mm.edges[border]  # (b, 2)
    m = len(mm.positions)
    adj = sp.csr_matrix((np.ones(len(be)), (be[:, 0], be[:, 1])), shape=(m, m))
    _, loop = connected_components(adj, directed=False)
    length = np.linalg.norm(mm.positions[be[:, 0]] - mm.positions[be[:, 1]], axis=1)
    per = np.bincount(loop[be[:, 0]], weights=length, minlength=m)
    outer = int(np.argmax(per))
    out[np.nonzero(border)[0][loop[be[:, 0]] == outer]] = True
    return out


def _middle(steps: np.ndarray) -> np.ndarray:
    """The middle half of a path's steps (at least one): near its ends, at the markers, the
    faces beside a path can reach round the neighbouring paths."""
    k = len(steps)
    if k <= 2:
        return steps
    lo, hi = k // 4, max(k // 4 + 1, (3 * k + 3) // 4)
    return steps[lo:hi]


def _path_sides(faces: np.ndarray, paths: list[np.ndarray], n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Vertices beside each path's middle half: apexes of the faces left and right of its steps.

    A face (a, b, c) holds the directed edges (a, b), (b, c), (c, a) with apexes c, a, b; the
    face on the left of the path step u -> w holds (u, w), the one on the right holds (w, u).
    """
    f = np.asarray(faces, dtype=np.int64)
    de = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # (3f, 2) directed edges
    apex = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])  # (3f,)
    key = de[:, 0] * n + de[:, 1]
    order = np.argsort(key, kind="stable")
    key, apex = key[order], apex[order]
    steps = [_middle(np.stack([p[:-1], p[1:]], axis=1)) for p in paths]
    pid = np.repeat(np.arange(len(paths)), [len(s) for s in steps])
    st = np.concatenate(steps) if steps else np.zeros((0, 2), dtype=np.int64)

    def look(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        i = np.searchsorted(key, q)
        i = np.minimum(i, len(key) - 1)
        hit = key[i] == q
        return apex[i], hit

    la, lh = look(st[:, 0] * n + st[:, 1])
    ra, rh = look(st[:, 1] * n + st[:, 0])
    left = [la[(pid == k) & lh] for k in range(len(paths))]
    right = [ra[(pid == k) & rh] for k in range(len(paths))]
    return left, right


def _mesh_orientation(vertices, faces, mm: MarkerMesh, mverts: np.ndarray) -> float:
    """+1 when the mesh's faces turn the same way as the (outward) marker triangles, else -1.

    Compares, at each marker vertex, the summed normals of the mesh faces around it with the
    normals of the marker triangles at that marker.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # (f, 3) area-weighted
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    tn = np.zeros((len(mm.positions), 3))
    for k in range(3):
        np.add.at(tn, mm.triangles[:, k], mm.normals)
    return 1.0 if float(np.einsum("ij,ij->", vn[mverts], tn)) >= 0 else -1.0


def _graph_method(vertices, faces, mm: MarkerMesh, mverts: np.ndarray, tol: float, labels=None):
    """Graph method: (owner (n,) with -1 static, path mask (n,), n_multi, hole mask (n,))."""
    n, T = len(vertices), mm.n_triangles
    G = edge_graph(vertices, faces)
    edges = mm.edges  # (E, 2) marker indices
    paths, lengths = shortest_paths(G, mverts[edges], vertices=vertices, straightness=STRAIGHTNESS)
    bad = ~np.isfinite(lengths)
    if bad.any():
        a, b = edges[bad][0]
        name = (lambda k: repr(labels[k])) if labels is not None else str
        raise RigError(
            f"markers {name(a)} and {name(b)} (mesh vertices {mverts[a]} and {mverts[b]}) are joined by a marker edge but "
            f"lie on different connected pieces of the mesh ({int(bad.sum())} such edges; an eye, a separate shell or an "
            "unwelded seam): preprocess the mesh (--preprocess, or preprocess = true in a job: keeps its largest piece) "
            "or move the markers"
        )
    E = len(edges)
    et = mm.edge_triangles  # (E, 2), -1 on a border side
    border_edge = _outer_border(mm)
    plen = np.array([len(p) for p in paths])
    pv = np.concatenate(paths)  # (P,) path vertices, with repeats
    pe = np.repeat(np.arange(E), plen)  # (P,) marker edge of each
    on_path = np.zeros(n, dtype=bool)
    on_path[pv] = True
    on_border = np.zeros(n, dtype=bool)
    on_border[pv[border_edge[pe]]] = True

    # cut: drop every edge touching a path vertex, then components of the rest
    keep = sp.diags((~on_path).astype(np.float64))
    cut = (keep @ G @ keep).tocsr()
    cut.eliminate_zeros()
    _, comp = connected_components(cut, directed=False)
    comp = np.where(on_path, -1, comp)
    n_comp = int(comp.max()) + 1 if (comp >= 0).any() else 0

    # seeds: the off-path vertices beside each edge path on the triangle's side. Marker
    # triangles are oriented outward (A, B, C counter-clockwise seen from outside), so walking
    # an edge path from corner j to corner j+1, the triangle lies on the path's left on an
    # outward-oriented mesh (on its right on an inward one: ``sign``). Paths run from
    # ``edges[e, 0]`` to ``edges[e, 1]``; a triangle whose edge runs the other way takes the
    # other side. Topology decides, not distances, so a strongly curved neighbourhood (the
    # nose bridge falling into an eye socket) cannot hand the outside to a border triangle.
    left, right = _path_sides(faces, paths, n)
    sign = _mesh_orientation(vertices, faces, mm, mverts)
    seed_v, seed_t = [], []
    for t in range(T):  # loop over marker triangles and their three edges (~200)
        for j in range(3):
            e = mm.tri_edges[t, j]
            forward = mm.triangles[t, j] == edges[e, 0]
            side = left[e] if forward == (sign > 0) else right[e]
            side = side[~on_path[side]]
            seed_v.append(side)
            seed_t.append(np.full(len(side), t))
    sv, st = np.concatenate(seed_v).astype(np.int64), np.concatenate(seed_t).astype(np.int64)
    inside = (mm.signed_plane_distances(vertices[sv], st) >= -tol).all(axis=1)  # in t's pyramid
    sv, st = sv[inside], st[inside]
    claim = sp.csr_matrix((np.ones(len(sv)), (comp[sv], st)), shape=(max(n_comp, 1), T))
    claim.data[:] = 1.0
    claim.sum_duplicates()
    claim.data[:] = 1.0
    n_claims = np.asarray(claim.sum(axis=1)).ravel().astype(np.int64)  # (n_comp,)
    # the exterior: a patch holding a vertex farther from every marker than 1.5x the longest
    # marker edge cannot lie inside any marker triangle (every point of a triangle is within
    # its longest edge of a corner); a seed that leaked into it (a marker on an overhang, a
    # sliver triangle) must not drag the back of the head along
    e_all = np.linalg.norm(mm.positions[edges[:, 0]] - mm.positions[edges[:, 1]], axis=1)
    far = cKDTree(mm.positions).query(vertices)[0] > 1.5 * float(e_all.max())
    exterior = np.unique(comp[far & (comp >= 0)])
    n_claims[exterior] = 0
    claim = sp.diags(np.where(np.isin(np.arange(max(n_comp, 1)), exterior), 0.0, 1.0)) @ claim
    claim.eliminate_zeros()

    owner = np.full(n, -1, dtype=np.int64)
    free = comp >= 0
    vc = np.where(free, comp, 0)
    single = free & (n_claims[vc] == 1)
    owner[single] = np.asarray(claim.argmax(axis=1)).ravel()[vc[single]]
    multi = np.nonzero(free & (n_claims[vc] > 1))[0]
    if len(multi):
        allowed = claim[vc[multi]].toarray() > 0  # (k, T)
        owner[multi] = _nearest_triangle(vertices[multi], mm.corners, allowed)
    # path vertices: the nearest of the triangles their marker edges bound
    cand_v = np.concatenate([pv, pv])
    cand_t = np.concatenate([et[pe, 0], et[pe, 1]])
    have = cand_t >= 0
    cand_v, cand_t = cand_v[have], cand_t[have]
    _, d = point_triangle_closest(vertices[cand_v], mm.corners[cand_t])
    order = np.lexsort((cand_t, d, cand_v))  # by vertex, then distance, then triangle index
    cv = cand_v[order]
    firsts = np.ones(len(cv), dtype=bool)
    firsts[1:] = cv[1:] != cv[:-1]
    owner[cv[firsts]] = cand_t[order][firsts]
    # unclaimed patches not walled off by the outer border's paths lie in a hole of the marker
    # mesh (the lips round an open mouth, the eyelids round an eye): each vertex there takes
    # the owner of the path vertex nearest along the mesh (so the lower lip goes with the lower
    # lip's paths, round the mouth corner from the upper), when that is within HOLE_REACH
    # median marker edges; farther (the inner mouth, an eye socket) it is static
    touch_path = np.asarray(G[:, on_path].sum(axis=1)).ravel() > 0
    touch_border = np.asarray(G[:, on_border].sum(axis=1)).ravel() > 0
    tp = np.bincount(vc[free & touch_path], minlength=max(n_comp, 1)) > 0  # n_comp 0: every vertex on a path
    tb = np.bincount(vc[free & touch_border], minlength=max(n_comp, 1)) > 0
    enclosed = np.nonzero(free & (n_claims[vc] == 0) & tp[vc] & ~tb[vc])[0]
    if len(enclosed):
        sub = np.union1d(enclosed, np.nonzero(on_path)[0])  # sorted
        src = np.searchsorted(sub, np.nonzero(on_path)[0])
        dist, _, nearest = dijkstra(G[sub][:, sub], directed=False, indices=src, min_only=True, return_predecessors=True)
        e_len = np.linalg.norm(mm.positions[mm.edges[:, 0]] - mm.positions[mm.edges[:, 1]], axis=1)
        at = np.searchsorted(sub, enclosed)
        close = dist[at] <= HOLE_REACH * float(np.median(e_len))
        owner[enclosed[close]] = owner[sub[nearest[at[close]]]]
        enclosed = enclosed[close]
    hole = np.zeros(n, dtype=bool)
    hole[enclosed] = True
    return owner, on_path, len(multi), hole


# --------------------------------------------------------------------------- public


def associate(vertices, faces, marker_mesh: MarkerMesh, marker_vertices, *, method: str = "combined", labels=None) -> Association:
    """Assign every mesh vertex to a marker triangle or make it static (METHOD.md §6).

    Parameters
    ----------
    vertices : (n, 3) float64, mm, the welded mesh's vertices
    faces : (f, 3) int, its triangles
    marker_mesh : MarkerMesh, marker rest positions (m, 3) and triangles (T, 3)
    marker_vertices : (m,) int, the mesh vertex nearest each marker (the graph method's path
        ends)
    method : ``"combined"`` (default), ``"geometric"`` or ``"graph"``
    labels : sequence of str, length m, optional
        Marker names, for error messages (default: marker indices).

    Returns
    -------
    Association
        ``owner (n,) int32`` (-1 static) and the counts described there.

    Raises
    ------
    RigError
        On bad shapes, an unknown method, or a marker edge whose ends are on different
        connected pieces of the mesh.
    """
    if method not in METHODS:
        raise RigError(f"association method must be one of {list(METHODS)}, got {method!r}")
    v, f = _check_mesh(vertices, faces)
    n = len(v)
    m = len(marker_mesh.positions)
    mv = np.asarray(marker_vertices)
    if mv.shape != (m,) or mv.dtype.kind not in "iu":
        raise RigError(f"marker_vertices must be ({m},) integer vertex indices, got {mv.shape} {mv.dtype}")
    if n == 0 or mv.min() < 0 or mv.max() >= n:
        raise RigError(f"marker_vertices must index the {n} mesh vertices, got range [{mv.min()}, {mv.max()}]")
    mv = mv.astype(np.int64)
    scale = max(float(np.ptp(marker_mesh.positions, axis=0).max()), 1.0)
    tol = 1e-9 * scale

    geo = cnt = gown = path = None
    hole = np.zeros(n, dtype=bool)
    if method in ("geometric", "combined"):
        geo, cnt, _ = _pyramid_tests(v, marker_mesh, tol)
    if method in ("graph", "combined"):
        gown, path, g_multi, hole = _graph_method(v, f, marker_mesh, mv, tol, labels)
    if method == "geometric":
        owner = geo
        n_multi, n_none = int((cnt > 1).sum()), int((cnt == 0).sum())
    elif method == "graph":
        owner = gown
        n_multi, n_none = g_multi, 0
    else:
        static = gown < 0
        inner = ~static & ~hole  # inside the graph's cut, in a triangle's patch
        owner = np.where(inner & (cnt == 1), geo, gown)  # one pyramid: geometric; else the graph
        owner = np.where(inner & (cnt == 0), geo, owner)  # no pyramid: the nearest triangle
        n_multi = int((inner & (cnt > 1)).sum())
        n_none = int((inner & (cnt == 0)).sum())
    return Association(
        owner=owner,
        method=method,
        n_multi=n_multi,
        n_none=n_none,
        n_static=int((owner < 0).sum()),
        n_hole=int(hole.sum()),
        path_vertices=path,
        graph_owner=gown,
        n_pyramids=cnt,
    )
