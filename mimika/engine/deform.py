"""Eq. 8: the per-frame deformation of a rigged mesh, and the head transform after it.

    p_{i,f} = p_{i,0} + sum_k w_ik (m_{k,f} - m_{k,0})          (Eq. 8, head space)

then ``p_world = R_f p + t_f`` with the frame's head transform (METHOD.md §10, §11).
For many frames it is sparse (rows x m) by dense (m x 3c) products over blocks of rows and of
frames, each result copied into the (F, n, 3) output while it is still in cache, the row blocks
shared among a few threads for large problems (scipy's product and numpy's copies release the GIL).
"""

from __future__ import annotations

import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from mimika.engine._checks import check_whole
from mimika.engine.records import Take
from mimika.engine.rig import Rig
from mimika.errors import RecordError, RigError

__all__ = ["deform", "displacements", "apply_transforms", "iter_deform", "marker_positions"]

#: Frames per sparse product: the (m, 3c) displacement block and each (rows, 3c) result stay small.
FRAMES_PER_PRODUCT = 16
#: Target size of one product's result (bytes): about a quarter of a per-core L2 cache, so the
#: result is still in cache when it is transposed into ``out`` (benchmarks/deform.py measured
#: 1.5x over one product per 256-frame chunk at 100k vertices).
CACHE_BYTES = 512 * 1024
#: Most threads one call uses (they split the row blocks; a lazily created module-level pool).
THREADS = min(os.cpu_count() or 1, 4)
#: Output bytes per chunk of frames from which the row blocks are shared among threads; smaller
#: problems run in the calling thread (measured on 2 cores: below ~30 MB threads gain nothing, 1.4x
#: at 73 MB, 1.6x at 146 MB).
PARALLEL_BYTES = 32 * 2**20

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
#: CSR row blocks per weight matrix and block height, sliced once (slicing costs ~2 ms at 100k).
_row_blocks: dict[int, dict] = {}  # id(W) -> {rows: (blocks, Wb)}, dropped when W is collected


