"""The fiducial warp interpolates, reproduces affine maps, and its Jacobian is right."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mimika.engine.warp import FiducialWarp
from mimika.errors import RetargetError


def _fiducials(rng, k=10):
    return rng.normal(scale=40.0, size=(k, 3))


@given(seed=st.integers(0, 2**31), scale=st.floats(0.5, 2.0))
def test_affine_maps_are_reproduced(seed, scale):
    rng = np.random.default_rng(seed)
    S = _fiducials(rng)
    A = scale * Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(scale=30, size=3)
    w = FiducialWarp(S, S @ A.T + t)
    q = rng.normal(scale=40.0, size=(5, 3))
    np.testing.assert_allclose(w(q), q @ A.T + t, atol=1e-6)
    np.testing.assert_allclose(w.jacobian(q), np.broadcast_to(A, (5, 3, 3)), atol=1e-6)
    np.testing.assert_allclose(w.scale, scale, rtol=1e-9)


def test_interpolates_nonlinear_targets_and_jacobian_matches_differences(rng):
    S = _fiducials(rng)
    T = S + 5.0 * np.sin(S / 20.0)
    w = FiducialWarp(S, T)
    np.testing.assert_allclose(w(S), T, atol=1e-8)
    q = rng.normal(scale=30.0, size=(4, 3))
    J = w.jacobian(q)
    h = 1e-3
    for b in range(3):  # a coarser independent difference agrees to O(h^2)
        e = np.zeros(3)
        e[b] = h
        np.testing.assert_allclose(J[:, :, b], (w(q + e) - w(q - e)) / (2 * h), atol=1e-5)


def test_too_few_or_coplanar_fiducials(rng):
    with pytest.raises(RetargetError, match=">= 4"):
        FiducialWarp(np.zeros((3, 3)), np.zeros((3, 3)))
    flat = rng.normal(size=(6, 3)) * [1, 1, 0]
    with pytest.raises(RetargetError, match="coplanar"):
        FiducialWarp(flat, flat)
