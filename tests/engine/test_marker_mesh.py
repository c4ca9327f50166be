"""MarkerMesh: adjacency, opposite markers, and the slerped inward edge planes (METHOD §6-7)."""

from __future__ import annotations

import numpy as np
import pytest

from mimika.engine.marker_mesh import MarkerMesh
from mimika.errors import TriangulationError

# a square of two triangles, folded along the diagonal 1-2
P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]], float)
T = np.array([[0, 1, 2], [1, 3, 2]])


def test_adjacency_and_opposite_markers():
    mm = MarkerMesh(P, T)
    np.testing.assert_array_equal(mm.neighbours, [[-1, 1, -1], [-1, -1, 0]])
    # edge (B, C) of triangle 0 is the diagonal 1-2: across it lies marker 3 (the paper's F)
    np.testing.assert_array_equal(mm.opposite, [[-1, 3, -1], [-1, -1, 0]])
    assert len(mm.edges) == 5


def test_edge_planes_point_inward_and_bisect():
    mm = MarkerMesh(P, T)
    pn = mm.edge_plane_normals
    np.testing.assert_allclose(np.linalg.norm(pn, axis=-1), 1.0)
    # the opposite corner of each edge lies on the positive side
    d = mm.signed_plane_distances(mm.centroids, np.arange(2))
    assert (d > 0).all()
    # the shared plane is the same plane seen from both sides
    np.testing.assert_allclose(pn[0, 1], -pn[1, 2], atol=1e-12)
    # it contains the bisecting direction of the two triangle normals
    s = mm.normals[0] + mm.normals[1]
    np.testing.assert_allclose(pn[0, 1] @ s, 0.0, atol=1e-12)
    # a border edge's plane contains the triangle's own normal
    np.testing.assert_allclose(pn[0, 0] @ mm.normals[0], 0.0, atol=1e-12)


def test_flat_mesh_planes_are_vertical():
    Q = P.copy()
    Q[3, 2] = 0
    mm = MarkerMesh(Q, T)
    np.testing.assert_allclose(mm.edge_plane_normals[..., 2], 0.0, atol=1e-12)


def test_inconsistent_orientation_and_non_manifold_are_refused():
    with pytest.raises(TriangulationError, match="consistently oriented"):
        MarkerMesh(P, [[0, 1, 2], [1, 2, 3]])
    P5 = np.vstack([P, [[0.5, 0.5, -1]]])
    with pytest.raises(TriangulationError, match="shared by 3"):
        MarkerMesh(P5, [[0, 1, 2], [1, 3, 2], [2, 1, 4]])
    with pytest.raises(TriangulationError, match="index the 4 markers"):
        MarkerMesh(P, [[0, 1, 7]])