def marker_positions(rig: Rig, data) -> tuple[np.ndarray, float | None, int]:
    """Marker positions for a computation on ``rig``'s markers: ``(positions (F, m, 3) float64 in
    the rig's label order, rate or None, first file frame)`` from a :class:`Take` (mapped by
    label) or from numbers of shape ``(m, 3)`` / ``(F, m, 3)`` already in the rig's order (rate
    None, frames from 1); ``RigError`` for anything else, no frame, or an infinite value."""
    if isinstance(data, Take):
        return data.positions[:, rig.order_of(data.labels)].astype(np.float64), float(data.rate), int(data.first_frame)
    try:
        p = np.array(data, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RigError(f"marker positions must be a Take or numbers of shape (F, m, 3), got {exc}") from None
    if p.ndim == 2:
        p = p[None]
    m = len(rig.labels)
    if p.ndim != 3 or p.shape[1:] != (m, 3):
        raise RigError(f"marker positions must be (m, 3) or (F, m, 3) with m = {m} rig markers, got shape {np.shape(data)}")
    if p.shape[0] == 0:  # a Take has at least one frame; a result of none would be none
        raise RigError(f"marker positions must hold at least one frame, got shape {np.shape(data)}")
    if np.isinf(p).any():
        raise RigError(f"marker positions must be finite or NaN (missing), got {int(np.isinf(p).sum())} infinite values")
    return p, None, 1



def _as_float(dtype) -> np.dtype:
    dt = np.dtype(dtype)
    if dt not in (np.float32, np.float64):
        raise RecordError(f"dtype must be float32 or float64, got {dt}")
    return dt


def displacements(rig: Rig, positions, /) -> np.ndarray:
    """Marker displacements from rest, ``m_f - m_0``: (m, 3) -> (m, 3), (F, m, 3) -> (F, m, 3).

    NaN (a missing marker) stays NaN; a marker with any NaN coordinate is missing as a whole
    (all three come out NaN), as in a :class:`~mimika.engine.records.Take`.
    """
    if not isinstance(rig, Rig):
        raise RecordError(f"expected a Rig, got {type(rig).__name__}")
    if isinstance(positions, Take):  # its labels need not be in the rig's order
        raise RecordError(f"expected marker positions in the rig's label order, got a {type(positions).__name__}; "
                          "pass take.select(rig.labels)")
    if np.iscomplexobj(positions):
        raise RecordError("marker positions must be real numbers, got complex values")
    try:
        pos = np.asarray(positions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RecordError(f"marker positions must be numbers, got {exc}") from None
    m = rig.n_markers
    if pos.shape[-2:] != (m, 3) or pos.ndim not in (2, 3):
        raise RecordError(f"marker positions must be ({m}, 3) or (F, {m}, 3) in the rig's label order, got {pos.shape}")
    d = pos - rig.rest_markers
    if np.isnan(d.sum()):  # cheap test first: most takes have no gap
        gone = np.isnan(d).any(axis=-1)
        d[gone] = np.nan
    return d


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
        At most this many frames per pass over the mesh (bounds temporary memory). Internally
        the products are also cut to ``FRAMES_PER_PRODUCT`` frames and to row blocks whose
        result fits in ``CACHE_BYTES``: the result is copied into ``out`` while still in cache.
        When a chunk's output has at least ``PARALLEL_BYTES``, up to ``THREADS`` threads share
        the row blocks. Each output value comes from the same arithmetic whatever the threads
        and blocks, so results are byte-identical run to run.
    out : (n, 3) or (F, n, 3) array, optional
        Where to write the result (normally of ``dtype``).

    Returns
    -------
    (n, 3) or (F, n, 3) array of ``dtype`` (or ``out``), mm.
    """
    dt = _as_float(dtype)
    check_whole(chunk, name="chunk")
    d = displacements(rig, positions).astype(dt, copy=False)
    W = rig.weight_matrix32 if dt == np.float32 else rig.weight_matrix
    p0 = rig.vertices.astype(dt, copy=False)
    n = rig.n_vertices
    if d.ndim == 2:
        res = W @ d  # (n, m) @ (m, 3) -> (n, 3) ndarray
        res += p0
        if out is not None:
            _check_out(out, (n, 3), " for one frame")
            out[...] = res
            return out
        return res
    F, m, _ = d.shape
    if out is None:
        out = np.empty((F, n, 3), dtype=dt)
    else:
        _check_out(out, (F, n, 3))
    step = max(int(chunk), 1)
    c_max = min(step, FRAMES_PER_PRODUCT)
    rows = _row_block(c_max, dt.itemsize)
    blocks, Wb = _blocks_of(W, rows)
    direct = out.dtype == dt and out.strides[-1] == dt.itemsize  # xyz contiguous: copy as one item
    for f0 in range(0, F, step):  # chunks of frames, not frames
        c = min(step, F - f0)
        # (m, 3s) displacement blocks of at most c_max frames, a few KiB each
        Ds = [(s0, np.ascontiguousarray(d[s0 : min(s0 + c_max, f0 + c)].transpose(1, 0, 2)).reshape(m, -1))
              for s0 in range(f0, f0 + c, c_max)]
        threads = min(THREADS, len(blocks)) if c * n * 3 * dt.itemsize >= PARALLEL_BYTES else 1
        parts = [range(len(blocks) * t // threads, len(blocks) * (t + 1) // threads) for t in range(threads)]
        if threads == 1:
            _blocks_into(out, Wb, blocks, parts[0], Ds, p0, direct)
            continue
        err = np.geterr()  # floating-point error handling is per thread in numpy: pass it on
        jobs = [_get_pool().submit(_blocks_into, out, Wb, blocks, part, Ds, p0, direct, err) for part in parts]
        for job in jobs:  # every job ends before the next chunk (or a re-raise); the first error wins
            job.exception()
        for job in jobs:
            job.result()
    return out


def _check_out(out, shape, what: str = "") -> None:
    if not isinstance(out, np.ndarray) or out.dtype not in (np.float32, np.float64):
        got = out.dtype if isinstance(out, np.ndarray) else type(out).__name__
        raise RecordError(f"out must be a float32 or float64 numpy array, got {got}")
    if out.shape != shape:
        raise RecordError(f"out must be {shape}{what}, got {out.shape}")
    if not out.flags.writeable:
        raise RecordError("out must be writeable, got a read-only array")


def _blocks_into(out, Wb, blocks, part, Ds, p0, direct, err=None) -> None:
    """Eq. 8 for row blocks ``part`` and frame blocks ``Ds`` into ``out`` (disjoint rows).

    out : (F, n, 3); Wb : CSR row blocks (b, m); blocks : [(r0, r1)]; Ds : [(f0, (m, 3c))];
    p0 : (n, 3) rest vertices; direct : out has ``p0.dtype`` and contiguous xyz.
    """
    with np.errstate(**(err or np.geterr())):
        for i in part:  # a row block outside, so its weights stay in cache over the frames
            (r0, r1), Wr = blocks[i], Wb[i]
            for f0, D in Ds:
                c = D.shape[1] // 3
                P = (Wr @ D).reshape(r1 - r0, c, 3)  # (b, 3c) -> (b, c, 3), in cache
                o = out[f0 : f0 + c, r0:r1]  # (c, b, 3)
                if direct:  # transpose whole xyz triples (one 12/24-byte item each), then add p0
                    item = np.dtype((np.void, 3 * P.itemsize))
                    o.view(item)[..., 0][...] = P.view(item)[..., 0].T
                    o += p0[r0:r1]  # contiguous (b*3) rows, broadcast over the c frames
                else:
                    np.add(P.transpose(1, 0, 2), p0[r0:r1], out=o)


def _blocks_of(W, rows: int):
    """([(r0, r1)], [CSR rows r0:r1]) of W in blocks of ``rows``, cached while W lives."""
    with _pool_lock:
        if id(W) not in _row_blocks:
            _row_blocks[id(W)] = {}
            weakref.finalize(W, _row_blocks.pop, id(W), None)
        got = _row_blocks[id(W)].get(rows)
    if got is None:
        n = W.shape[0]
        blocks = [(r0, min(r0 + rows, n)) for r0 in range(0, n, rows)]
        got = (blocks, [W[r0:r1] for r0, r1 in blocks] if len(blocks) > 1 else [W])
        with _pool_lock:
            _row_blocks[id(W)][rows] = got
    return got


def _get_pool() -> ThreadPoolExecutor:
    """The module's thread pool, created on first use with ``THREADS`` workers."""
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=THREADS, thread_name_prefix="mimika-deform")
        return _pool


def _row_block(frames: int, itemsize: int) -> int:
    """Rows per sparse product so that its (rows, 3 frames) result fits in CACHE_BYTES."""
    return max(256, CACHE_BYTES // (3 * frames * itemsize))


def iter_deform(rig: Rig, positions, /, *, dtype=np.float64, chunk: int = 256):
    """Yield ``(f0, (c, n, 3) array)`` chunks of Eq. 8 for (F, m, 3) positions (streaming)."""
    pos = np.asarray(positions)
    if pos.ndim != 3:
        raise RecordError(f"iter_deform needs (F, m, 3) positions, got {pos.shape}")
    check_whole(chunk, name="chunk")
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
