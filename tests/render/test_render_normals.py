"""Smooth normals through the sparse incidence matrix (area-weighted face normals)."""

from __future__ import annotations

import numpy as np
import trimesh
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mimika.render.normals import VertexNormals


def _dense(v, f):
    """Reference: a Python-free dense accumulation with np.add.at."""
    c = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    acc = np.zeros_like(v)
    for j in range(3):
        np.add.at(acc, f[:, j], c)
    return acc / np.linalg.norm(acc, axis=1, keepdims=True)


def test_sphere_normals_are_radial():
    s = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    N = VertexNormals(s.faces, len(s.vertices))(s.vertices)
    np.testing.assert_allclose(N, s.vertices / 50.0, atol=0.02)  # area weighting on a geodesic sphere
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-6)


def test_matches_dense_accumulation(rng):
    s = trimesh.creation.icosphere(subdivisions=2)
    v = s.vertices + rng.normal(scale=0.05, size=s.vertices.shape)
    np.testing.assert_allclose(VertexNormals(s.faces, len(v))(v), _dense(v, s.faces), atol=1e-5)


@given(st.integers(0, 2**32 - 1))
def test_normals_rotate_with_the_mesh(seed):
    s = trimesh.creation.icosphere(subdivisions=1)
    v = s.vertices * np.array([1.0, 0.7, 1.3])
    R = Rotation.random(random_state=seed).as_matrix()
    vn = VertexNormals(s.faces, len(v))
    np.testing.assert_allclose(vn(v @ R.T), vn(v) @ R.T, atol=1e-5)


def test_a_nan_vertex_leaves_its_neighbours_normals_finite():
    """A missing marker makes its vertices NaN: the faces round them add nothing, so the
    neighbours keep unit normals from their other faces and the NaN vertex gets +Z."""
    s = trimesh.creation.icosphere(subdivisions=2, radius=50.0)
    v = s.vertices.copy()
    v[7] = np.nan
    N = VertexNormals(s.faces, len(v))(v)
    assert np.isfinite(N).all()
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(N[7], [0.0, 0.0, 1.0])
    ring = np.unique(s.faces[(s.faces == 7).any(axis=1)])
    ring = ring[ring != 7]
    np.testing.assert_allclose(N[ring], s.vertices[ring] / 50.0, atol=0.05)  # still about radial
