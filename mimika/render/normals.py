"""Per-frame smooth vertex normals through a precomputed sparse vertex-face incidence.

``N = normalise(A @ C)`` with ``A`` the (n, f) incidence matrix (1 where vertex i is a corner
of face j) and ``C`` the (f, 3) face cross products ``(b - a) x (c - a)``, whose length is
twice the face area: an area-weighted average of face normals (METHOD.md §11).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from mimika.errors import RecordError

__all__ = ["VertexNormals"]


class VertexNormals:
    """Smooth normals of one mesh topology, for many sets of positions.

    Parameters
    ----------
    faces : (f, 3) int
    n_vertices : int
    """

    def __init__(self, faces, n_vertices: int):
        faces = np.asarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise RecordError(f"faces must be (f, 3), got {faces.shape}")
        n = int(n_vertices)
        f = faces.shape[0]
        self.faces = faces
        self.n_vertices = n
        self._corners = np.ascontiguousarray(faces.reshape(-1), dtype=np.intp)  # (3f,)
        rows = faces.reshape(-1)  # (3f,) vertex of each corner
        cols = np.repeat(np.arange(f), 3)  # (3f,) face of each corner
        self.incidence = sp.csr_matrix((np.ones(3 * f, dtype=np.float32), (rows, cols)), shape=(n, f))
        self.incidence.sum_duplicates()
        self.incidence.sort_indices()

    def csr(self) -> tuple[np.ndarray, np.ndarray]:
        """(n+1,) int32 offsets and (nnz,) int32 face indices: the faces around each vertex."""
        return self.incidence.indptr.astype(np.int32), self.incidence.indices.astype(np.int32)

    def __call__(self, positions) -> np.ndarray:
        """(n, 3) float positions -> (n, 3) float32 unit normals (+Z where undefined).

        Faces with a non-finite corner are left out of the sums, so a vertex beside a NaN one
        keeps the normal of its other faces, and a NaN vertex gets +Z (as normals.comp does).
        """
        with np.errstate(under="ignore"):  # denormal coordinates flush to 0 in float32: harmless
            p = np.asarray(positions, dtype=np.float32)
        if p.shape != (self.n_vertices, 3):
            raise RecordError(f"positions must be ({self.n_vertices}, 3), got {p.shape}")
        G = np.take(p, self._corners, axis=0).reshape(-1, 3, 3)  # (f, 3 corners, 3): one gather
        e1 = G[:, 1] - G[:, 0]
        e2 = G[:, 2] - G[:, 0]
        C = np.empty_like(e1)  # (f, 3) e1 x e2, |C| = 2 area
        C[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
        C[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
        C[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        C[~np.isfinite(C).all(axis=1)] = 0.0  # a face with a NaN corner (a missing marker's) adds nothing
        N = np.asarray(self.incidence @ C, dtype=np.float32)  # (n, f) @ (f, 3) -> (n, 3)
        ln = np.sqrt(np.einsum("ij,ij->i", N, N))
        bad = ln == 0
        ln[bad] = 1.0
        N /= ln[:, None]
        if bad.any():
            N[bad] = (0.0, 0.0, 1.0)
        return N
