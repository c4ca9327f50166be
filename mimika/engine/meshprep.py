"""Mesh preprocessing before rigging (METHOD.md §2, paper §2.2).

:func:`preprocess_mesh` turns a scan into one clean, manifold surface:

1. keep the connected component with the most vertices;
2. remove non-manifold edges (every face on an edge shared by more than two faces) and
   non-manifold vertices (every face at a vertex whose one-ring is not a single fan), then
   re-take the largest component;
3. trim ``border_rings`` rings of boundary vertices (the noisy border of a scan);
4. fill the holes whose perimeter is at most ``max_hole_perimeter`` so that curvature is kept
   (after Zhao et al. 2007 / Liepa 2003: a refined triangulation at the rim's edge length,
   here a Delaunay disk, then bi-Laplacian fairing with the rim and the ring around it fixed);
5. report what was removed and filled, with a vertex map back to the input mesh.

:func:`mesh_summary` gives the numbers ``mimika info`` prints for a mesh.
All topology work is vectorised (sorted edge keys, :mod:`scipy.sparse.csgraph`); the only
Python loops run over holes, over non-manifold passes and over border rings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve
from scipy.spatial import Delaunay

from mimika.engine._checks import is_number, is_whole
from mimika.engine.meshgraph import vertex_components
from mimika.errors import MeshFormatError

__all__ = [
    "DEFAULT_MAX_HOLE_PERIMETER",
    "Hole",
    "PreprocessReport",
    "preprocess_mesh",
    "mesh_summary",
    "boundary_loops",
]

#: Holes whose perimeter is at most this (mm) are filled by default: scan pin holes and
#: small gaps. Eyes, mouth and the outer border of a face scan are far longer.
DEFAULT_MAX_HOLE_PERIMETER = 40.0


@dataclass(frozen=True, slots=True)
class Hole:
    """One boundary loop: its size and, when filled, what the fill added.

    Attributes
    ----------
    boundary_vertices : int
        Vertices on the loop.
    perimeter : float
        Sum of the loop's edge lengths, mm.
    new_vertices, new_faces : int
        Vertices and triangles the fill created (0 for a loop left open).
    """

    boundary_vertices: int
    perimeter: float
    new_vertices: int = 0
    new_faces: int = 0


@dataclass(frozen=True, eq=False)
class PreprocessReport:
    """What :func:`preprocess_mesh` removed and filled (METHOD.md §2, step 5).

    Attributes
    ----------
    input_vertices, input_faces, output_vertices, output_faces : int
        Sizes before and after.
    degenerate_faces_removed, duplicate_faces_removed : int
        Faces with a repeated vertex; second copies of a face.
    components_dropped : int
        Connected components left out (all passes together).
    component_vertices_dropped : int
        Vertices in those components, plus vertices no face used.
    non_manifold_edges, non_manifold_edge_faces_removed : int
        Edges shared by more than two faces, and the faces on them that were removed.
    non_manifold_vertices, non_manifold_vertex_faces_removed : int
        Vertices whose one-ring is not a single fan, and the faces at them that were removed.
    border_vertices_trimmed : int
        Boundary vertices removed by the ``border_rings`` trims.
    holes_filled, holes_open : tuple of Hole
        Boundary loops filled, and those left open (perimeter above the limit, or not a simple
        loop), after trimming.
    vertex_map : (n_out,) int64, read-only
        For each output vertex, the input vertex it is; -1 for a vertex created by hole filling.
    face_map : (f_out,) int64, read-only
        For each output face, the input face it is; -1 for a face created by hole filling.
    """

    input_vertices: int
    input_faces: int
    output_vertices: int
    output_faces: int
    degenerate_faces_removed: int
    duplicate_faces_removed: int
    components_dropped: int
    component_vertices_dropped: int
    non_manifold_edges: int
    non_manifold_edge_faces_removed: int
    non_manifold_vertices: int
    non_manifold_vertex_faces_removed: int
    border_vertices_trimmed: int
    holes_filled: tuple[Hole, ...]
    holes_open: tuple[Hole, ...]
    vertex_map: np.ndarray
    face_map: np.ndarray

    @property
    def changed(self) -> bool:
        """True when the output differs from the input in any vertex or face."""
        n, f = self.input_vertices, self.input_faces
        return not (
            self.output_vertices == n
            and self.output_faces == f
            and np.array_equal(self.vertex_map, np.arange(n))
            and np.array_equal(self.face_map, np.arange(f))
        )


# ----------------------------------------------------------------------------- topology
def _edge_keys(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Directed half-edges ``(3f, 2)`` in corner order and their undirected int64 keys ``(3f,)``.

    Half-edge ``3 i + j`` runs from corner ``j`` to corner ``j + 1`` of face ``i``.
    """
    he = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    lo, hi = np.minimum(he[:, 0], he[:, 1]), np.maximum(he[:, 0], he[:, 1])
    return he, lo * np.int64(max(n, 1)) + hi


