"""The marker mesh: markers joined into triangles, with the edge planes of METHOD.md §6-7.

For marker triangle T = (A, B, C) the edges are ordered (A, B), (B, C), (C, A); edge j's plane
contains the edge and the direction ``slerp(n_T, n_T', 1/2)`` (``n_T`` alone on a border edge),
and passes through the edge's first marker (A, B, C for j = 0, 1, 2: the points ``P_i`` of
Eq. 3).  Plane normals point into the triangle's side (the opposite marker is on the positive
side), so a point is inside T's pyramid when all three signed distances are >= 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import trimesh

from mimika.engine._checks import frozen_array
from mimika.errors import TriangulationError

__all__ = ["MarkerMesh"]

_EPS = 1e-12


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, _EPS)


@dataclass(frozen=True, eq=False)
class MarkerMesh:
    """Marker positions ``(m, 3)`` (mm) and marker triangles ``(T, 3)`` (indices), consistently oriented."""

    positions: np.ndarray
    triangles: np.ndarray

    def __post_init__(self) -> None:
        pos = frozen_array(self.positions, name="marker positions", dtype=np.float64, shape=(None, 3), allow_nan=False)
        tris = frozen_array(self.triangles, name="marker triangles", dtype=np.int64, shape=(None, 3))
        if tris.size == 0:
            raise TriangulationError("a marker mesh needs at least one triangle, got 0")
        if tris.min() < 0 or tris.max() >= len(pos):
            raise TriangulationError(f"marker triangles must index the {len(pos)} markers, got range [{tris.min()}, {tris.max()}]")
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "triangles", tris)
        self._edge_tables  # validates: manifold edges and consistent orientation

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    @cached_property
    def trimesh(self) -> trimesh.Trimesh:
        """The marker mesh as a :class:`trimesh.Trimesh` (not processed: indices stay as given)."""
        return trimesh.Trimesh(self.positions, self.triangles, process=False)

    @cached_property
    def corners(self) -> np.ndarray:
        """(T, 3, 3) corner positions A, B, C of each triangle."""
        return self.positions[self.triangles]

    @cached_property
    def normals(self) -> np.ndarray:
        """(T, 3) unit normals (right-hand rule over A, B, C)."""
        c = self.corners
        return _unit(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]))

    @cached_property
    def centroids(self) -> np.ndarray:
        """(T, 3)."""
        return self.corners.mean(axis=1)

    @cached_property
    def _edge_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = self.triangles
        T = len(t)
        # (T, 3, 2) directed edges (A,B), (B,C), (C,A)
        directed = np.stack([t, np.roll(t, -1, axis=1)], axis=-1)
        key = np.sort(directed.reshape(-1, 2), axis=1)  # (3T, 2)
        edges, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.reshape(-1)
        if counts.max() > 2:
            bad = edges[counts > 2][0]
            raise TriangulationError(f"marker edge {tuple(int(x) for x in bad)} is shared by {counts.max()} triangles; at most 2 allowed")
        tri_edges = inverse.reshape(T, 3)  # (T, 3) edge index of each triangle edge
        edge_tris = np.full((len(edges), 2), -1, dtype=np.int64)
        flat_tri = np.repeat(np.arange(T), 3)
        order = np.argsort(inverse, kind="stable")
        # first and second occurrence of each edge
        first = np.ones(len(order), dtype=bool)
        first[1:] = inverse[order][1:] != inverse[order][:-1]
        edge_tris[inverse[order][first], 0] = flat_tri[order][first]
        edge_tris[inverse[order][~first], 1] = flat_tri[order][~first]
        # orientation: a shared edge must run opposite ways in its two triangles
        d = directed.reshape(-1, 2)
        shared = edge_tris[:, 1] >= 0
        if shared.any():
            occ = np.full((len(edges), 2), -1, dtype=np.int64)
            occ[inverse[order][first], 0] = order[first]
            occ[inverse[order][~first], 1] = order[~first]
            s = occ[shared]
            same_dir = d[s[:, 0], 0] == d[s[:, 1], 0]
            if same_dir.any():
                bad = edges[shared][same_dir][0]
                raise TriangulationError(
                    f"marker triangles are not consistently oriented across edge {tuple(int(x) for x in bad)}"
                )
        return edges, tri_edges, edge_tris

    @property
    def edges(self) -> np.ndarray:
        """(E, 2) unique marker edges, each sorted (i < j)."""
        return self._edge_tables[0]

    @property
    def tri_edges(self) -> np.ndarray:
        """(T, 3) index into :attr:`edges` of edges (A,B), (B,C), (C,A) of each triangle."""
        return self._edge_tables[1]

    @property
    def edge_triangles(self) -> np.ndarray:
        """(E, 2) the triangles on each side of an edge; -1 on a border edge's missing side."""
        return self._edge_tables[2]

    @cached_property
    def neighbours(self) -> np.ndarray:
        """(T, 3) the triangle across edges (A,B), (B,C), (C,A); -1 across a border edge."""
        et = self.edge_triangles[self.tri_edges]  # (T, 3, 2)
        me = np.arange(self.n_triangles)[:, None]
        return np.where(et[..., 0] == me, et[..., 1], et[..., 0])

    @cached_property
    def opposite(self) -> np.ndarray:
        """(T, 3) the marker across edges (A,B), (B,C), (C,A) (in the neighbour); -1 on a border.

        These are the paper's D, E, F (Eq. 7) for edges AB, BC, CA respectively.
        """
        nb = self.neighbours
        out = np.full(nb.shape, -1, dtype=np.int64)
        has = nb >= 0
        t = self.triangles
        ed = np.stack([t, np.roll(t, -1, axis=1)], axis=-1)  # (T, 3, 2)
        nbt = t[np.where(has, nb, 0)]  # (T, 3, 3) markers of the neighbour
        # the neighbour's marker that is on neither end of the edge
        not_end = (nbt != ed[..., :1]) & (nbt != ed[..., 1:2])  # (T, 3, 3)
        idx = np.argmax(not_end, axis=-1)
        cand = np.take_along_axis(nbt, idx[..., None], axis=-1)[..., 0]
        out[has] = cand[has]
        return out

    @cached_property
    def edge_plane_normals(self) -> np.ndarray:
        """(T, 3, 3) unit normals of the edge planes of edges (A,B), (B,C), (C,A), pointing inward.

        Edge j's plane contains the edge and ``slerp(n_T, n_T', 1/2)`` (METHOD.md §6): the
        normalised sum of the two unit normals, which is the spherical midpoint; ``n_T`` on a
        border edge, or where the two normals are antiparallel.
        """
        n = self.normals  # (T, 3)
        nb = self.neighbours
        n_nb = np.where((nb >= 0)[..., None], n[np.maximum(nb, 0)], n[:, None, :])  # (T, 3, 3)
        mid = n[:, None, :] + n_nb
        degenerate = np.linalg.norm(mid, axis=-1) < 1e-6
        mid = np.where(degenerate[..., None], n[:, None, :], mid)
        s = _unit(mid)  # (T, 3, 3) slerped direction per edge
        c = self.corners  # (T, 3, 3)
        start = c
        end = np.roll(c, -1, axis=1)
        e = end - start  # (T, 3, 3) edge vectors AB, BC, CA
        pn = _unit(np.cross(e, s))  # (T, 3, 3)
        opp = np.roll(c, -2, axis=1)  # C for AB, A for BC, B for CA
        side = np.einsum("tjk,tjk->tj", opp - start, pn)
        return np.where((side < 0)[..., None], -pn, pn)

    def signed_plane_distances(self, points: np.ndarray, tri: np.ndarray) -> np.ndarray:
        """(n, 3) signed distances of ``points (n, 3)`` to the edge planes of triangles ``tri (n,)``."""
        pn = self.edge_plane_normals[tri]  # (n, 3, 3)
        base = self.corners[tri]  # (n, 3, 3) plane j passes through corner j
        return np.einsum("njk,njk->nj", points[:, None, :] - base, pn)
