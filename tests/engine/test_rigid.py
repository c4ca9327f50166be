"""Kabsch and Umeyama recover known transforms, vectorised over frames, leaving NaN pairs out."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mimika.engine import apply_transforms
from mimika.engine.rigid import invert_transforms, kabsch, umeyama
from mimika.errors import RecordError


@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(0.2, 5.0))
def test_recovers_rigid_and_similarity(seed, scale):
    rng = np.random.default_rng(seed)
    P = rng.normal(scale=50.0, size=(3, 8, 3))
    R = Rotation.random(3, random_state=seed).as_matrix()
    t = rng.normal(scale=100.0, size=(3, 3))
    Q = np.einsum("fij,fkj->fki", R, P) + t[:, None]
    T = kabsch(P, Q)
    np.testing.assert_allclose(T[:, :3, :3], R, atol=1e-9)
    np.testing.assert_allclose(T[:, :3, 3], t, atol=1e-7)
    np.testing.assert_allclose(apply_transforms(P, T), Q, atol=1e-7)
    S = umeyama(P, scale * Q)
    np.testing.assert_allclose(np.cbrt(np.linalg.det(S[:, :3, :3])), scale, rtol=1e-9)
    np.testing.assert_allclose(invert_transforms(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-9)


def test_reflection_is_never_returned(rng):
    P = rng.normal(size=(6, 3))
    Q = P * [-1, 1, 1]  # a mirror image: the best rotation still has det +1
    np.testing.assert_allclose(np.linalg.det(kabsch(P, Q)[:3, :3]), 1.0)


def test_nan_pairs_are_left_out(rng):
    P = rng.normal(size=(6, 3))
    R = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    Q = P @ R.T + 1.0
    Q[2] = np.nan
    np.testing.assert_allclose(kabsch(P, Q)[:3, :3], R, atol=1e-12)


def test_too_few_points():
    P = np.zeros((2, 3))
    with pytest.raises(RecordError, match=">= 3 valid point pairs"):
        kabsch(P, P)
    with pytest.raises(RecordError, match="one shape"):
        kabsch(np.zeros((4, 3)), np.zeros((5, 3)))


# found by a mutation review: the suite missed a change here
def test_kabsch_weights_are_used():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(6, 3)) * 20
    dst = src + [1.0, 2.0, 3.0]
    dst[5] += [0.0, 0.0, 30.0]  # an outlier
    T = kabsch(src, dst, weights=[1, 1, 1, 1, 1, 0])
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3], atol=1e-9)