def _edge_counts(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Half-edges, the index of each one's undirected edge, and faces per undirected edge."""
    he, key = _edge_keys(faces, n)
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    return he, inv, counts


def _non_manifold_vertices(n: int, faces: np.ndarray) -> np.ndarray:
    """Mask ``(n,)`` of vertices whose faces form more than one fan (edges must be manifold).

    Corners are nodes; the two corners at each end of an edge shared by two faces are joined.
    A vertex is a single fan exactly when all its corners fall in one connected component.
    """
    f = len(faces)
    he, inv, counts = _edge_counts(faces, n)
    order = np.argsort(inv, kind="stable")
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    two = starts[counts == 2]
    h1, h2 = order[two], order[two + 1]  # the two half-edges of each interior edge
    start = lambda h: h  # noqa: E731  corner at a half-edge's start is 3 i + j = h
    end = lambda h: 3 * (h // 3) + (h % 3 + 1) % 3  # noqa: E731
    same = he[h2, 0] == he[h1, 0]  # inconsistent orientation: both run a -> b
    a2 = np.where(same, start(h2), end(h2))
    b2 = np.where(same, end(h2), start(h2))
    rows = np.concatenate((start(h1), end(h1)))
    cols = np.concatenate((a2, b2))
    adj = sp.coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(3 * f, 3 * f))
    _, label = connected_components(adj, directed=False)
    corner_vertex = faces.reshape(-1)
    pairs = np.unique(corner_vertex * np.int64(3 * f) + label)
    fans = np.bincount(pairs // np.int64(3 * f), minlength=n)
    return fans > 1


class _Work:
    """The mesh being cleaned, with maps back to the input (internal, mutable by design)."""

    def __init__(self, vertices, faces, uv, uv_faces):
        self.v = vertices
        self.f = faces
        self.vmap = np.arange(len(vertices), dtype=np.int64)
        self.fmap = np.arange(len(faces), dtype=np.int64)
        self.uv = uv
        self.uvf = uv_faces

    def keep_faces(self, mask: np.ndarray) -> int:
        """Keep the faces in ``mask`` and the vertices they use; return vertices dropped."""
        n = len(self.v)
        self.f, self.fmap = self.f[mask], self.fmap[mask]
        if self.uvf is not None:
            self.uvf = self.uvf[mask]
        used = np.zeros(n, bool)
        used[self.f.reshape(-1)] = True
        old = np.flatnonzero(used)
        new_index = np.full(n, -1, np.int64)
        new_index[old] = np.arange(len(old))
        self.v, self.vmap, self.f = self.v[old], self.vmap[old], new_index[self.f]
        return n - len(old)

    def largest_component(self) -> tuple[int, int]:
        """Keep the component with the most vertices: ``(components dropped, vertices dropped)``."""
        n = len(self.v)
        if not len(self.f):
            return 0, self.keep_faces(np.zeros(0, bool))
        _, label = vertex_components(n, self.f)
        used = np.zeros(n, bool)
        used[self.f.reshape(-1)] = True
        sizes = np.bincount(label[used])
        dropped = int(np.count_nonzero(sizes)) - 1
        return dropped, self.keep_faces(label[self.f[:, 0]] == np.argmax(sizes))

    def boundary_vertices(self) -> np.ndarray:
        he, inv, counts = _edge_counts(self.f, len(self.v))
        return np.unique(he[counts[inv] == 1].reshape(-1))


# ----------------------------------------------------------------------------- boundary loops
def boundary_loops(faces, n: int | None = None) -> tuple[list[np.ndarray], np.ndarray]:
    """Ordered boundary loops of a triangle mesh.

    Parameters
    ----------
    faces : (f, 3) int
        Triangles.
    n : int, optional
        Vertex count (default ``faces.max() + 1``).

    Returns
    -------
    loops : list of (L,) int64
        Each simple loop's vertices in the direction of its faces' half-edges (so ``loop[i] ->
        loop[i + 1]`` is an edge of an existing face).
    bad : (b,) int64
        Boundary vertices on no simple loop (two boundary loops meet there, or orientation
        is inconsistent); they are left out of ``loops``.

    Ordering is list ranking by pointer jumping, vectorised over all loops at once.
    """
    faces = np.asarray(faces, dtype=np.int64)
    n = int(faces.max()) + 1 if n is None else n
    he, inv, counts = _edge_counts(faces, n)
    bhe = he[counts[inv] == 1]  # (b, 2) boundary half-edges a -> b
    if not len(bhe):
        return [], np.zeros(0, np.int64)
    out_deg = np.bincount(bhe[:, 0], minlength=n)
    in_deg = np.bincount(bhe[:, 1], minlength=n)
    adj = sp.coo_matrix((np.ones(len(bhe), np.int8), (bhe[:, 0], bhe[:, 1])), shape=(n, n))
    _, comp = connected_components(adj, directed=False)
    bverts = np.unique(bhe)
    ok_v = (out_deg[bverts] == 1) & (in_deg[bverts] == 1)
    bad_comp = np.unique(comp[bverts[~ok_v]])
    good = bverts[~np.isin(comp[bverts], bad_comp)]
    bad = bverts[np.isin(comp[bverts], bad_comp)]
    if not len(good):
        return [], bad
    nxt = np.full(n, -1, np.int64)
    sel = np.isin(bhe[:, 0], good)
    nxt[bhe[sel, 0]] = bhe[sel, 1]
    # Local indexing over the good boundary vertices.
    local = np.full(n, -1, np.int64)
    local[good] = np.arange(len(good))
    succ = local[nxt[good]]
    c = comp[good]
    start = np.full(comp.max() + 1, np.iinfo(np.int64).max)
    np.minimum.at(start, c, good)  # the smallest vertex of each loop starts it
    is_end = nxt[good] == start[c]  # the vertex before the start ends the list
    succ[is_end] = np.flatnonzero(is_end)
    rank = (~is_end).astype(np.int64)
    for _ in range(int(np.ceil(np.log2(max(len(good), 2)))) + 1):
        rank = rank + rank[succ]  # the end points at itself with rank 0
        succ = succ[succ]
    order = np.lexsort((-rank, c))  # by loop, then by distance from the start
    sizes = np.bincount(c)[np.unique(c)]
    loops = np.split(good[order], np.cumsum(sizes)[:-1])
    return loops, bad


# ----------------------------------------------------------------------------- hole filling
#: Interior spacing of a hole patch relative to the rim's mean edge length (denser than the
#: rim: a jagged rim is longer than the hole is round).
PATCH_SPACING = 0.75


def _disk_patch(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a hole's rim ``p (L, 3)`` as a refined disk: ``(interior (k, 2), tris (t, 3))``.

    The rim is laid on a circle by arc length; interior points on a hexagonal grid fill the
    disk at ``PATCH_SPACING`` times the rim's mean edge length (fewer where the hole's Newell area is smaller than
    the circle's, e.g. a slit). The Delaunay triangulation of rim and interior points has
    every rim edge (they are the convex hull), so it fits the hole; its connectivity is the
    patch, and fairing gives the 3D positions. Triangles index ``[rim, interior]`` and run
    counter-clockwise in rim order.
    """
    seg = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)  # (L,) edge i -> i + 1
    perimeter = seg.sum()
    h = PATCH_SPACING * perimeter / len(p)
    r = perimeter / (2.0 * np.pi)
    theta = 2.0 * np.pi * np.concatenate(([0.0], np.cumsum(seg)[:-1])) / perimeter
    rim = r * np.stack((np.cos(theta), np.sin(theta)), axis=1)  # (L, 2)
    area = 0.5 * np.linalg.norm(np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0))
    n_want = area / (np.sqrt(3.0) / 2.0 * h * h)
    s = h if n_want <= 0 else max(h, np.sqrt(np.pi * r * r / (n_want * np.sqrt(3.0) / 2.0)))
    k = int(np.ceil(r / s)) + 1
    i, j = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1), indexing="ij")
    grid = s * np.stack((i + 0.5 * (j % 2), j * np.sqrt(3.0) / 2.0), axis=-1).reshape(-1, 2)
    inner = grid[np.linalg.norm(grid, axis=1) < r - 0.6 * s]
    q = np.concatenate((rim, inner))
    tris = Delaunay(q).simplices.astype(np.int64)
    e1, e2 = q[tris[:, 1]] - q[tris[:, 0]], q[tris[:, 2]] - q[tris[:, 0]]
    cw = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    tris[cw] = tris[cw][:, ::-1]
    return inner, tris


def _umbrella(n: int, faces: np.ndarray) -> sp.csr_matrix:
    """Uniform (umbrella) Laplacian ``I - D^-1 A`` of the mesh's edge graph, ``(n, n)`` CSR."""
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64)
    deg = np.asarray(adj.sum(axis=1)).ravel()
    inv_deg = np.divide(1.0, deg, out=np.zeros(n), where=deg > 0)
    return (sp.identity(n, format="csr") - sp.diags(inv_deg) @ adj).tocsr()


def _fill_holes(w: _Work, max_perimeter: float) -> tuple[list[Hole], list[Hole]]:
    """Fill every simple boundary loop with perimeter <= ``max_perimeter`` (in place on ``w``)."""
    loops, bad = boundary_loops(w.f, len(w.v))
    filled, left = [], []
    if len(bad):
        left.append(Hole(int(len(bad)), float("nan")))
    new_pts, new_tris = [], []
    n0 = len(w.v)
    next_id = n0
    for loop in loops:
        p = w.v[loop]
        edge_len = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
        perimeter = float(edge_len.sum())
        if perimeter > max_perimeter or len(loop) < 3:
            left.append(Hole(len(loop), perimeter))
            continue
        poly = loop[::-1]  # patch faces run against the existing boundary half-edges
        inner, tris = _disk_patch(w.v[poly])
        k_new = len(inner)
        ids = np.concatenate((poly, next_id + np.arange(k_new)))
        next_id += k_new
        new_pts.append(np.broadcast_to(w.v[poly].mean(axis=0), (k_new, 3)))  # faired below
        new_tris.append(ids[tris])
        filled.append(Hole(len(loop), perimeter, k_new, len(tris)))
    if not new_tris:
        return filled, left
    add_v = np.concatenate(new_pts) if new_pts else np.zeros((0, 3))
    add_f = np.concatenate(new_tris)
    v = np.concatenate((w.v, add_v))
    f = np.concatenate((w.f, add_f))
    unknown = np.arange(n0, len(v))
    if len(unknown):
        # Bi-Laplacian fairing (Zhao et al. 2007, Liepa 2003): L^2 x = 0 at the new vertices,
        # the rim and the ring around it fixed, so the patch meets the surface with its slope.
        lap = _umbrella(len(v), f)
        bi = (lap @ lap).tocsr()  # (n + u, n + u), rows reach two rings
        rhs = -(bi[unknown][:, :n0] @ v[:n0])  # (u, 3)
        v[unknown] = np.asarray(spsolve(bi[unknown][:, unknown].tocsc(), rhs)).reshape(-1, 3)
    if w.uvf is not None:
        # UVs: every rim vertex takes the UV of one of its corners; new vertices get the
        # harmonic interpolation of those over the patch (L x = 0 with the rim fixed).
        vertex_uv = np.zeros(n0, np.int64)
        vertex_uv[w.f.reshape(-1)] = w.uvf.reshape(-1)
        uv = np.asarray(w.uv, dtype=np.float64)
        new_uv = np.zeros((len(unknown), 2))
        if len(unknown):
            lap = _umbrella(len(v), add_f)
            rim = np.unique(add_f[add_f < n0])
            rhs = -(lap[unknown][:, rim] @ uv[vertex_uv[rim]])
            new_uv = np.asarray(spsolve(lap[unknown][:, unknown].tocsc(), rhs)).reshape(-1, 2)
        uv_index = np.concatenate((vertex_uv, len(uv) + np.arange(len(unknown))))
        w.uv = np.concatenate((uv, new_uv)).astype(np.float32)
        w.uvf = np.concatenate((w.uvf, uv_index[add_f].astype(w.uvf.dtype)))
    w.v, w.f = v, f
    w.vmap = np.concatenate((w.vmap, np.full(len(unknown), -1, np.int64)))
    w.fmap = np.concatenate((w.fmap, np.full(len(add_f), -1, np.int64)))
    return filled, left


# ----------------------------------------------------------------------------- public
def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    v = np.array(mesh.vertices, dtype=np.float64)
    f = np.array(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if not len(f):
        raise MeshFormatError(f"expected a mesh with faces, got {len(v)} vertices and no faces")
    if not np.isfinite(v).all():
        raise MeshFormatError(f"expected finite vertices, got {int((~np.isfinite(v)).any(axis=1).sum())} non-finite rows")
    return v, f


def preprocess_mesh(
    mesh: trimesh.Trimesh,
    *,
    border_rings: int = 1,
    max_hole_perimeter: float = DEFAULT_MAX_HOLE_PERIMETER,
    keep_largest: bool = True,
    max_passes: int = 8,
) -> tuple[trimesh.Trimesh, PreprocessReport]:
    """Clean a scan for rigging (METHOD.md §2, paper §2.2).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Vertices ``(n, 3)`` float, mm; faces ``(f, 3)``. Not modified. ``metadata["mimika_uv"]``
        (face-varying UVs, see ``docs/meshes.md``) is carried through.
    border_rings : int
        Rings of boundary vertices to trim (default 1; 0 turns trimming off). Trimming acts on
        every boundary loop, holes included, before holes are filled.
    max_hole_perimeter : float
        Fill boundary loops whose perimeter is at most this, mm (0 turns filling off).
    keep_largest : bool
        Keep only the component with the most vertices (steps 1 and 2).
    max_passes : int
        Passes of non-manifold removal at most (removing faces can expose new bow-ties).

    Returns
    -------
    cleaned : trimesh.Trimesh
        A new mesh; its metadata is a shallow copy of the input's with ``mimika_uv`` updated,
        ``mimika_vertex_map`` composed with the report's map (-1 for new vertices) and
        ``mimika_preprocess`` set to the report.
    report : PreprocessReport
        Counts of what was removed and filled, and ``vertex_map (n_out,)`` to the input.

    Raises
    ------
    MeshFormatError
        No faces, non-finite vertices, negative ``border_rings``, or nothing left.
    """
    if not is_whole(border_rings, 0):
        raise MeshFormatError(f"border_rings must be an integer >= 0, got {border_rings!r}")
    if not is_whole(max_passes, 1):
        raise MeshFormatError(f"max_passes must be an integer >= 1, got {max_passes!r}")
    if not is_number(max_hole_perimeter) or not max_hole_perimeter >= 0:
        raise MeshFormatError(f"max_hole_perimeter must be >= 0 mm, got {max_hole_perimeter!r}")
    v, f = _mesh_arrays(mesh)
    meta = dict(mesh.metadata)
    uvd = meta.get("mimika_uv")
    uv = uvf = None
    if uvd is not None:
        uv, uvf = np.asarray(uvd["uv"]), np.asarray(uvd["uv_faces"])
    w = _Work(v, f, uv, uvf)
    count = dict.fromkeys(
        ("degenerate", "duplicate", "components", "comp_vertices", "nm_edges", "nm_edge_faces", "nm_vertices", "nm_vertex_faces", "trimmed"), 0
    )
    if f.min() < 0 or f.max() >= len(v):
        raise MeshFormatError(f"expected faces indexing the {len(v)} vertices, got range [{f.min()}, {f.max()}]")

    # Degenerate faces (a repeated vertex) and second copies of a face.
    degenerate = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    count["degenerate"] = int(degenerate.sum())
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    unique_face = np.zeros(len(f), bool)
    unique_face[first] = True
    count["duplicate"] = int((~unique_face & ~degenerate).sum())
    count["comp_vertices"] += w.keep_faces(unique_face & ~degenerate)

    def largest() -> None:
        if keep_largest:
            d, dv = w.largest_component()
            count["components"] += d
            count["comp_vertices"] += dv

    def manifold() -> None:
        for _ in range(max_passes):
            he, inv, counts = _edge_counts(w.f, len(w.v))
            bad_edge = counts > 2
            if bad_edge.any():
                bad_face = bad_edge[inv].reshape(-1, 3).any(axis=1)
                count["nm_edges"] += int(bad_edge.sum())
                count["nm_edge_faces"] += int(bad_face.sum())
                count["comp_vertices"] += w.keep_faces(~bad_face)
                continue
            bad_v = _non_manifold_vertices(len(w.v), w.f) if len(w.f) else np.zeros(0, bool)
            if not bad_v.any():
                return
            bad_face = bad_v[w.f].any(axis=1)
            count["nm_vertices"] += int(bad_v.sum())
            count["nm_vertex_faces"] += int(bad_face.sum())
            count["comp_vertices"] += w.keep_faces(~bad_face)

    largest()
    manifold()
    largest()
    for _ in range(int(border_rings)):
        if not len(w.f):
            break
        ring = w.boundary_vertices()
        if not len(ring):
            break
        count["trimmed"] += len(ring)
        mark = np.zeros(len(w.v), bool)
        mark[ring] = True
        w.keep_faces(~mark[w.f].any(axis=1))
        manifold()
        largest()
    if not len(w.f):
        raise MeshFormatError(f"expected a surface left after preprocessing, got no faces (input {len(v)} vertices, {len(f)} faces)")
    filled, left = _fill_holes(w, float(max_hole_perimeter))

    vmap, fmap = w.vmap.copy(), w.fmap.copy()
    vmap.setflags(write=False)
    fmap.setflags(write=False)
    report = PreprocessReport(
        input_vertices=len(v),
        input_faces=len(f),
        output_vertices=len(w.v),
        output_faces=len(w.f),
        degenerate_faces_removed=count["degenerate"],
        duplicate_faces_removed=count["duplicate"],
        components_dropped=count["components"],
        component_vertices_dropped=count["comp_vertices"],
        non_manifold_edges=count["nm_edges"],
        non_manifold_edge_faces_removed=count["nm_edge_faces"],
        non_manifold_vertices=count["nm_vertices"],
        non_manifold_vertex_faces_removed=count["nm_vertex_faces"],
        border_vertices_trimmed=count["trimmed"],
        holes_filled=tuple(filled),
        holes_open=tuple(left),
        vertex_map=vmap,
        face_map=fmap,
    )
    if w.uvf is not None:
        meta["mimika_uv"] = {"uv": np.asarray(w.uv, dtype=np.float32), "uv_faces": np.asarray(w.uvf, dtype=np.int32)}
    source_map = meta.get("mimika_vertex_map")
    if source_map is not None:
        source_map = np.asarray(source_map, dtype=np.int64)
        meta["mimika_vertex_map"] = np.where(vmap >= 0, source_map[np.maximum(vmap, 0)], -1)
    meta["mimika_preprocess"] = report
    out = trimesh.Trimesh(vertices=w.v, faces=w.f, process=False, validate=False)
    out.metadata.update(meta)
    return out, report


def mesh_summary(mesh: trimesh.Trimesh) -> dict:
    """Numbers that describe a mesh (for ``mimika info``).

    Returns
    -------
    dict
        ``vertices``, ``faces``, ``components`` (connected through edges, unused vertices not
        counted), ``boundary_loops`` (connected runs of boundary edges), ``non_manifold_edges``
        (edges on more than two faces), ``bbox_min``/``bbox_max`` (lists of 3 floats, mm),
        ``units`` (the source units from ``metadata["mimika_units"]``, default ``"mm"``),
        ``scale`` (factor applied to reach mm, default 1.0), ``watertight`` (every edge on
        exactly two faces) and ``up_axis`` (the file's, from ``metadata["mimika_up_axis"]``,
        default ``"Y"``; a ``"Z"`` file was turned to +Y up on reading).
    """
    v = np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    n = len(v)
    meta = getattr(mesh, "metadata", {}) or {}
    if len(f):
        _, label = vertex_components(n, f)
        components = len(np.unique(label[np.unique(f)]))
        he, inv, counts = _edge_counts(f, n)
        be = he[counts[inv] == 1]
        if len(be):
            adj = sp.coo_matrix((np.ones(len(be), np.int8), (be[:, 0], be[:, 1])), shape=(n, n))
            _, bl = connected_components(adj, directed=False)
            loops = len(np.unique(bl[np.unique(be)]))
        else:
            loops = 0
        nm = int((counts > 2).sum())
        watertight = bool((counts == 2).all())
    else:
        components, loops, nm, watertight = 0, 0, 0, False
    return {
        "vertices": n,
        "faces": len(f),
        "components": int(components),
        "boundary_loops": int(loops),
        "non_manifold_edges": nm,
        "bbox_min": v.min(axis=0).tolist() if n else [float("nan")] * 3,
        "bbox_max": v.max(axis=0).tolist() if n else [float("nan")] * 3,
        "units": str(meta.get("mimika_units", "mm")),
        "scale": float(meta.get("mimika_scale", 1.0)),
        "units_from": str(meta.get("mimika_units_from", "argument")),
        "uvs": meta.get("mimika_uv") is not None,
        "texture": meta.get("mimika_texture") is not None,
        "watertight": watertight,
        "up_axis": str(meta.get("mimika_up_axis", "Y")),
    }
