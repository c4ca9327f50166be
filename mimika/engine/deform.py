"""Eq. 8: the per-frame deformation of a rigged mesh, and the head transform after it.

    p_{i,f} = p_{i,0} + sum_k w_ik (m_{k,f} - m_{k,0})          (Eq. 8, head space)

then ``p_world = R_f p + t_f`` with the frame's head transform (METHOD.md §10, §11).
For many frames it is one sparse (n x m) by dense (m x 3F) product per chunk of frames.
"""

from __future__ import annotations

import numpy as np

from mimika.engine.rig import Rig
from mimika.errors import RecordError

__all__ = ["deform", "displacements", "apply_transforms", "iter_deform"]

#: Frames per sparse product: the (m, 3c) displacement block and each (rows, 3c) result stay small.
FRAMES_PER_PRODUCT = 16
#: Target size of one product's result (bytes): about a quarter of a per-core L2 cache, so the
#: result is still in cache when it is transposed into ``out`` (benchmarks/deform.py measured
#: 1.5x over one product per 256-frame chunk at 100k vertices).
CACHE_BYTES = 512 * 1024


def _as_float(dtype) -> np.dtype:
    dt = np.dtype(dtype)
    if dt not in (np.float32, np.float64):
        raise RecordError(f"dtype must be float32 or float64, got {dt}")
    return dt


def displacements(rig: Rig, positions, /) -> np.ndarray:
    """Marker displacements from rest, ``m_f - m_0``: (m, 3) -> (m, 3), (F, m, 3) -> (F, m, 3).

    NaN (a missing marker) stays NaN.
    """
    pos = np.asarray(positions, dtype=np.float64)
    m = rig.n_markers
    if pos.shape[-2:] != (m, 3) or pos.ndim not in (2, 3):
        raise RecordError(f"marker positions must be ({m}, 3) or (F, {m}, 3) in the rig's label order, got {pos.shape}")
    return pos - rig.rest_markers


def deform(rig: Rig, positions, /, *, dtype=np.float64, chunk: int = 256, out=None) -> np.ndarray:
    """Deform the rig's mesh by marker positions with Eq. 8, in head space.

    Parameters
    ----------
    rig : Rig
    positions : (m, 3) or (F, m, 3) float, mm
        Marker positions in the rig's label order (head space). NaN marks a missing marker:
        the vertices it influences come out NaN, never silently at rest.
    dtype : float32 or float64
        Arithmetic and output precision.
    chunk : int
        At most this many frames per sparse product (bounds temporary memory). Internally the
        products are also cut to ``FRAMES_PER_PRODUCT`` frames and to row blocks whose result
        fits in ``CACHE_BYTES``: the result is transposed into ``out`` while still in cache.
    out : (n, 3) or (F, n, 3) array of ``dtype``, optional
        Where to write the result.

    Returns
    -------
    (n, 3) or (F, n, 3) array of ``dtype``, mm.
    """
    dt = _as_float(dtype)
    d = displacements(rig, positions).astype(dt, copy=False)
    W = rig.weight_matrix32 if dt == np.float32 else rig.weight_matrix
    p0 = rig.vertices.astype(dt, copy=False)
    n = rig.n_vertices
    if d.ndim == 2:
        res = np.asarray(W @ d)  # (n, m) @ (m, 3) -> (n, 3)
        res += p0
        if out is not None:
            if out.shape != (n, 3):
                raise RecordError(f"out must be ({n}, 3) for one frame, got {out.shape}")
            out[...] = res
            return out
        return res
    F, m, _ = d.shape
    if out is None:
        out = np.empty((F, n, 3), dtype=dt)
    elif out.shape != (F, n, 3):
        raise RecordError(f"out must be ({F}, {n}, 3), got {out.shape}")
    step = max(int(chunk), 1)
    c_max = min(step, FRAMES_PER_PRODUCT)
    rows = _row_block(c_max, dt.itemsize)
    blocks = [(r0, min(r0 + rows, n)) for r0 in range(0, n, rows)]
    Wb = [W[r0:r1] for r0, r1 in blocks] if len(blocks) > 1 else [W]  # row blocks, sliced once
    for f0 in range(0, F, c_max):  # chunks of frames, not frames
        dc = d[f0 : f0 + c_max]  # (c, m, 3)
        c = dc.shape[0]
        D = np.ascontiguousarray(dc.transpose(1, 0, 2)).reshape(m, c * 3)  # (m, 3c), a few KiB
        o = out[f0 : f0 + c]
        for (r0, r1), Wr in zip(blocks, Wb):  # blocks of rows that keep the product in cache
            P = np.asarray(Wr @ D).reshape(r1 - r0, c, 3)  # (b, 3c) -> (b, c, 3)
            np.add(P.transpose(1, 0, 2), p0[r0:r1], out=o[:, r0:r1])
    return out


def _row_block(frames: int, itemsize: int) -> int:
    """Rows per sparse product so that its (rows, 3 frames) result fits in CACHE_BYTES."""
    return max(256, CACHE_BYTES // (3 * frames * itemsize))


def iter_deform(rig: Rig, positions, /, *, dtype=np.float64, chunk: int = 256):
    """Yield ``(f0, (c, n, 3) array)`` chunks of Eq. 8 for (F, m, 3) positions (streaming)."""
    pos = np.asarray(positions)
    if pos.ndim != 3:
        raise RecordError(f"iter_deform needs (F, m, 3) positions, got {pos.shape}")
    step = max(int(chunk), 1)
    for f0 in range(0, pos.shape[0], step):
        yield f0, deform(rig, pos[f0 : f0 + step], dtype=dtype, chunk=step)


def apply_transforms(points, transforms, /) -> np.ndarray:
    """Apply rigid head transforms to head-space points.

    Parameters
    ----------
    points : (n, 3) or (F, n, 3) float
    transforms : (4, 4) or (F, 4, 4) float, column-vector convention ``x' = R x + t``

    Returns
    -------
    Same shape as ``points`` (broadcast to F frames if ``transforms`` has F and points do not).
    """
    p = np.asarray(points)
    T = np.asarray(transforms, dtype=p.dtype if p.dtype.kind == "f" else np.float64)
    if T.shape[-2:] != (4, 4):
        raise RecordError(f"transforms must be (4, 4) or (F, 4, 4), got {T.shape}")
    R = T[..., :3, :3]  # (..., 3, 3)
    t = T[..., :3, 3]  # (..., 3)
    if T.ndim == 2:
        return p @ R.T + t
    if p.ndim == 2:
        p = np.broadcast_to(p, (T.shape[0],) + p.shape)
    # (F, n, 3) @ (F, 3, 3)^T + (F, 1, 3)
    return np.matmul(p, R.transpose(0, 2, 1)) + t[:, None, :]
