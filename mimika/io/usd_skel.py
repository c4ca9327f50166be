"""UsdSkel pieces of the USD export (METHOD.md §11): joint names, weights, quaternions, animation.

The skeleton is the head (root joint, index 0) with one child joint per marker (index k + 1
for rig marker k). With bind transforms at the neutral marker positions, UsdSkel's linear
blend skinning of a vertex is

    p' = sum_j w_j  S_j(f) B_j^-1 p
       = R_f (p + sum_k w_k (m_{k,f} - m_{k,0})) + t_f            (Eq. 8, then the head)

when the weights sum to 1 (``S_j(f)`` the skel-space joint matrix at frame f, ``B_j`` its bind
matrix, ``(R_f, t_f)`` the head transform). UsdSkel does not normalise weights, so they are
normalised here.

A rig with a neck blend (:mod:`mimika.engine.neck`) puts a body joint above the head: ``body``
(index 0, bound at the neck pivot ``c``, animated by translation alone), ``body/head`` (index 1,
bound at ``c``, animated by the head's rotation about ``c``) and ``body/head/<marker>`` (index
``k + 2``). The body's skinning matrix is then ``[I | T_f c - c]`` and the head's ``T_f``, as the
engine's :func:`~mimika.engine.neck.pose` has them, and one root joint is what Unreal asks of a
skeleton.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from pxr import Tf

from mimika.engine.rig import N_INFLUENCES, Rig
from mimika.engine.weights import NEG_TOL
from mimika.errors import ExportError

__all__ = [
    "HEAD_JOINT",
    "BODY_JOINT",
    "JAW_JOINT",
    "marker_joint_offset",
    "jaw_joint",
    "neck_translations",
    "neck_bind_rest",
    "joint_names",
    "skin_weights",
    "truncate_influences",
    "influence_error",
    "written_weight_matrix",
    "iter_weighted",
    "quats_from_matrices",
    "check_head_transforms",
]

#: Name of the root joint (the head), or of the body's child with a neck blend.
HEAD_JOINT = "head"
#: Name of the root joint of a rig with a neck blend (the body).
BODY_JOINT = "body"
#: Name of the jaw joint (``write_skel(jaw=)``), the head's child after the markers.
JAW_JOINT = "jaw"


def neck_translations(pivot, H, n_frames: int) -> np.ndarray:
    """(F, 2, 3) float32 local translations of the body and head joints of a neck blend: the
    body where the head motion takes the pivot ``c`` (``T_f c``; ``c`` without head motion), the
    head at the body (it rotates about ``c``). ``H`` is (F, 4, 4) or None."""
    c = np.asarray(pivot, dtype=np.float64)
    T = np.zeros((n_frames, 2, 3), dtype=np.float32)
    T[:, 0] = c if H is None else H[:, :3, :3] @ c + H[:, :3, 3]
    return T


def neck_bind_rest(pivot) -> tuple[np.ndarray, np.ndarray]:
    """(2, 4, 4) bind and rest transforms of a neck blend's body and head joints: both bound at
    the pivot ``c``; at rest the body at ``c``, the head at the body (identity)."""
    bind = np.tile(np.eye(4), (2, 1, 1))
    bind[:, :3, 3] = pivot
    rest = bind.copy()
    rest[1, :3, 3] = 0.0
    return bind, rest


def jaw_joint(jaw, neck_pivot=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The jaw joint of a :class:`~mimika.engine.jaw.JawMotion`, a child of the head joint:
    ``(bind (4, 4), rest (4, 4), translations (F, 3) float32, rotations (F, 4) float32 x, y, z, w)``.
    Bound at the pivot ``p`` (skel space = head space at rest); its local matrix is
    ``[R_f | p + d_f]`` relative to the head, less the neck pivot ``c`` with a neck blend (the
    head joint sits at ``c`` then)."""
    c = np.zeros(3) if neck_pivot is None else np.asarray(neck_pivot, dtype=np.float64)
    bind = np.eye(4)
    bind[:3, 3] = jaw.pivot
    rest = bind.copy()
    rest[:3, 3] -= c
    R, t = jaw.local()
    return bind, rest, (t - c).astype(np.float32), quats_from_matrices(R)[:, [1, 2, 3, 0]].astype(np.float32)


def marker_joint_offset(rig: Rig) -> int:
    """The joint index of rig marker 0: 1 (after the head), 2 with a neck blend (body, head)."""
    return 2 if rig.has_neck else 1


