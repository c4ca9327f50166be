"""Rigid fits (Kabsch without scale, Umeyama with scale), vectorised over frames.

Used for head stabilisation (METHOD.md §10) and for aligning marker sets.
"""

from __future__ import annotations

import numpy as np

from mimika.engine._checks import short_repr
from mimika.errors import RecordError

__all__ = ["kabsch", "umeyama", "invert_transforms"]


def _fit(src: np.ndarray, dst: np.ndarray, weights, with_scale: bool) -> np.ndarray:
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.shape[-1] != 3 or src.ndim not in (2, 3):
        raise RecordError(f"rigid fit needs two (k, 3) or (F, k, 3) arrays of one shape, got {src.shape} and {dst.shape}")
    single = src.ndim == 2
    if single:
        src, dst = src[None], dst[None]
    F, k, _ = src.shape
    if weights is None:
        w = np.ones((F, k))
    else:
        try:
            wa = np.broadcast_to(np.asarray(weights, dtype=np.float64), (F, k))
        except (TypeError, ValueError):
            raise RecordError(f"rigid fit weights must broadcast to (F, k) = ({F}, {k}), got {short_repr(weights)}") from None
        if not np.isfinite(wa).all() or (wa < 0).any():
            raise RecordError(f"rigid fit weights must be finite and >= 0, got {short_repr(weights)}")
        w = wa.copy()
    valid = np.isfinite(src).all(-1) & np.isfinite(dst).all(-1)
    w = np.where(valid, w, 0.0)  # (F, k)
    wsum = w.sum(axis=1)  # (F,)
    if ((valid.sum(axis=1) < 3) | (wsum <= 0)).any():
        bad = int(np.flatnonzero((valid.sum(axis=1) < 3) | (wsum <= 0))[0])
        raise RecordError(f"a rigid fit needs >= 3 valid point pairs per frame, frame {bad} has {int(valid[bad].sum())}")
    s0 = np.where(valid[..., None], src, 0.0)
    d0 = np.where(valid[..., None], dst, 0.0)
    wn = (w / wsum[:, None])[..., None]  # (F, k, 1)
    mu_s = (wn * s0).sum(axis=1)  # (F, 3)
    mu_d = (wn * d0).sum(axis=1)
    xs = s0 - mu_s[:, None]
    xd = d0 - mu_d[:, None]
    H = np.einsum("fk,fki,fkj->fij", w / wsum[:, None], xs, xd)  # (F, 3, 3) cross-covariance
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.matmul(Vt.transpose(0, 2, 1), U.transpose(0, 2, 1))))
    D = np.zeros((F, 3, 3))
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = Vt.transpose(0, 2, 1) @ D @ U.transpose(0, 2, 1)  # (F, 3, 3)
    if with_scale:
        var = np.einsum("fk,fk->f", w / wsum[:, None], (xs**2).sum(-1))
        scale = np.einsum("fi,fi->f", S, np.stack([np.ones(F), np.ones(F), d], axis=1)) / np.maximum(var, 1e-300)
    else:
        scale = np.ones(F)
    T = np.zeros((F, 4, 4))
    T[:, :3, :3] = scale[:, None, None] * R
    T[:, :3, 3] = mu_d - np.einsum("fij,fj->fi", T[:, :3, :3], mu_s)
    T[:, 3, 3] = 1.0
    return T[0] if single else T


def kabsch(src, dst, /, *, weights=None) -> np.ndarray:
    """Rigid transform(s) ``T`` minimising ``sum w |R src + t - dst|^2`` (no scale).

    Parameters
    ----------
    src, dst : (k, 3) or (F, k, 3) float, mm
        Corresponding points; pairs with a NaN on either side are left out.
    weights : (k,) or (F, k) float, optional

    Returns
    -------
    (4, 4) or (F, 4, 4) float64, column-vector convention (``x' = R x + t``), ``det R = +1``.
    """
    return _fit(src, dst, weights, with_scale=False)


def umeyama(src, dst, /, *, weights=None) -> np.ndarray:
    """Similarity transform(s) (rotation, translation, uniform scale) like :func:`kabsch`."""
    return _fit(src, dst, weights, with_scale=True)


def invert_transforms(T, /) -> np.ndarray:
    """Inverse of rigid (or similarity) 4x4 transforms, (4, 4) or (F, 4, 4)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise RecordError(f"transforms must be (..., 4, 4), got {T.shape}")
    try:
        return np.linalg.inv(T)
    except np.linalg.LinAlgError:
        raise RecordError("transforms must be invertible (rigid or similarity), got a singular matrix") from None