def _unique_identifiers(names, *, fallback: str, taken=()) -> tuple[str, ...]:
    """Valid USD identifiers for ``names`` (``Tf.MakeValidIdentifier``, ``fallback`` for an empty
    one), unique ignoring case among themselves and ``taken``: ``_2``, ``_3``, ... suffixes."""
    used = {t.casefold() for t in taken}
    out = []
    for name in names:
        base = Tf.MakeValidIdentifier(str(name)) or fallback
        ident, i = base, 2
        while ident.casefold() in used:
            ident, i = f"{base}_{i}", i + 1
        used.add(ident.casefold())
        out.append(ident)
    return tuple(out)


def joint_names(labels, *, neck: bool = False) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Valid, unique USD joint names for marker labels.

    Parameters
    ----------
    labels : sequence of str, length m
    neck : bool
        A rig with a neck blend: the paths start with the body joint. No marker is named
        ``head``, ``body`` or ``jaw`` either way, so a marker's joint name does not depend on the
        blend or on a jaw joint.

    Returns
    -------
    names : tuple of str, length m
        ``Tf.MakeValidIdentifier(label)``, de-duplicated with ``_2``, ``_3``, ... suffixes.
        Names are unique ignoring case and never ``head``, ``body`` or ``jaw`` (the root joints'
        and the jaw joint's), because
        Blender keys bones by name (a second ``head`` becomes ``head.001`` and its vertex group
        is lost) and Unreal compares bone names without case.
    paths : tuple of str, length m + 1 (m + 2 with ``neck``)
        Joint paths: ``"head"`` then ``"head/<name>"`` per marker; with ``neck``, ``"body"``,
        ``"body/head"`` then ``"body/head/<name>"``.
    """
    names = _unique_identifiers(labels, fallback="marker", taken=(HEAD_JOINT, BODY_JOINT, JAW_JOINT))
    paths = (HEAD_JOINT,) + tuple(f"{HEAD_JOINT}/{n}" for n in names)
    if neck:
        paths = (BODY_JOINT,) + tuple(f"{BODY_JOINT}/{p}" for p in paths)
    return names, paths


def truncate_influences(influences, weights, static, n: int, *, band=None) -> tuple[np.ndarray, np.ndarray]:
    """Keep each vertex's ``n`` largest weights and renormalise them to the row's marker sum.

    "Largest" is by signed value (the rig's sort order), so negative weights go first; the
    ``n`` largest of weights that sum to 1 sum to at least ``n / 6``, so renormalising is safe.
    Expressive rows are renormalised to 1; ``band`` rows (falloff band, marker sum ``s < 1``) to
    their own sum ``s`` (the head joint carries ``1 - s``, see :func:`skin_weights`).

    Parameters
    ----------
    influences : (v, 6) int
    weights : (v, 6) float
    static : (v,) bool
    n : int, 1..6
    band : (v,) bool, optional (default none)

    Returns
    -------
    influences : (v, n) int32, weights : (v, n) float64 (static rows zero).
    """
    if not 1 <= int(n) <= N_INFLUENCES:
        raise ExportError(f"max_influences must be 1..{N_INFLUENCES}, got {n}")
    n = int(n)
    w = np.asarray(weights, dtype=np.float64)
    order = np.argsort(-w, axis=1, kind="stable")[:, :n]  # (v, n) largest first
    wi = np.take_along_axis(w, order, axis=1)
    ii = np.take_along_axis(np.asarray(influences, dtype=np.int32), order, axis=1)
    s = wi.sum(axis=1, keepdims=True)  # (v, 1); >= n/6 of the row sum
    expressive = ~np.asarray(static, dtype=bool)
    target = np.ones_like(s)
    if band is not None:
        b = np.asarray(band, dtype=bool)
        target[b, 0] = w[b].sum(axis=1)
    ok = expressive[:, None] & (s != 0)
    wi = np.where(ok, wi * target / np.where(ok, s, 1.0), 0.0)
    return ii, wi


def skin_weights(rig: Rig, max_influences: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joint indices and weights for ``primvars:skel:jointIndices`` / ``jointWeights``.

    Expressive vertices take their markers (joint ``k + 1``) with weights renormalised in
    float64 to sum to 1; static vertices are bound to the head joint (0) with weight 1. Band
    vertices (the falloff band, marker sum ``s < 1``) take their ``k - 1`` largest marker weights
    renormalised to ``s`` and the head joint in the last slot with ``1 - s``; a rig from
    :func:`~mimika.engine.build_rig` gives band rows five marker weights, so with six slots this
    is exact (otherwise :func:`influence_error` reports what was dropped; with one slot the band
    vertices take the head alone). Every authored row
    sums to 1 (UsdSkel does not normalise). Rows are padded to ``k`` entries with joint 0,
    weight 0. With a neck blend every index moves up one (the body is joint 0, the head 1) and a
    static vertex with body weight ``b`` takes the head with ``1 - b`` and the body with ``b``
    (two slots: one slot is refused). Weights in ``[-NEG_TOL, 0)`` (float rounding of a zero, 1e-6) are written as 0, so
    importers that clamp negative weights are told of real ones only.

    Parameters
    ----------
    rig : Rig
    max_influences : int or None
        Keep this many largest weights per vertex (:func:`truncate_influences`); None keeps 6.

    Returns
    -------
    indices : (n, k) int32, weights : (n, k) float32, k = max_influences or 6.
    """
    k = N_INFLUENCES if max_influences is None else int(max_influences)
    if rig.has_neck and k < 2:
        raise ExportError(f"a rig with a neck blend needs 2 or more influences per vertex (the head and the body joints), got {k}")
    band = rig.band
    has_band = bool(band.any())
    rw = np.asarray(rig.weights, dtype=np.float64)
    rw = np.where((rw < 0) & (rw >= -NEG_TOL), 0.0, rw)  # rounding of a zero: not a negative weight
    infl, w = truncate_influences(rig.influences, rw, rig.static, k)  # rows sum to 1
    expressive = ~rig.static
    idx = np.where(expressive[:, None], infl + 1, 0).astype(np.int32)  # marker k -> joint k+1
    if has_band and k == 1:  # one slot: the band follows the head alone (the error is reported)
        idx[band] = 0
        w[band] = 1.0
    elif has_band:
        # the band's marker weights live in slots 1-5 (slot 6 is the head's, weight 0 from
        # build_rig); a rig with a nonzero sixth band weight loses it (influence_error reports it)
        nb = int(band.sum())
        bi, bw = truncate_influences(rig.influences[band, : N_INFLUENCES - 1], rw[band, : N_INFLUENCES - 1],
                                     np.zeros(nb, bool), k - 1, band=np.ones(nb, bool))
        idx[band, : k - 1] = bi + 1
        w[band, : k - 1] = bw
        idx[band, k - 1] = 0  # the head joint in the last (smallest) slot
        w[band, k - 1] = 1.0 - bw.sum(axis=1)
    w[rig.static, 0] = 1.0
    if rig.has_neck:  # body 0, head 1, marker k -> k + 2
        idx += 1
        b = rig.body_weight.astype(np.float64)
        neck = np.flatnonzero(b > 0)
        idx[neck, 1] = 0
        w[neck, 0] = 1.0 - b[neck]
        w[neck, 1] = b[neck]
    w32 = w.astype(np.float32)
    return idx, w32


def written_weight_matrix(rig: Rig, idx: np.ndarray, w: np.ndarray) -> sp.csr_matrix:
    """(n, m) marker-weight matrix of the joint indices/weights a file carries (the head joint,
    and a neck blend's body joint, dropped): UsdSkel's skinning of the file is Eq. 8 with these
    weights."""
    n, k = idx.shape
    rows = np.repeat(np.arange(n), k)
    cols = idx.reshape(-1) - marker_joint_offset(rig)
    vals = w.reshape(-1).astype(np.float64)
    keep = (cols >= 0) & (vals != 0)
    mat = sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(n, rig.n_markers))
    mat.sum_duplicates()
    return mat


def iter_weighted(W: sp.csr_matrix, displacements: np.ndarray, *, chunk: int):
    """Yield ``(f0, (n, c, 3))``: ``W @ d`` for chunks of ``c`` frames of ``displacements``
    (F, m, 3), one sparse product per chunk (vertex-major, as the product gives it)."""
    d = np.asarray(displacements)
    F, m, _ = d.shape
    for f0 in range(0, F, chunk):  # chunks of frames
        dc = d[f0 : f0 + chunk]
        c = dc.shape[0]
        yield f0, np.asarray(W @ dc.transpose(1, 0, 2).reshape(m, 3 * c)).reshape(-1, c, 3)


def influence_error(rig: Rig, positions, idx, w, *, chunk: int = 128) -> tuple[float, float]:
    """Error that exported weights add to the full six-weight Eq. 8, over a take.

    ``e_{i,f} = | sum_k (w'_ik - w_ik) (m_{k,f} - m_{k,0}) |`` (head motion is rigid and does
    not change it).

    Parameters
    ----------
    rig : Rig
    positions : (F, m, 3) float, mm, head space, rig order, finite
    idx, w : (n, k) joint indices and weights from :func:`skin_weights`
    chunk : int
        Frames per sparse product.

    Returns
    -------
    (max, rms) in mm over every vertex and frame.
    """
    delta = (written_weight_matrix(rig, idx, w) - rig.weight_matrix).tocsr()  # (n, m)
    d = np.asarray(positions, dtype=np.float64) - rig.rest_markers  # (F, m, 3)
    F = d.shape[0]
    emax, esq = 0.0, 0.0
    for _, E in iter_weighted(delta, d, chunk=chunk):  # (n, c, 3)
        e2 = (E * E).sum(axis=-1)
        emax = max(emax, float(np.sqrt(e2.max(initial=0.0))))
        esq += float(e2.sum())
    return emax, float(np.sqrt(esq / max(F * rig.n_vertices, 1)))


def check_head_transforms(transforms, n_frames: int, *, atol: float = 1e-5) -> np.ndarray:
    """Validate (F, 4, 4) rigid head transforms (column-vector convention); returns float64.

    The root joint carries rotation and translation only, so scale and shear are refused.
    """
    T = np.asarray(transforms, dtype=np.float64)
    if T.shape != (n_frames, 4, 4):
        raise ExportError(f"head_transforms must be ({n_frames}, 4, 4), got {T.shape}")
    if not np.isfinite(T).all():
        bad = int(np.flatnonzero(~np.isfinite(T).all(axis=(1, 2)))[0])
        raise ExportError(f"head_transforms must be finite, got NaN/inf at frame index {bad}")
    R = T[:, :3, :3]
    err = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = (err > atol) | (det < 0) | (np.abs(T[:, 3] - [0, 0, 0, 1]).max(axis=1) > atol)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ExportError(
            f"head_transforms must be rigid (rotation + translation), got |R R^T - I| = {err[i]:.3g}, "
            f"det {det[i]:.6g} at frame index {i}"
        )
    return T


def quats_from_matrices(R) -> np.ndarray:
    """Unit quaternions ``(w, x, y, z)`` of rotation matrices (column-vector convention).

    Parameters
    ----------
    R : (F, 3, 3) float, proper rotations

    Returns
    -------
    (F, 4) float64, ``w >= 0``.
    """
    R = np.asarray(R, dtype=np.float64)
    F = R.shape[0]
    tr = np.trace(R, axis1=1, axis2=2)
    # Shepperd: pick the largest of 4w^2, 4x^2, 4y^2, 4z^2 for stability.
    diag = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)  # (F, 4)
    case = np.argmax(diag, axis=1)
    q = np.empty((F, 4))
    # Each case: s = 2 * sqrt(1 + ...) > 1, no division by ~0.
    c = case == 0
    s = 2.0 * np.sqrt(np.maximum(1.0 + tr[c], 1e-300))
    q[c] = np.stack([0.25 * s, (R[c, 2, 1] - R[c, 1, 2]) / s, (R[c, 0, 2] - R[c, 2, 0]) / s, (R[c, 1, 0] - R[c, 0, 1]) / s], 1)
    c = case == 1
    s = 2.0 * np.sqrt(np.maximum(1.0 + R[c, 0, 0] - R[c, 1, 1] - R[c, 2, 2], 1e-300))
    q[c] = np.stack([(R[c, 2, 1] - R[c, 1, 2]) / s, 0.25 * s, (R[c, 0, 1] + R[c, 1, 0]) / s, (R[c, 0, 2] + R[c, 2, 0]) / s], 1)
    c = case == 2
    s = 2.0 * np.sqrt(np.maximum(1.0 + R[c, 1, 1] - R[c, 0, 0] - R[c, 2, 2], 1e-300))
    q[c] = np.stack([(R[c, 0, 2] - R[c, 2, 0]) / s, (R[c, 0, 1] + R[c, 1, 0]) / s, 0.25 * s, (R[c, 1, 2] + R[c, 2, 1]) / s], 1)
    c = case == 3
    s = 2.0 * np.sqrt(np.maximum(1.0 + R[c, 2, 2] - R[c, 0, 0] - R[c, 1, 1], 1e-300))
    q[c] = np.stack([(R[c, 1, 0] - R[c, 0, 1]) / s, (R[c, 0, 2] + R[c, 2, 0]) / s, (R[c, 1, 2] + R[c, 2, 1]) / s, 0.25 * s], 1)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)
